"""Adaptive load stepping and Newton's method with an admissible line search.

The load parameter t runs from 0 to 1; ``stimulus(t)`` gives the model's stimulus (chi or T).
Each step starts from a secant predictor (kept only if admissible), Newton iterates on the
reduced residual R = T^T f(T q + g), and a backtracking line search accepts a trial only if
every Gauss point stays admissible (J > phi0, i.e. phi < 1) and the residual norm falls.
Residual norms are relative to the force scale mu * ||int |grad N| dV|| (mu the gel's shear
modulus), so the tolerance is dimensionless. A failed step is halved; easy steps grow x1.5.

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


@dataclass
class StepFailure(Exception):
    reason: str
    history: dict = field(default_factory=dict)


class Newton:
    """Drives an :class:`Assembler` with :class:`Constraints` and a linear solver."""

    def __init__(self, assembler, constraints, linear, options: NewtonOptions | None = None):
        self.asm, self.cons, self.lin = assembler, constraints, linear
        self.opt = options or NewtonOptions()
        self.scale = assembler.force_scale()
        self.hooks = {"before_step": [], "after_iteration": [], "after_step": []}
        self.counters = {"newton": 0, "krylov": 0, "linear_solves": 0, "cutbacks": 0,
                         "line_search_cuts": 0}

    def _call(self, name, *args):
        for h in self.hooks[name]:
            h(*args)

    def residual_q(self, q, s, tangent=True):
        u = self.cons.expand(q)
        out = self.asm.residual(u, s, tangent=tangent)
        if tangent:
            f, K = out
            return u, self.cons.T.T @ f, K
        return u, self.cons.T.T @ out, None

    def solve_at(self, q0, s):
        """Newton at fixed stimulus from q0. Returns (q, history); raises StepFailure."""
        opt = self.opt
        q = q0.copy()
        hist = {"residual": [], "krylov": [], "line_search": [], "linear": []}
        u, R, K = self.residual_q(q, s)
        r = np.linalg.norm(R) / self.scale
        hist["residual"].append(r)
        r0 = max(r, 1e-300)
        for it in range(opt.max_iter + 1):
            if r < opt.tol:
                return q, hist
            if it == opt.max_iter:
                break
            if not np.isfinite(r) or r > opt.divergence * r0:
                raise StepFailure("residual diverged", hist)
            rtol = float(np.clip(0.1 * opt.tol / r, 1e-12, 1e-4))
            dq, info = self.lin.solve(K, self.cons, -R, rtol=rtol)
            self.counters["linear_solves"] += 1
            self.counters["krylov"] += info.get("iterations", 0)
            hist["krylov"].append(info.get("iterations", 0))
            hist["linear"].append({k: v for k, v in info.items() if k != "cg_history"})
            alpha, accepted = 1.0, False
            for _ in range(opt.max_line_search):
                qt = q + alpha * dq
                ut = self.cons.expand(qt)
                if self.asm.admissible(ut, opt.admissible_margin):
                    Rt = self.cons.T.T @ self.asm.residual(ut, s, tangent=False)
                    rt = np.linalg.norm(Rt) / self.scale
                    if np.isfinite(rt) and rt < (1 - 1e-4 * alpha) * r:
                        accepted = True
                        break
                alpha *= 0.5
                self.counters["line_search_cuts"] += 1
            hist["line_search"].append(alpha if accepted else 0.0)
            if not accepted:
                raise StepFailure("line search found no admissible decrease", hist)
            q = qt
            self.counters["newton"] += 1
            self._call("after_iteration", {"iteration": it + 1, "residual": rt, "alpha": alpha,
                                           "linear": info})
            if rt < opt.tol:
                hist["residual"].append(rt)
                return q, hist
            u, R, K = self.residual_q(q, s)
            r = np.linalg.norm(R) / self.scale
            hist["residual"].append(r)
        raise StepFailure(f"no convergence in {opt.max_iter} Newton iterations", hist)

    def run(self, stimulus, q0=None, record=None):
        """March t from 0 to 1. ``record(t, s, q, u, hist)`` builds each step's record.

        Returns the list of step records. Raises ConvergenceError (carrying the finished
        records in ``history['steps']``) when a step cannot be completed.
        """
        opt = self.opt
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
        self.last_q = q
        rec = record(0.0, s0, q, self.cons.expand(q), hist, time.perf_counter() - t0)
        steps.append(rec)
        self._call("after_step", rec, self.cons.expand(q))
        t, dt = 0.0, 1.0 / opt.initial_substeps
        q_prev, dt_prev = None, None
        failures = []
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
                q_new, hist = self.solve_at(q_start, s)
            except StepFailure as e:
                cut += 1
                self.counters["cutbacks"] += 1
                failures.append({"t": t_new, "stimulus": s, "reason": e.reason, **e.history})
                dt *= 0.5
                if cut > opt.max_cutbacks or dt < opt.min_step:
                    raise ConvergenceError(
                        f"step failed after {cut} cut-backs: {e.reason}", step=len(steps), stimulus=s,
                        reached=stimulus(t), history={"failures": failures, "steps": steps}) from None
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
        self.failures = failures
        return steps
