"""Adaptive load stepping and Newton's method with an energy line search and a stability check.

The load parameter t runs from 0 to 1; ``stimulus(t)`` gives the model's stimulus (chi or T).
Each step starts from a predictor, the secant through the last two accepted states or, with
``predictor_order`` 2, the parabola through the last three (:meth:`Newton._extrapolation`)
(:meth:`Newton._predictor`: kept only if admissible, with the energy rule only if the whole of
it keeps every Gauss point within the fraction-to-boundary limit below, else the step starts
from the last converged state), Newton iterates on the
reduced residual R = T^T f(T q + g) = dE/dq, E the cell's energy (:meth:`Assembler.energy`: the
free macroscopic stretch does no external work, so equilibria are stationary points of E).
Residual norms are relative to the force scale mu * ||int |grad N| dV|| (mu the gel's shear
modulus), so the tolerance is dimensionless. A failed step is halved; easy steps grow x1.5.

Line search (``line_search = "energy"``): the step along the Newton direction d starts at the
fraction-to-boundary length min(1, a_max), a_max the largest step that keeps every Gauss point
admissible (J > phi0, i.e. phi < 1; theta > phi0 and J > 0 for the mixed elements) with at most
``boundary_fraction`` of each point's distance to the boundary used up, computed directly from
the cubic det(F + a dF) (:meth:`Assembler.max_step`); it then backtracks (quadratic
interpolation) until Armijo's condition E(q + a d) <= E(q) + c a R.d holds. Where a_max < 1, a
trial beyond a_max / 2 (some Gauss point past half its way to the barrier) must also not raise
the residual norm (``boundary_residual_growth``); failing that, the search backs off to the
residual rule's trial, the largest power of 2 below. Armijo alone accepted such trials with the
residual several times higher, and the residual-growth cap below then cut the load step back
(on thin end gaps with hex27 most cut-backs came from this; ``bench/bench_stepping.py`` measures
both rules). Descent Newton (``"perturb"``) leaves a saddle, which
raises the residual: it searches on the energy with Armijo alone (whatever ``line_search``
says), takes the model step where the energy change is below round-off, and its directions
come from positive definite shifted tangents (:meth:`Newton._descent_direction`). Per
iteration the energy rule assembles one tangent (with the residual), one fraction-to-boundary
step and one energy per trial, the trial's admissibility checked on the energy's own
kinematics; E(q) is the accepted trial's energy. Where d is not a descent direction (indefinite
tangent) or the energy change is below round-off (near convergence), a trial is accepted when
the residual norm falls instead. ``"residual"`` keeps the older rule: halve from a = 1,
rejecting inadmissible trials, until the residual norm falls. When either search fails along
the direction of an iterative (Krylov) solve, the tangent is solved again exactly
(``solve_exact``: AMG's SuperLU fallback up to ``AMGSolver.exact_max_dofs`` unknowns, else a
Krylov solve at 1e-12) and the search is retried once: near a singular tangent (an unstable
branch) an inexact direction may not descend at all.
A load step whose Krylov iterations or line-search cuts exceed ``max_step_krylov`` /
``max_step_line_search_cuts`` while it has not converged is cut back (an iteration that crosses a
cap and converges keeps its step), and so is one whose residual rises tenfold above the
smallest it had (``max_residual_growth``) or whose last ``stall_window`` line-search steps were
all damped (< 0.5) without halving the residual: far outside Newton's basin the energy line
search makes slow progress, and a shorter step is cheaper (one-step path between nearly
touching fibers, hex27 level 0, alpha0 = 0.6: 114 Newton iterations, 147 without the two rules).

The secant of a step is not shortened to the fraction-to-boundary length (``shorten_predictor``)
by default: on thin end gaps with hex27 Q2/P1 (whose single Gauss points may nearly collapse,
J ~ 0.006 at equilibrium) the shortened secant put a Gauss point at 1 % of its J, with an
indefinite tangent there, and Newton then went through long damped GMRES phases
(``bench/bench_stepping.py``, full-size cell with AMG: 248 Newton iterations and 15 cut-backs
with the shortened secant, 145 and 3 without, the residual rule 118 and 3; l = 30 nm with the
direct solver: 155 / 4 against 121 / 3, the residual rule 130 / 4); on the hex8 Q1/P0 variant the
shortened secant saves iterations (43 against 58).

No state with J <= phi0 (a collapsed or inverted element) is ever passed to the material.
A non-finite residual or tangent at an admissible state is a fault of the material or mixing
model, not of the step size: it is not cut back but raised at once as a ConvergenceError that
names the step, the stimulus and the cells where it appeared (:class:`NonFinite`). A linear
solve that fails (singular tangent) or returns a non-finite correction cuts the step back.

Stability: every converged step is checked (:mod:`gelkit_builtins.fe.stability`: inertia of
the reduced tangent up to ``stability_max_dofs`` unknowns, LOBPCG with the AMG preconditioner
above) unless ``stability = "off"``; its verdict is ``hist["stability"]``. The check uses
Newton's last tangent, not a new one: the tangent at the converged state when Newton stopped on
its residual there (it is assembled with the residual anyway), else the tangent of the last
iterate, when that iterate's relative residual is at most ``stability_reuse_residual`` (the
converged state is then one quadratically convergent correction away), with the direct
solver's symmetric L D L^T factorisation of it, whose inertia is then free. Where the path first
turns unstable the onset is bisected (``onset_bisections``) and ``on_unstable`` decides:
"warn" continues and records the stimulus where stability was lost (``self.stability_lost``),
"stop" raises a ConvergenceError keeping the stable steps, "perturb" pushes the state along the
unstable mode both ways, relaxes it with descent Newton (an energy minimisation with its own
caps ``descent_max_iter``, ``descent_max_line_search_cuts`` and ``descent_max_krylov``: there
is no shorter step to fall back on) and follows the lower-energy stable branch, reporting both energies.

Diagnostics: the logger ``gelkit.newton`` writes one debug line per Newton iteration (residual,
linear method and Krylov iterations, R.d / (|R| |d|), the line search's start and each rejected
trial with its reason, the accepted step) and one per load step; it is silent unless configured,
e.g. ``logging.getLogger("gelkit.newton").setLevel(logging.DEBUG)`` with a handler.

Hooks (FElupe-style lifecycle): callables attached to ``Newton.hooks[name]`` with names
``before_step(t, s)``, ``after_iteration(info)``, ``after_step(record, u)``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from gelkit.errors import ConvergenceError
from gelkit_builtins.fe import stability as st
from gelkit_builtins.fe.stability import UNSTABLE, StabilityVerdict

#: per-iteration diagnostics at debug level (residual, linear solve, R.d, line-search trials);
#: silent unless a handler is configured, e.g. ``logging.basicConfig(level=logging.DEBUG)``
log = logging.getLogger("gelkit.newton")


def distinct_digits(a: float, b: float, least: int = 8) -> tuple[str, str]:
    """``a`` and ``b`` written with the fewest significant digits (at least ``least``, at most 17)
    that tell them apart: a bisected onset can be narrower than 8 digits show."""
    for n in range(least, 18):
        sa, sb = f"{a:.{n}g}", f"{b:.{n}g}"
        if sa != sb:
            break
    return sa, sb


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
    #: the predictor's order: 1 the secant through the last two accepted states, 2 the parabola
    #: through the last three (the secant while there are fewer)
    predictor_order: int = 1
    #: energy rule: shorten a secant predictor that would use up some Gauss point's
    #: fraction-to-boundary to that length (True), or start from the last converged state (False)
    shorten_predictor: bool = False
    divergence: float = 1e6
    #: "auto": check every converged step for stability (stability module); "off": skip (the
    #: verdict is then "not checked")
    stability: str = "auto"
    #: inertia of an exact factorisation up to this many unknowns, LOBPCG (AMG-preconditioned) above
    stability_max_dofs: int = 8000
    #: what an unstable converged step does: "warn", "stop" or "perturb" (module docstring)
    on_unstable: str = "warn"
    #: bisections of the stimulus interval where the path first turns unstable
    onset_bisections: int = 8
    #: the stability check reuses the last Newton iterate's tangent (and factorisation) when that
    #: iterate's relative residual is at most this; else it assembles the converged state's
    stability_reuse_residual: float = 1e-4
    #: "energy" (Armijo on the total energy, fraction-to-boundary start) or "residual"
    line_search: str = "energy"
    #: fraction of each Gauss point's distance to the admissibility boundary a Newton step may use
    boundary_fraction: float = 0.99
    #: Armijo constant c of E(q + a d) <= E(q) + c a R.d
    armijo: float = 1e-4
    #: a trial of the energy line search beyond half the fraction-to-boundary length (when that
    #: is < 1) is accepted only if the residual norm is at most this multiple of the current one
    #: (np.inf: Armijo alone)
    boundary_residual_growth: float = 1.0
    #: cut a load step back once its Krylov iterations / line-search cuts exceed these
    max_step_krylov: int = 2000
    max_step_line_search_cuts: int = 40
    #: ... or once the residual norm exceeds this multiple of the smallest it had in the step (the
    #: energy line search may accept a rising residual: far outside Newton's basin it wanders;
    #: measured from the smallest, not the first, a wandering attempt is given up sooner on the
    #: one-step path between nearly touching fibers)
    max_residual_growth: float = 10.0
    #: cut a load step back once this many consecutive line-search steps were all below 0.5 and
    #: together reduced the residual less than 2-fold (a damped phase that does not reach
    #: Newton's basin); 0 switches the rule off
    stall_window: int = 4
    #: largest relative tolerance of an iterative linear solve (inexact Newton's forcing term
    #: min(forcing_max, max(|R|, 0.1 tol / |R|)), quadratic); a direct solve is exact anyway
    forcing_max: float = 1e-4
    #: give up a step that was grown (longer than the last accepted one) at the first sign that
    #: its predictor lies outside Newton's basin: an indefinite tangent in its first iteration
    #: (CG negative curvature) or a line-search step below 1/4. Halving it is cheaper than
    #: damped Newton with GMRES (capped hex27 cell: 7 iterations and 95 s, against 4 iterations
    #: and 9 s after the cut-back). Steps that were not grown keep the patient path.
    fail_fast: bool = True
    #: a descent ("perturb") is one energy minimisation from a pushed state, with no shorter load
    #: step to fall back on: its own caps on Newton iterations and line-search cuts (the load
    #: step's rules on residual growth, stalls and cuts do not apply to it)
    descent_max_iter: int = 100
    descent_max_line_search_cuts: int = 400
    descent_max_krylov: int = 20000


@dataclass
class StepFailure(Exception):
    reason: str
    history: dict = field(default_factory=dict)


@dataclass
class NonFinite(Exception):
    """The residual or tangent is NaN/inf at an admissible state: ``where`` says what and where."""

    where: str
    history: dict = field(default_factory=dict)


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
                         "line_search_cuts": 0, "exact_resolves": 0}
        #: verdicts so far by status ("stable", "unstable", "not checked")
        self.stability_counts: dict[str, int] = {}
        #: where the path first lost stability (set by :meth:`run`), None while it has not
        self.stability_lost: dict | None = None
        self._last_mode = None
        #: the last line search's start and rejected trials (debug log)
        self._trace: list[str] = []
        #: (q, K, relative residual) of the last tangent Newton assembled
        self._tangent = None
        #: what the stability checks cost: tangents assembled for them, Newton tangents and
        #: factorisations reused
        self.stability_cost = {"tangents_assembled": 0, "tangents_reused": 0, "factorisations_reused": 0}
        #: reports of the "perturb" escapes (energies of the unstable state and the branches)
        self.perturbed: list[dict] = []
        #: energy line search: E at the current iterate and at its last trial (None: not evaluated)
        self._E_q = self._E_trial = None
        #: the shift of the last descent direction (:meth:`_descent_direction`)
        self._descent_sigma = 1e-3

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
            in_fiber = np.isin(bad, getattr(asm, "body", ()))  # an elastic fiber's cells: no phi
            first = (f"a fiber cell, J = {J_c[c]:.6g}" if in_fiber[0] else
                     f"J = {J_c[c]:.6g}, phi = {mat.phi0 / J_c[c]:.6g}")
            parts.append(f"{bad.size} of {len(J_c)} cells have a non-finite stress ({int(in_fiber.sum())} in "
                         f"the fiber; first: cell {c}, {first}; cells {bad[:8].tolist()})")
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

    def solve_at(self, q0, s, grown: bool = False, check: bool = True):
        """Newton at fixed stimulus from q0. Returns (q, history) with the stability verdict in
        ``history["stability"]`` (``check=False``: "not checked"); raises StepFailure."""
        q, hist = self._newton(q0, s, grown)
        hist["stability"] = self.stability(q, s) if check else StabilityVerdict.skipped("not asked")
        return q, hist

    # ------------------------------------------------------------------ stability
    def stability(self, q, s) -> StabilityVerdict:
        """The verdict of the converged state q (module docstring; counted in ``stability_counts``)."""
        opt = self.opt
        if opt.stability == "off":
            v = StabilityVerdict.skipped("switched off (solver.check_stability = false)")
        else:
            K, lu, source = self._tangent_for(q, s)
            if self._exact_inertia():
                v = st.inertia_check(K, self.cons, lu=lu, x0=self._last_mode)
            else:
                v = st.lobpcg_check(K, self.cons, precond=self._preconditioner(K), x0=self._last_mode)
            v.tangent = source
        if v.mode is not None:
            self._last_mode = v.mode
        return v

    def _tangent_for(self, q, s):
        """(K, symmetric factorisation of K_uu or None, which tangent) for the check of q: Newton's
        last tangent where it is q's or its iterate is within ``stability_reuse_residual``."""
        tan, cost = self._tangent, self.stability_cost
        if tan is not None and (tan[0] is q or tan[2] <= self.opt.stability_reuse_residual):
            K = tan[1]
            factor = getattr(self.lin, "factor", None)
            lu = factor[1] if factor is not None and factor[0] is K else None
            cost["tangents_reused"] += 1
            cost["factorisations_reused"] += lu is not None
            return K, lu if lu is not None else self._inertia_factor(K), (
                "converged state" if tan[0] is q else f"last Newton iterate (relative residual {tan[2]:.1e})")
        _, _, K = self.residual_q(q, s)
        cost["tangents_assembled"] += 1
        return K, self._inertia_factor(K), "converged state"

    def _exact_inertia(self) -> bool:
        """Whether tangents of this size are checked by their exact inertia (a factorisation):
        up to ``stability_max_dofs`` unknowns, or at any size with a direct linear solver (its
        factorisation exists anyway); else LOBPCG / CG with the AMG preconditioner."""
        return self.cons.n_q <= self.opt.stability_max_dofs or getattr(self.lin, "name", "") in ("direct", "pardiso")

    def _inertia_factor(self, K):
        """A symmetric factorisation of K for the check by the linear solver's own method where it
        has one (``inertia_factor``: PARDISO's, with its kept analysis), else None (the check
        factorises with SuperLU); only on the sizes the inertia check covers."""
        make = getattr(self.lin, "inertia_factor", None)
        if make is None or not self._exact_inertia():
            return None
        return make(K, self.cons)

    def _count(self, hist):
        status = hist["stability"].status
        self.stability_counts[status] = self.stability_counts.get(status, 0) + 1

    def _preconditioner(self, K):
        """The AMG preconditioner of the linear solver for K (None for a direct solver)."""
        lin = self.lin
        if not (hasattr(lin, "setup") and hasattr(lin, "preconditioner")):
            return None
        from gelkit_builtins.fe.linsolve import Bordered, reduce_blocks

        A = Bordered(*reduce_blocks(K, self.cons))
        lin.setup(A.K_uu, self.cons)
        return lin.preconditioner(A)

    # ------------------------------------------------------------------ Newton
    def _newton(self, q0, s, grown: bool = False, descent: bool = False):
        """Newton iterations at fixed s. ``descent``: minimise the energy from a pushed state
        ("perturb"): every direction comes from a positive definite shifted tangent
        (:meth:`_descent_direction`), so that Newton runs downhill from a saddle instead of back
        to it, with the energy line search (Armijo alone) and the descent's own caps."""
        opt = self.opt
        max_iter = opt.descent_max_iter if descent else opt.max_iter
        max_cuts = opt.descent_max_line_search_cuts if descent else opt.max_step_line_search_cuts
        max_krylov = opt.descent_max_krylov if descent else opt.max_step_krylov
        q = q0.copy()
        hist = {"residual": [], "krylov": [], "line_search": [], "linear": []}
        u, R, K = self.residual_q(q, s, hist=hist)
        r = np.linalg.norm(R) / self.scale
        self._tangent = (q, K, r)
        hist["residual"].append(r)
        #: the energy at q where the energy line search has it (its accepted trial's), else None
        self._E_q = self._E_trial = None
        r0 = max(r, 1e-300)
        fail_fast = grown and opt.fail_fast
        step_krylov = step_cuts = 0
        for it in range(max_iter + 1):
            if r < opt.tol:
                return q, hist
            if it == max_iter:
                break
            if not np.isfinite(r) or (r > opt.divergence * r0 and not descent):  # a descent's r0 is a saddle's
                raise StepFailure("residual diverged", hist)
            r_best = min(hist["residual"])
            if not descent and r > opt.max_residual_growth * r_best:  # a descent leaves a saddle: r rises
                raise StepFailure(f"the residual grew {r / r_best:.3g}-fold over the step's smallest "
                                  f"(cap max_residual_growth = {opt.max_residual_growth:g})", hist)
            w, alphas = opt.stall_window, hist["line_search"]
            if (w and not descent and len(alphas) >= w and max(alphas[-w:]) < 0.5
                    and r > 0.5 * hist["residual"][-w - 1]):
                raise StepFailure(f"stalled: {w} damped Newton steps (line search < 0.5) took the residual "
                                  f"from {hist['residual'][-w - 1]:.3g} to {r:.3g} (stall_window = {w})", hist)
            rtol = float(np.clip(max(r, 0.1 * opt.tol / r), 1e-12, opt.forcing_max))  # eta ~ r: quadratic
            dq, info = self._direction(K, R, rtol, not (fail_fast and it == 0), descent, hist)
            step_krylov += info.get("iterations", 0)
            if fail_fast and it == 0 and info.get("status") == "indefinite":
                raise StepFailure("indefinite tangent at the predictor of a grown step", hist)
            qt, rt, alpha, cuts = self._line_search(q, u, R, r, dq, s, hist, descent)
            step_cuts += cuts
            if qt is None and not descent and info.get("iterations", 0) > 0 and "direct" not in info.get("method", ""):
                # an inexact Krylov direction of a nearly singular tangent (unstable branch) may
                # not be a descent direction, or descend only for tiny steps: solve exactly, retry
                slope = float(R @ dq)
                if log.isEnabledFor(logging.DEBUG):
                    log.debug("s %.8g it %d r %.3e | %s %s %s it | R.d/|R||d| %+.2e | search failed [%s]: exact re-solve",
                              s, it, r, info.get("method"), info.get("status"), info.get("iterations", 0),
                              slope / max(np.linalg.norm(R) * np.linalg.norm(dq), 1e-300), " ".join(self._trace))
                dq, info = self._exact_direction(K, R, hist)
                qt, rt, alpha, cuts = self._line_search(q, u, R, r, dq, s, hist, descent)
                step_cuts += cuts
                if qt is None:
                    raise StepFailure(
                        f"line search found no admissible decrease, neither along the {info['krylov']} "
                        f"direction (R.d = {slope:+.2g}) nor along the re-solved {info['method']} one "
                        f"(R.d = {float(R @ dq):+.2g})", hist)
            hist["line_search"].append(alpha)
            if log.isEnabledFor(logging.DEBUG):
                log.debug("s %.8g it %d r %.3e | %s %s %s it%s | R.d/|R||d| %+.2e | alpha %.3g cuts %d [%s] | r_new %s",
                          s, it, r, info.get("method"), info.get("status"), info.get("iterations", 0),
                          f" shift {info['shift']:.3g}" if "shift" in info else "",
                          float(R @ dq) / max(np.linalg.norm(R) * np.linalg.norm(dq), 1e-300), alpha, cuts,
                          " ".join(self._trace), "-" if rt is None else f"{rt:.3e}")
            if qt is None:
                raise StepFailure(f"line search found no admissible decrease along the {info.get('method')} "
                                  f"direction (R.d = {float(R @ dq):+.2g})", hist)
            if fail_fast and alpha < 0.25:
                raise StepFailure(f"line search cut to {alpha:g} in a grown step", hist)
            converged = rt is not None and rt < opt.tol
            if not converged and (step_krylov > max_krylov or step_cuts > max_cuts):
                raise StepFailure(f"the {'descent' if descent else 'step'} cost {step_krylov} Krylov iterations "
                                  f"and {step_cuts} line-search cuts (caps {max_krylov}, {max_cuts})", hist)
            q = qt
            self._E_q = self._E_trial  # the accepted trial's energy, E(q) of the next search
            self.counters["newton"] += 1
            self._call("after_iteration", {"iteration": it + 1, "residual": rt, "alpha": alpha,
                                           "linear": info})
            if converged:
                hist["residual"].append(rt)
                return q, hist
            u, R, K = self.residual_q(q, s, hist=hist)
            r = np.linalg.norm(R) / self.scale
            self._tangent = (q, K, r)
            hist["residual"].append(r)
        raise StepFailure(f"no convergence in {max_iter} Newton iterations", hist)

    def _direction(self, K, R, rtol, indefinite_ok, descent, hist):
        """Newton direction -K^-1 R (with ``descent``: :meth:`_descent_direction`)."""
        if descent:
            return self._descent_direction(K, R, rtol, hist)
        return self._linear_solve(self.lin.solve, K, R, hist, rtol=rtol, indefinite_ok=indefinite_ok)

    def _descent_direction(self, K, R, rtol, hist):
        """-(K + sigma D)^-1 R, D = diag|K|, with sigma = 0 where K is positive definite, else the
        first of sigma_0 / 4, sigma_0, 4 sigma_0, ... (sigma_0 the last shift that served, at first
        twice the unstable mode's eigenvalue of the Jacobi-scaled tangent: ``_descent_sigma``)
        that makes the reduced shifted tangent positive definite: by its inertia (an exact
        factorisation, up to ``stability_max_dofs`` unknowns or with a direct solver), else as CG
        sees it (no negative curvature). Positive definite, it gives a descent direction that
        leaves a saddle along its unstable mode, by the factor -lambda / (lambda + sigma) of the
        push there per iteration, so sigma must stay near |lambda|: a shift chosen only to make
        R.d < 0 pointed back to the saddle (the pushed state's residual dominated by other
        components), and a fixed shift 1e-3 >> |lambda| ~ 1e-5 left it by 0.7 % per iteration.
        ``info["shift"]`` is sigma."""
        import scipy.sparse as sp

        exact = self._exact_inertia()
        diag = sp.diags(np.abs(K.diagonal()))
        sigma0 = self._descent_sigma
        shifts = [0.0] + [sigma0 * 4.0**k for k in range(-1, 16)]
        for shift in shifts:
            Ks = K if shift == 0.0 else (K + shift * diag).tocsr()
            last = shift == shifts[-1]
            if exact and not last and st.inertia_check(Ks, self.cons, eigen=False).status != st.STABLE:
                continue
            dq, info = self._linear_solve(self.lin.solve, Ks, R, hist, rtol=rtol, indefinite_ok=exact or last)
            if info.get("status") == "indefinite" and not last:
                continue
            if R @ dq < 0 or last:
                break
        if shift > 0:
            self._descent_sigma = shift
        return dq, {**info, "shift": shift}

    def _exact_direction(self, K, R, hist):
        """-K^-1 R by the linear solver's exact path (``solve_exact``: AMG's direct fallback where
        the size allows, else a Krylov solve at 1e-12), after an iterative one failed the line
        search. ``info["krylov"]`` names the iterative method that failed."""
        failed = hist["linear"][-1].get("method", "iterative") if hist["linear"] else "iterative"
        exact = getattr(self.lin, "solve_exact", None)
        if exact is not None:
            dq, info = self._linear_solve(exact, K, R, hist)
        else:
            dq, info = self._linear_solve(self.lin.solve, K, R, hist, rtol=1e-12, indefinite_ok=True)
        self.counters["exact_resolves"] += 1
        return dq, {**info, "krylov": failed}

    def _linear_solve(self, solve, K, R, hist, **kw):
        """-K^-1 R by ``solve(K, cons, -R, **kw)``, counted in the counters and ``hist``; a failed
        solve (e.g. SuperLU: exactly singular) or a non-finite correction fails the step."""
        try:
            dq, info = solve(K, self.cons, -R, **kw)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            raise StepFailure(f"linear solve failed ({exc})", hist) from None
        if not np.all(np.isfinite(dq)):
            raise StepFailure("linear solve returned a non-finite correction", hist)
        self.counters["linear_solves"] += 1
        self.counters["krylov"] += info.get("iterations", 0)
        hist["krylov"].append(info.get("iterations", 0))
        hist["linear"].append({k: v for k, v in info.items() if k != "cg_history"})
        return dq, info

    def _line_search(self, q, u, R, r, dq, s, hist, descent):
        """The line search ``line_search`` names (module docstring); a descent always searches on
        the energy (it leaves a saddle, so its residual rises)."""
        if self.opt.line_search == "energy" or descent:
            return self._energy_line_search(q, u, R, r, dq, s, hist, descent=descent)
        return self._residual_line_search(q, r, dq, s, hist)

    def _energy_line_search(self, q, u, R, r, dq, s, hist, descent=False):
        """Armijo backtracking on the energy from the fraction-to-boundary step (module
        docstring). Returns (q_trial, residual or None, alpha, cuts); q_trial None on failure.
        A trial beyond half the fraction-to-boundary length a_b < 1 (some Gauss point near its
        barrier) must also not raise the residual norm (not with ``descent``, which leaves a
        saddle and so raises it)."""
        opt, asm = self.opt, self.asm
        du = self.cons.T @ dq
        alpha = asm.max_step(u, du, opt.boundary_fraction, opt.admissible_margin, cap=1.0)
        near = 0.5 * alpha if alpha < 1.0 and not descent else np.inf
        slope = float(R @ dq)
        # E(q): the previous search's accepted trial computed it (also kept for a retry at q)
        E0 = self._E_q = asm.energy(u, s) if self._E_q is None else self._E_q
        self._E_trial = None
        resolvable = slope < 0 and abs(alpha * slope) > 1e-10 * max(abs(E0), 1e-300)
        cuts = 0
        alpha_min = 0.5 ** opt.max_line_search  # as small as the halving rule gets
        trace = self._trace = [f"a_max {alpha:.3g} {'energy' if resolvable else 'residual'}"]
        while alpha >= alpha_min and cuts < opt.max_line_search:
            qt = q + alpha * dq
            ut = self.cons.expand(qt)
            # admissible by construction (a round-off guard); the energy checks it on its own
            # kinematics (inf where it fails), so only a non-finite energy needs the separate check
            if resolvable:
                Et = self._E_trial = asm.energy(ut, s, opt.admissible_margin)
                admissible = bool(np.isfinite(Et)) or asm.admissible(ut, opt.admissible_margin)
            else:
                admissible = asm.admissible(ut, opt.admissible_margin)
            if admissible:
                if resolvable:
                    if Et <= E0 + opt.armijo * alpha * slope:
                        if alpha <= near:
                            return qt, None, alpha, cuts
                        _, Rt, _ = self.residual_q(qt, s, tangent=False, hist=hist)
                        rt = np.linalg.norm(Rt) / self.scale
                        if rt <= opt.boundary_residual_growth * r:
                            return qt, rt, alpha, cuts
                        trace.append(f"{alpha:.3g}:r*{rt / r:.2g}")
                        Et = np.inf  # near the barrier with a rising residual: back off
                    else:
                        trace.append(f"{alpha:.3g}:dE/|aRd| {(Et - E0) / abs(alpha * slope):+.2g}")
                    # minimiser of the quadratic through E0, slope and Et, kept in [0.1, 0.5] alpha
                    if np.isfinite(Et):
                        a_new = -slope * alpha**2 / (2 * (Et - E0 - slope * alpha))
                        a_new = float(np.clip(a_new, 0.1 * alpha, 0.5 * alpha))
                    else:  # the residual rule's trial: the largest power of 2 below, else half
                        p2 = 2.0 ** np.floor(np.log2(alpha))
                        a_new = float(p2 if p2 < alpha else 0.5 * alpha)
                elif descent and slope < 0:  # an energy change below round-off: the positive definite model's step
                    return qt, None, alpha, cuts
                else:
                    _, Rt, _ = self.residual_q(qt, s, tangent=False, hist=hist)
                    rt = np.linalg.norm(Rt) / self.scale
                    if rt < (1 - 1e-4 * alpha) * r:
                        return qt, rt, alpha, cuts
                    trace.append(f"{alpha:.3g}:r*{rt / r:.2g}")
                    a_new = 0.5 * alpha
            else:
                trace.append(f"{alpha:.3g}:inadmissible")
                a_new = 0.5 * alpha
            alpha = a_new
            cuts += 1
            self.counters["line_search_cuts"] += 1
        return None, None, 0.0, cuts

    def _residual_line_search(self, q, r, dq, s, hist):
        """The older rule: halve from 1, rejecting inadmissible trials, until |R| falls."""
        opt = self.opt
        alpha, cuts = 1.0, 0
        trace = self._trace = []
        for _ in range(opt.max_line_search):
            qt = q + alpha * dq
            if self.asm.admissible(self.cons.expand(qt), opt.admissible_margin):
                _, Rt, _ = self.residual_q(qt, s, tangent=False, hist=hist)
                rt = np.linalg.norm(Rt) / self.scale
                if rt < (1 - 1e-4 * alpha) * r:
                    return qt, rt, alpha, cuts
                trace.append(f"{alpha:.3g}:r*{rt / r:.2g}")
            else:
                trace.append(f"{alpha:.3g}:inadmissible")
            alpha *= 0.5
            cuts += 1
            self.counters["line_search_cuts"] += 1
        return None, None, 0.0, cuts

    def _predictor(self, q, q_prev, ratio, dq=None):
        """The start of the next load step: the secant q + ratio (q - q_prev) where it is admissible
        (energy rule: where the whole of it stays inside the fraction-to-boundary set, every Gauss
        point keeping at least 1 - ``boundary_fraction`` of its distance to the boundary), else the
        last converged state q itself (the same object). ``shorten_predictor`` instead shortens
        an energy-rule secant to the fraction-to-boundary length (module docstring)."""
        opt = self.opt
        if not opt.predictor:
            return q
        if dq is None:
            dq = (q - q_prev) * ratio
        u = self.cons.expand(q)
        if opt.line_search == "energy":
            a = self.asm.max_step(u, self.cons.T @ dq, opt.boundary_fraction, opt.admissible_margin, cap=1.0)
            if a < 1.0 and not opt.shorten_predictor:
                log.debug("secant predictor dropped: it would use up the fraction-to-boundary at %.3g of it", a)
                return q
            dq = a * dq
        qp = q + dq
        if self.asm.admissible(self.cons.expand(qp), opt.admissible_margin):
            return qp
        log.debug("secant predictor dropped: inadmissible")
        return q

    def _extrapolation(self, path, t_new):
        """``predictor_order`` 2: the step q(t_new) - q of the parabola through the last three
        accepted states (t, q) of ``path`` (Lagrange), None with fewer (the secant then)."""
        if self.opt.predictor_order < 2 or len(path) < 3:
            return None
        (t0, q0), (t1, q1), (t2, q2) = path
        l0 = (t_new - t1) * (t_new - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (t_new - t0) * (t_new - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (t_new - t0) * (t_new - t1) / ((t2 - t0) * (t2 - t1))
        return l0 * q0 + l1 * q1 + (l2 - 1.0) * q2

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
        if hist["stability"].status == UNSTABLE:
            q, hist = self._on_unstable(stimulus, None, None, 0.0, q, hist, steps)
        self._count(hist)
        self.last_q = q
        rec = record(0.0, s0, q, self.cons.expand(q), hist, time.perf_counter() - t0)
        steps.append(rec)
        self._call("after_step", rec, self.cons.expand(q))
        t, dt = 0.0, 1.0 / opt.initial_substeps
        q_prev, dt_prev = None, None
        path = [(0.0, q)]  # the last accepted states (t, q), for the quadratic predictor
        failures = []
        self.failures = failures
        cut = 0
        while t < 1.0 - 1e-14:
            dt = min(dt, 1.0 - t)
            t_new = t + dt if 1.0 - (t + dt) > 1e-12 else 1.0
            s = stimulus(t_new)
            self._call("before_step", t_new, s)
            q_start = q if q_prev is None else self._predictor(q, q_prev, (t_new - t) / dt_prev,
                                                               self._extrapolation(path, t_new))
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
                log.debug("step t %.6g -> %.6g failed: %s", t, t_new, e.reason)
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
                        f"the last attempt aimed at {name} = {s:.10g}. {len(steps)} finished step(s) are kept."
                        + self._unstable_branch_hint(),
                        step=len(steps), stimulus=s, reached=stimulus(t),
                        history={"failures": failures, "steps": steps}, locate=False) from None
                continue
            if hist["stability"].status == UNSTABLE:
                q_new, hist = self._on_unstable(stimulus, t, q, t_new, q_new, hist, steps)
            self._count(hist)
            log.debug("step t %.6g -> %.6g accepted after %d iteration(s)", t, t_new, len(hist["residual"]) - 1)
            cut = 0
            q_prev, dt_prev = q, t_new - t
            path = (path + [(t_new, q_new)])[-3:]
            q, t = q_new, t_new
            self.last_q = q
            rec = record(t, s, q, self.cons.expand(q), hist, time.perf_counter() - ts)
            steps.append(rec)
            self._call("after_step", rec, self.cons.expand(q))
            if len(hist["residual"]) - 1 <= opt.easy_iterations:
                dt *= opt.growth
        return steps

    # ------------------------------------------------------------------ unstable states
    def _unstable_branch_hint(self) -> str:
        """What a step failure on an unstable branch ("warn" carried on along it) most likely is,
        and what to do: the branch may turn back in the stimulus (no equilibrium of it ahead),
        where the tangent is nearly singular and Newton stalls."""
        lost = self.stability_lost
        if lost is None or self.opt.on_unstable != "warn":
            return ""
        return (f" The path had been on an unstable branch since {self.stimulus_name} = "
                f"{lost['stimulus_unstable']:.8g} (on_unstable = 'warn' follows it); near a turning point of "
                f"that branch there is no equilibrium of it ahead and the tangent is nearly singular. "
                f"on_unstable = 'perturb' follows the lower-energy stable branch instead, and 'stop' ends the "
                f"run where stability is lost.")

    def _on_unstable(self, stimulus, t, q, t_new, q_new, hist, steps):
        """An accepted step came out unstable: locate the onset (first time), then warn, stop or
        perturb (``on_unstable``). Returns the state and history to accept."""
        opt, name = self.opt, self.stimulus_name
        v = hist["stability"]
        if self.stability_lost is None:
            lost = {"step": len(steps), "stimulus_unstable": stimulus(t_new), "negative": v.negative,
                    "min_eigenvalue": v.min_eigenvalue, "method": v.method}
            if t is None:
                lost["stimulus_stable"] = None
            else:
                lost.update(self._bisect_onset(stimulus, t, q, t_new, q_new))
            self.stability_lost = lost
            if t is None:
                where = f"at the initial state {name} = {lost['stimulus_unstable']:.10g}"
            else:
                lo, hi = distinct_digits(lost["stimulus_stable"], lost["stimulus_unstable"])
                where = f"between {name} = {lo} (stable) and {hi} (unstable)"
            detail = (f"{v.negative} negative eigenvalue(s) of the reduced tangent"
                      if v.negative is not None else f"smallest eigenvalue {v.min_eigenvalue:.3g}")
            lost["message"] = f"the equilibrium path loses stability {where}: {detail}"
            if opt.on_unstable == "stop":
                raise ConvergenceError(
                    f"load step {len(steps)}: {lost['message']}; on_unstable = 'stop' ends the run "
                    f"there. {len(steps)} stable step(s) are kept.", step=len(steps),
                    stimulus=stimulus(t_new), reached=stimulus(t) if t is not None else None,
                    history={"steps": steps, "stability_lost": lost}, locate=False)
            import warnings

            warnings.warn(f"gelkit: {lost['message']}; on_unstable = '{opt.on_unstable}' "
                          + ("follows the lower-energy branch where one is found" if opt.on_unstable == "perturb"
                             else "continues along the unstable branch (the steps are marked in the CSV)"),
                          StabilityWarning, stacklevel=2)
        if opt.on_unstable == "perturb":
            return self._perturb(q_new, stimulus(t_new), hist)
        return q_new, hist

    def _bisect_onset(self, stimulus, t_lo, q_lo, t_hi, q_hi=None) -> dict:
        """Bisect [t_lo (stable), t_hi (unstable)] for the stimulus where stability is lost.

        Each midpoint's Newton starts from the chord between the bracket's two converged states
        (q_lo, q_hi), halfway along it, where that is admissible: both ends lie on the path, so
        the chord's midpoint is within the path's curvature times the bracket's width squared of
        the midpoint's equilibrium, and its starting residual falls about 4-fold per halving
        (from q_lo 2-fold: its distance is of the bracket's width). Where Newton fails from the
        chord (near the onset the tangent is nearly singular, and a damped phase may stall) it
        starts again from q_lo, as without q_hi."""
        for _ in range(self.opt.onset_bisections):
            t_mid = 0.5 * (t_lo + t_hi)
            starts = [q_lo]
            if q_hi is not None:
                chord = 0.5 * (q_lo + q_hi)
                if self.asm.admissible(self.cons.expand(chord), self.opt.admissible_margin):
                    starts.insert(0, chord)
            for k, start in enumerate(starts):
                try:
                    q_mid, h = self.solve_at(start, stimulus(t_mid))
                    break
                except StepFailure as e:
                    if k + 1 < len(starts):
                        log.debug("onset bisection at %.10g: Newton from the chord failed (%s); from the "
                                  "stable end", stimulus(t_mid), e.reason)
            else:
                break
            if h["stability"].status == UNSTABLE:
                t_hi, q_hi = t_mid, q_mid
            elif h["stability"].status == "stable":
                t_lo, q_lo = t_mid, q_mid
            else:
                break
        return {"stimulus_stable": stimulus(t_lo), "stimulus_unstable": stimulus(t_hi)}

    def _perturb(self, q, s, hist):
        """Push q along its unstable mode both ways, relax each with descent Newton, and follow
        the lowest-energy stable branch found below the unstable state's energy. The report
        (energies, branches, where the mode lives) goes to ``hist["perturb"]`` and
        ``self.perturbed``."""
        from gelkit_builtins.fe.stability import material_convexity, mode_localisation

        asm, cons, opt = self.asm, self.cons, self.opt
        v = hist["stability"]
        u = cons.expand(q)
        E_u = asm.energy(u, s)
        size = float(np.ptp(asm.mesh.points, axis=0).max())
        report = {"stimulus": s, "energy_unstable": E_u, "branches": [], "followed": None,
                  "mode": mode_localisation(asm, cons, u, v.mode)}
        best = None
        for sign in (1.0, -1.0):
            d = sign * v.mode
            du = cons.T @ d
            a = 1e-4 * size / max(float(np.abs(du).max()), 1e-300)
            a_max = asm.max_step(u, du, opt.boundary_fraction, opt.admissible_margin, cap=1e6 * a)
            a = min(a, 0.5 * a_max)
            E_a = asm.energy(cons.expand(q + a * d), s)
            while 2 * a <= a_max:  # follow the mode downhill while the energy falls
                E_2a = asm.energy(cons.expand(q + 2 * a * d), s)
                if E_2a >= E_a:
                    break
                a, E_a = 2 * a, E_2a
            self._descent_sigma = 2 * abs(v.min_eigenvalue) if v.min_eigenvalue else 1e-3
            try:
                q_b, h_b = self._newton(q + a * d, s, descent=True)
            except StepFailure as e:
                report["branches"].append({"sign": sign, "converged": False, "reason": e.reason})
                continue
            v_b = self.stability(q_b, s)
            h_b["stability"] = v_b
            E_b = asm.energy(cons.expand(q_b), s)
            moved = float(np.linalg.norm(cons.T @ (q_b - q), np.inf))
            report["branches"].append({"sign": sign, "converged": True, "energy": E_b,
                                       "stability": v_b.status, "max_displacement_change": moved})
            if v_b.status == "stable" and E_b < E_u - 1e-12 * abs(E_u) and (best is None or E_b < best[0]):
                best = (E_b, q_b, h_b, sign)
        self.perturbed.append(report)
        # the homogeneous theory at the Gauss points of the state the path goes on from
        report["material"] = material_convexity(asm, cons.expand(q if best is None else best[1]), s)
        if best is None:
            hist["perturb"] = report
            return q, hist
        report["followed"] = best[3]
        best[2]["perturb"] = report
        return best[1], best[2]


class StabilityWarning(UserWarning):
    """The equilibrium path lost stability (``on_unstable = "warn"`` or ``"perturb"``)."""
