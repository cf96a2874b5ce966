"""The direct linear solver: SciPy SuperLU on K_uu, the macroscopic DOFs by an exact Schur step."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla

from gelkit_builtins.fe.linsolve import Bordered, LinearSolver, reduce_blocks


class DirectSolver(LinearSolver):
    """SciPy SuperLU on K_uu with the macroscopic DOFs by an exact Schur complement
    (factorising the bordered matrix lets the dense face rows spoil the ordering).
    Indefinite tangents are fine (LU with partial pivoting)."""

    name = "direct"

    def __init__(self, permc_spec: str = "COLAMD"):
        super().__init__()
        self.permc_spec = permc_spec
        self.last = None  # (unknowns, nnz of K_uu, nnz of L + U) of the last factorisation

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
        t1 = time.perf_counter()
        lu = spla.splu(A.K_uu.tocsc(), permc_spec=self.permc_spec)
        self.last = (A.n_u, int(A.K_uu.nnz), int(lu.L.nnz + lu.U.nnz))
        t2 = time.perf_counter()
        n_u = A.n_u
        if A.n_m:
            Z = lu.solve(A.K_um.toarray())
            S = A.K_mm - A.K_um.T @ Z
            yu = lu.solve(rhs[:n_u])
            xm = np.linalg.solve(S, rhs[n_u:] - A.K_um.T @ yu)
            x = np.concatenate([yu - Z @ xm, xm])
        else:
            x = lu.solve(rhs)
        t3 = time.perf_counter()
        self.timings["reduce"] += t1 - t0
        self.timings["setup"] += t2 - t1
        self.timings["solve"] += t3 - t2
        res = np.linalg.norm(A.matvec(x) - rhs) / max(np.linalg.norm(rhs), 1e-300)
        return x, {"method": "direct", "iterations": 0, "status": "ok", "residual": float(res),
                   "reduce_time": t1 - t0, "factor_time": t2 - t1, "solve_time": t3 - t2}
