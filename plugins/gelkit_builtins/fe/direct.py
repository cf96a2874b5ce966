"""The direct linear solver: SciPy SuperLU on K_uu, the macroscopic DOFs by an exact Schur step."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla

from gelkit_builtins.fe.linsolve import Bordered, LinearSolver, reduce_blocks


class DirectSolver(LinearSolver):
    """SciPy SuperLU on K_uu with the macroscopic DOFs by an exact Schur complement
    (factorising the bordered matrix lets the dense face rows spoil the ordering).

    The tangent is symmetric, so K_uu is first factorised in SuperLU's symmetric mode (minimum
    degree on K + K^T, diagonal pivots): P K_uu P^T = L U with U = D L^T, whose diagonal signs
    are K_uu's inertia (Sylvester), so the stability check of a converged state reuses this
    factorisation (``factor``) instead of making its own. It is less fill than COLAMD with
    partial pivoting on the cell tangents (hex8/hex27, 800-1400 unknowns). Where the
    diagonal pivots fail (a pivot off the diagonal, an exactly zero pivot, or a solve residual
    above ``max_residual`` on an indefinite tangent) it refactorises with partial pivoting
    (``permc_spec``), which handles any nonsingular tangent."""

    name = "direct"
    #: relative residual of a symmetric-mode solve above which it is redone with partial pivoting
    max_residual = 1e-9

    def __init__(self, permc_spec: str = "COLAMD"):
        super().__init__()
        self.permc_spec = permc_spec
        self.last = None  # (unknowns, nnz of K_uu, nnz of L + U) of the last factorisation
        #: (K, splu) of the last solve when its factorisation is a symmetric L D L^T (perm_r ==
        #: perm_c), else None: the inertia of K_uu for the stability check
        self.factor = None

    def __repr__(self):
        head = f"DirectSolver(SuperLU, {self.permc_spec} ordering"
        if self.last is None:
            return head + ", nothing factorised yet)"
        n, nnz, fill = self.last
        return (f"{head}; last factorisation: {n} unknowns, {nnz} nonzeros, L+U {fill} nonzeros "
                f"(fill {fill / max(nnz, 1):.1f}x))")

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        t0 = time.perf_counter()
        A = Bordered(*reduce_blocks(K, cons))
        K_uu = A.K_uu.tocsc()
        t1 = time.perf_counter()
        self.factor = None
        factor_time = solve_time = 0.0
        x = res = None
        try:
            lu = spla.splu(K_uu, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        except RuntimeError:  # an exactly zero diagonal pivot
            lu = None
        if lu is not None and np.array_equal(lu.perm_r, lu.perm_c):
            t2 = time.perf_counter()
            x = A.factor_solve(lu)[0](rhs)
            res = np.linalg.norm(A.matvec(x) - rhs) / max(np.linalg.norm(rhs), 1e-300)
            factor_time, solve_time = t2 - t1, time.perf_counter() - t2
            if np.isfinite(res) and res <= self.max_residual:
                self.factor = (K, lu)
            else:
                x = None
        if x is None:  # partial pivoting
            t2 = time.perf_counter()
            lu = spla.splu(K_uu, permc_spec=self.permc_spec)
            t3 = time.perf_counter()
            x = A.factor_solve(lu)[0](rhs)
            factor_time += t3 - t2
            solve_time += time.perf_counter() - t3
            res = np.linalg.norm(A.matvec(x) - rhs) / max(np.linalg.norm(rhs), 1e-300)
        self.last = (A.n_u, int(A.K_uu.nnz), int(lu.L.nnz + lu.U.nnz))
        self.timings["reduce"] += t1 - t0
        self.timings["setup"] += factor_time
        self.timings["solve"] += solve_time
        return x, {"method": "direct", "iterations": 0, "status": "ok", "residual": float(res),
                   "symmetric": self.factor is not None,
                   "reduce_time": t1 - t0, "factor_time": factor_time, "solve_time": solve_time}
