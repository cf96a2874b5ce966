"""Adaptive load stepping and Newton's method with an admissible line search.

The load parameter t runs from 0 to 1; ``stimulus(t)`` gives the model's stimulus (chi or T).
Each step starts from a secant predictor (kept only if admissible), Newton iterates on the
reduced residual R = T^T f(T q + g), and a backtracking line search accepts a trial only if
every Gauss point stays admissible (J > phi0, i.e. phi < 1) and the residual norm falls.
Residual norms are relative to the force scale mu * ||int |grad N| dV|| (mu the gel's shear
modulus), so the tolerance is dimensionless. A failed step is halved; easy steps grow x1.5.

No state with J <= phi0 (a collapsed or inverted element) is ever passed to the material: the
predictor and every line-search trial are checked first and rejected, which shortens the step.
A non-finite residual or tangent at an admissible state is a fault of the material or mixing
model, not of the step size: it is not cut back but raised at once as a ConvergenceError that
names the step, the stimulus and the cells where it appeared (:class:`NonFinite`). A linear
solve that fails (singular tangent) or returns a non-finite correction cuts the step back.

Hooks (FElupe-style lifecycle): callables attached to ``Newton.hooks[name]`` with names
``before_step(t, s)``, ``after_iteration(info)``, ``after_step(record, u)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from gelkit.errors import ConvergenceError


@dataclass
class NewtonOptions:
    tol: float = 1e-10
    max_iter: int = 25
    initial_substeps: int = 10
    growth: float = 1.5
    easy_iterations: int = 6
    max_cutbacks: int = 12
    min_step: float = 1e-6
    max_line_search: int = 12
    admissible_margin: float = 1e-10
    predictor: bool = True
    divergence: float = 1e6
    #: check that each converged step is a stable equilibrium (reduced tangent positive definite,
    #: by the inertia of a diagonal-pivoted LU) up to this many unknowns; 0 switches it off
    stability_max_dofs: int = 0
    #: largest relative tolerance of an iterative linear solve (inexact Newton's forcing term
    #: min(forcing_max, max(|R|, 0.1 tol / |R|)), quadratic); a direct solve is exact anyway
    forcing_max: float = 1e-4
    #: give up a step that was grown (longer than the last accepted one) at the first sign that
    #: its predictor lies outside Newton's basin: an indefinite tangent in its first iteration
    #: (CG negative curvature) or a line-search step below 1/4. Halving it is cheaper than
    #: damped Newton with GMRES (capped hex27 cell: 7 iterations and 95 s, against 4 iterations
    #: and 9 s after the cut-back). Steps that were not grown keep the patient path.
    fail_fast: bool = True


@dataclass
class StepFailure(Exception):
    reason: str
    history: dict = field(default_factory=dict)


@dataclass
class NonFinite(Exception):
    """The residual or tangent is NaN/inf at an admissible state: ``where`` says what and where."""

    where: str
    history: dict = field(default_factory=dict)


def negative_pivots(K, cons) -> int:
    """Number of negative eigenvalues of the reduced tangent T^T K T (Sylvester's law of inertia).

    K_uu is factorised by SuperLU with diagonal pivoting in symmetric mode (P K P^T = L D L^T up to
    scaling, so the signs of U's diagonal are the inertia); the macroscopic block adds the inertia
    of its Schur complement (Haynsworth). A zero pivot counts as negative (singular: not stable).
    """
    import scipy.sparse.linalg as spla

    from gelkit_builtins.fe.linsolve import reduce_blocks

    K_uu, K_um, K_mm = reduce_blocks(K, cons)
    K_uu = (0.5 * (K_uu + K_uu.T)).tocsc()
    try:
        lu = spla.splu(K_uu, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:  # exactly singular
        return 1
    d = lu.U.diagonal()
    neg = int((d <= 0).sum())
    if K_mm.shape[0]:
        S = K_mm - K_um.T @ lu.solve(K_um.toarray())
        neg += int((np.linalg.eigvalsh(0.5 * (S + S.T)) <= 0).sum())
    return neg


class Newton:
    """Drives an :class:`Assembler` with :class:`Constraints` and a linear solver."""

    def __init__(self, assembler, constraints, linear, options: NewtonOptions | None = None,
                 stimulus_name: str = "stimulus"):
        self.asm, self.cons, self.lin = assembler, constraints, linear
        self.stimulus_name = stimulus_name
        self.opt = options or NewtonOptions()
        self.scale = assembler.force_scale()
        self.hooks = {"before_step": [], "after_iteration": [], "after_step": []}
        self.counters = {"newton": 0, "krylov": 0, "linear_solves": 0, "cutbacks": 0,
                         "line_search_cuts": 0, "unstable": 0}

    def _call(self, name, *args):
        for h in self.hooks[name]:
            h(*args)

    def residual_q(self, q, s, tangent=True, hist=None):
        """(u, reduced residual, tangent) at an admissible q; raises NonFinite on NaN/inf."""
        u = self.cons.expand(q)
        out = self.asm.residual(u, s, tangent=tangent)
        f, K = out if tangent else (out, None)
        if not np.all(np.isfinite(f)):
            raise NonFinite(self.where_nonfinite(u, s, f, "residual"), hist or {})
        if K is not None and not np.all(np.isfinite(K.data)):
            raise NonFinite(self.where_nonfinite(u, s, None, "tangent"), hist or {})
        return u, self.cons.T.T @ f, K

    def where_nonfinite(self, u, s, f, what: str) -> str:
        """Where a non-finite residual or tangent comes from: cells, their J and phi, the model."""
        asm = self.asm
        mat = asm.material
        model = getattr(mat, "mixing", None)
        model_name = f"{type(model).__module__}.{type(model).__qualname__}" if model is not None else "?"
        with np.errstate(all="ignore"):
            fields = asm.cell_fields(u, s)
        J_c = fields["J"]
        bad = np.flatnonzero(~np.all(np.isfinite(fields["cauchy_stress"].reshape(len(J_c), -1)), axis=1))
        parts = [f"the {what} is not finite at {self.stimulus_name} = {s:.10g}"]
        if f is not None:
            parts.append(f"{int((~np.isfinite(f)).sum())} of {f.size} force components")
        if bad.size:
            c = int(bad[0])
            parts.append(f"{bad.size} of {len(J_c)} cells have a non-finite stress (first: cell {c}, "
                         f"J = {J_c[c]:.6g}, phi = {mat.phi0 / J_c[c]:.6g}; cells {bad[:8].tolist()})")
            phi = np.clip(mat.phi0 / J_c[bad], 1e-300, None)
            try:
                from gelkit.thermo import f_mix, pi_mix

                with np.errstate(all="ignore"):
                    fm, pm = f_mix(model, phi, s), pi_mix(model, phi, s)
                if not (np.all(np.isfinite(fm)) and np.all(np.isfinite(pm))):
                    parts.append(f"the mixing model {model_name} returns non-finite f_mix or "
                                 f"osmotic pressure there (0 < phi < 1)")
            except Exception as exc:  # the diagnosis must not hide the original fault
                parts.append(f"the mixing model {model_name} raised {type(exc).__name__}: {exc}")
        else:
            parts.append(f"(mixing model {model_name}; no single cell's stress is non-finite)")
        return "; ".join(parts)

    def solve_at(self, q0, s, grown: bool = False):
        """Newton at fixed stimulus from q0. Returns (q, history); raises StepFailure."""
        q, hist = self._newton(q0, s, grown)
        opt = self.opt
        if opt.stability_max_dofs and self.cons.n_q <= opt.stability_max_dofs:
            _, _, K = self.residual_q(q, s, hist=hist)
            neg = negative_pivots(K, self.cons)
            hist["negative_pivots"] = neg
            if neg:
                self.counters["unstable"] += 1
                raise StepFailure(f"Newton converged to an unstable equilibrium ({neg} negative "
                                  "eigenvalue(s) of the tangent)", hist)
        return q, hist

    def _newton(self, q0, s, grown: bool = False):
        opt = self.opt
        q = q0.copy()
        hist = {"residual": [], "krylov": [], "line_search": [], "linear": []}
        u, R, K = self.residual_q(q, s, hist=hist)
        r = np.linalg.norm(R) / self.scale
        hist["residual"].append(r)
        r0 = max(r, 1e-300)
        fail_fast = grown and opt.fail_fast
        for it in range(opt.max_iter + 1):
            if r < opt.tol:
                return q, hist
            if it == opt.max_iter:
                break
            if not np.isfinite(r) or r > opt.divergence * r0:
                raise StepFailure("residual diverged", hist)
            rtol = float(np.clip(max(r, 0.1 * opt.tol / r), 1e-12, opt.forcing_max))  # eta ~ r: quadratic
            try:
                dq, info = self.lin.solve(K, self.cons, -R, rtol=rtol,
                                          indefinite_ok=not (fail_fast and it == 0))
            except (RuntimeError, np.linalg.LinAlgError) as exc:  # e.g. SuperLU: exactly singular
                raise StepFailure(f"linear solve failed ({exc})", hist) from None
            if not np.all(np.isfinite(dq)):
                raise StepFailure("linear solve returned a non-finite correction", hist)
            self.counters["linear_solves"] += 1
            self.counters["krylov"] += info.get("iterations", 0)
            hist["krylov"].append(info.get("iterations", 0))
            hist["linear"].append({k: v for k, v in info.items() if k != "cg_history"})
            if fail_fast and it == 0 and info.get("status") == "indefinite":
                raise StepFailure("indefinite tangent at the predictor of a grown step", hist)
            alpha, accepted = 1.0, False
            for _ in range(opt.max_line_search):
                qt = q + alpha * dq
                ut = self.cons.expand(qt)
                if self.asm.admissible(ut, opt.admissible_margin):
                    _, Rt, _ = self.residual_q(qt, s, tangent=False, hist=hist)
                    rt = np.linalg.norm(Rt) / self.scale
                    if rt < (1 - 1e-4 * alpha) * r:
                        accepted = True
                        break
                alpha *= 0.5
                self.counters["line_search_cuts"] += 1
            hist["line_search"].append(alpha if accepted else 0.0)
            if not accepted:
                raise StepFailure("line search found no admissible decrease", hist)
            if fail_fast and alpha < 0.25:
                raise StepFailure(f"line search cut to {alpha:g} in a grown step", hist)
            q = qt
            self.counters["newton"] += 1
            self._call("after_iteration", {"iteration": it + 1, "residual": rt, "alpha": alpha,
                                           "linear": info})
            if rt < opt.tol:
                hist["residual"].append(rt)
                return q, hist
            u, R, K = self.residual_q(q, s, hist=hist)
            r = np.linalg.norm(R) / self.scale
            hist["residual"].append(r)
        raise StepFailure(f"no convergence in {opt.max_iter} Newton iterations", hist)

    def run(self, stimulus, q0=None, record=None):
        """March t from 0 to 1. ``record(t, s, q, u, hist)`` builds each step's record.

        Returns the list of step records. Raises ConvergenceError (carrying the finished
        records in ``history['steps']``) when a step cannot be completed, or at once when the
        material gives a non-finite residual or tangent (:class:`NonFinite`).
        """
        opt = self.opt
        name = self.stimulus_name
        n_q = self.cons.n_q
        q = np.zeros(n_q) if q0 is None else q0.copy()
        steps = []
        t0 = time.perf_counter()
        s0 = stimulus(0.0)
        try:
            q, hist = self.solve_at(q, s0)
        except StepFailure as e:
            raise ConvergenceError(f"initial state not in equilibrium: {e.reason}", step=0, stimulus=s0,
                                   history={"newton": e.history, "steps": steps}) from None
        except NonFinite as e:
            raise ConvergenceError(f"non-finite material response in the initial state: {e.where}", step=0,
                                   stimulus=s0, history={"newton": e.history, "steps": steps,
                                                         "non_finite": e.where}) from None
        self.last_q = q
        rec = record(0.0, s0, q, self.cons.expand(q), hist, time.perf_counter() - t0)
        steps.append(rec)
        self._call("after_step", rec, self.cons.expand(q))
        t, dt = 0.0, 1.0 / opt.initial_substeps
        q_prev, dt_prev = None, None
        failures = []
        self.failures = failures
        cut = 0
        while t < 1.0 - 1e-14:
            dt = min(dt, 1.0 - t)
            t_new = t + dt if 1.0 - (t + dt) > 1e-12 else 1.0
            s = stimulus(t_new)
            self._call("before_step", t_new, s)
            q_start = q
            if opt.predictor and q_prev is not None:
                qp = q + (q - q_prev) * ((t_new - t) / dt_prev)
                if self.asm.admissible(self.cons.expand(qp), opt.admissible_margin):
                    q_start = qp
            self.lin.new_step()
            ts = time.perf_counter()
            try:
                q_new, hist = self.solve_at(q_start, s, grown=dt_prev is not None and dt > dt_prev * (1 + 1e-9))
            except NonFinite as e:
                failures.append({"t": t_new, "stimulus": s, "reason": "non-finite", "where": e.where, **e.history})
                raise ConvergenceError(
                    f"non-finite material response in load step {len(steps)} while going from "
                    f"{name} = {stimulus(t):.10g} to {s:.10g}: {e.where}. {len(steps)} finished "
                    f"step(s) are kept.", step=len(steps), stimulus=s, reached=stimulus(t),
                    history={"failures": failures, "steps": steps, "non_finite": e.where},
                    locate=False) from None
            except StepFailure as e:
                cut += 1
                self.counters["cutbacks"] += 1
                failures.append({"t": t_new, "stimulus": s, "reason": e.reason, **e.history})
                dt *= 0.5
                if cut > opt.max_cutbacks or dt < opt.min_step:
                    res = e.history.get("residual") or [float("nan")]
                    why = ((f"still failing after {cut - 1} halving(s) of the step" if cut > 1 else
                            "no cut-back allowed") + f" (max_cutbacks = {opt.max_cutbacks})"
                           if cut > opt.max_cutbacks else
                           f"the load increment fell below min_step = {opt.min_step:g} of the path")
                    raise ConvergenceError(
                        f"load step {len(steps)} failed: {e.reason} (relative residual {res[-1]:.3g} after "
                        f"{len(res) - 1} Newton iteration(s)); {why}. Reached {name} = "
                        f"{stimulus(t):.10g} (t = {t:.6g} of the path {stimulus(0.0):.10g} -> {stimulus(1.0):.10g}); "
                        f"the last attempt aimed at {name} = {s:.10g}. {len(steps)} finished step(s) are kept.",
                        step=len(steps), stimulus=s, reached=stimulus(t),
                        history={"failures": failures, "steps": steps}, locate=False) from None
                continue
            cut = 0
            q_prev, dt_prev = q, t_new - t
            q, t = q_new, t_new
            self.last_q = q
            rec = record(t, s, q, self.cons.expand(q), hist, time.perf_counter() - ts)
            steps.append(rec)
            self._call("after_step", rec, self.cons.expand(q))
            if len(hist["residual"]) - 1 <= opt.easy_iterations:
                dt *= opt.growth
        return steps
