"""Linear solves of the reduced tangent system  (T^T K T) dq = r: the interface and what every
solver shares.

The unknowns split into local DOFs (u) and a few macroscopic DOFs (m, one column each coupling
to a whole face). The reduced matrix is kept as blocks

    [ K_uu  K_um ]   K_uu = T_u^T K T_u  (sparse, element-local couplings only)
    [ K_mu  K_mm ]   K_um = T_u^T K T_m  (n_u x n_m),  K_mm (n_m x n_m)

(:func:`reduce_blocks`, :class:`Bordered`), so a preconditioner only ever sees K_uu and the
macroscopic DOFs are eliminated by a Schur complement. A linear solver is any
:class:`LinearSolver`; the ones that ship:

- :class:`gelkit_builtins.fe.direct.DirectSolver` (``linear = "direct"``): SciPy SuperLU;
- :class:`gelkit_builtins.fe.amg.AMGSolver` (``linear = "amg"``): CG preconditioned by pyamg
  smoothed aggregation, with the aggregation strategy of
  :mod:`gelkit_builtins.fe.geometric_aggregation` on the cell meshes.

The FE solver takes either the name (through
:func:`gelkit_builtins.fe.linear_solvers.make_linear_solver`) or a solver object
(``HexFESolver.Params(linear=AMGSolver(...))``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
import scipy.sparse as sp


class LinearSolver(ABC):
    """Solves one reduced tangent system per Newton iteration.

    ``solve(K, cons, rhs, rtol, indefinite_ok)`` returns ``(x, info)`` with x the reduced
    correction (length ``cons.n_q``) and ``info`` a dict with at least ``method`` (str),
    ``iterations`` (Krylov iterations, 0 for a direct solve) and ``status`` ("ok", "maxiter" or
    "indefinite"; "indefinite" only when ``indefinite_ok`` is False and the solver met negative
    curvature: the caller cuts the load step). ``rtol`` is the relative residual an iterative
    solver must reach; a direct solver may ignore it. ``new_step()`` is called by Newton before
    each load step: a solver that keeps state (a factorisation, an AMG hierarchy) decides there
    what to keep. ``timings`` accumulates seconds under ``setup``, ``solve`` and ``reduce``.
    """

    name: ClassVar[str] = "linear"

    def __init__(self):
        self.timings = {"setup": 0.0, "solve": 0.0, "reduce": 0.0}

    def new_step(self) -> None:
        """A new load step begins (stateless solvers: nothing to do)."""

    @abstractmethod
    def solve(self, K, cons, rhs, rtol: float | None = 1e-8, indefinite_ok: bool = True) -> tuple[np.ndarray, dict]:
        """(x, info) of the reduced system T^T K T x = rhs (class docstring)."""

    def describe(self) -> dict:
        """What this solver is and what it last built, for run.json (JSON-ready)."""
        return {"name": self.name, "repr": repr(self)}


def reduce_blocks(K, cons):
    """(K_uu csr, K_um csr, K_mm dense) of T^T K T."""
    Tu, Tm = cons.T_u, cons.T_m
    sel = None
    if cons.rows is not None:  # a reduced assembler's K lives on cons.rows (K symmetric)
        off = np.ones(K.shape[0], dtype=bool)
        off[cons.rows] = False
        if cons.select is not None and not np.diff(K.indptr)[off].any():
            sel = cons.select
    elif cons.kind == "eighth":
        sel = cons.T_u_rows  # pure selection: the row of each local column
    if sel is not None:
        Kc = K[sel]
        K_uu = Kc[:, sel].tocsr()
    else:
        K_uu = (Tu.T @ (K @ Tu)).tocsr()
        Kc = Tu.T @ K
    K_um = (Kc @ Tm).tocsr() if cons.n_m else sp.csr_matrix((cons.n_u, 0))
    # K times the few dense macroscopic columns: cheaper than the sparse-sparse product
    K_mm = Tm.T @ (K @ Tm.toarray()) if cons.n_m else np.zeros((0, 0))
    K_uu.sort_indices()
    return K_uu, K_um, K_mm


class Bordered:
    """The reduced matrix as blocks (K_uu sparse, K_um sparse, K_mm dense): product and assembly."""

    def __init__(self, K_uu, K_um, K_mm):
        self.K_uu, self.K_um, self.K_mm = K_uu, K_um, K_mm
        self.n_u, self.n_m = K_uu.shape[0], K_mm.shape[0]
        #: K_um^T, made once (each ``K_um.T`` would build a new matrix, once per Krylov iteration)
        self.K_mu = K_um.T.tocsr()

    def matvec(self, x):
        xu, xm = x[: self.n_u], x[self.n_u:]
        yu = self.K_uu @ xu
        if self.n_m:
            yu = yu + self.K_um @ xm
            ym = self.K_mu @ xu + self.K_mm @ xm
            return np.concatenate([yu, ym])
        return yu

    def factor_solve(self, lu, symmetric_schur: bool = False):
        """(solve, S): ``solve(b)`` = A^-1 b with K_uu factorised as ``lu`` (``lu.solve``) and the
        macroscopic DOFs by the Schur complement S = K_mm - K_mu K_uu^-1 K_um (made once here,
        symmetrised with ``symmetric_schur``); S is None without macroscopic DOFs."""
        if not self.n_m:
            return lu.solve, None
        n_u, K_mu = self.n_u, self.K_mu
        Z = lu.solve(self.K_um.toarray())
        S = self.K_mm - K_mu @ Z
        if symmetric_schur:
            S = 0.5 * (S + S.T)

        def solve(b):
            yu = lu.solve(b[:n_u])
            xm = np.linalg.solve(S, b[n_u:] - K_mu @ yu)
            return np.concatenate([yu - Z @ xm, xm])

        return solve, S

    def matrix(self):
        if not self.n_m:
            return self.K_uu.tocsc()
        return sp.bmat([[self.K_uu, self.K_um], [self.K_mu, sp.csr_matrix(self.K_mm)]], format="csc")




def pcg(matvec, b, prec, rtol, maxiter):
    """Preconditioned CG. Returns (x, iterations, history, status) with status 'ok', 'maxiter'
    or 'indefinite' (negative curvature p.Ap <= 0 or r.z <= 0)."""
    x = np.zeros_like(b)
    r = b.copy()
    nb = np.linalg.norm(b)
    hist = [1.0]
    if nb == 0:
        return x, 0, hist, "ok"
    z = prec(r)
    rz = r @ z
    if rz <= 0:
        return x, 0, hist, "indefinite"
    p = z.copy()
    for it in range(1, maxiter + 1):
        Ap = matvec(p)
        pAp = p @ Ap
        if pAp <= 0:
            return x, it, hist, "indefinite"
        a = rz / pAp
        x += a * p
        r -= a * Ap
        rel = np.linalg.norm(r) / nb
        hist.append(rel)
        if rel < rtol:
            return x, it, hist, "ok"
        z = prec(r)
        rz_new = r @ z
        if rz_new <= 0:
            return x, it, hist, "indefinite"
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, maxiter, hist, "maxiter"
