"""Stability of a converged equilibrium: is the reduced tangent T^T K T positive definite?

With a free macroscopic stretch and no external work the equilibrium states are the stationary
points of the cell's energy (:meth:`Assembler.energy`); a state is stable (a local minimum) when
the reduced tangent, the Hessian of the energy in the unknowns q (local displacements and the
macroscopic stretches), is positive definite. Two methods, by size:

``inertia`` (up to the direct-solver sizes): K_uu = P^T L D L^T P by SuperLU with diagonal
    pivots in symmetric mode (perm_r == perm_c is checked: then P K_uu P^T = L U with U = D L^T
    and the signs of U's diagonal are K_uu's inertia, Sylvester's law), or the PARDISO solver's
    L D L^T where it ran without perturbed pivots (its own count); the macroscopic block adds
    the inertia of its Schur complement S = K_mm - K_mu K_uu^-1 K_um (Haynsworth). The count is
    exact. The smallest eigenvalue is then found by shift-invert Lanczos about 0 with the same
    factors (ARPACK), enough eigenpairs to hold every negative one the inertia counted.
``lobpcg`` (larger): LOBPCG for the smallest eigenvalue, preconditioned with the AMG hierarchy
    the linear solver built for the step, warm-started from the previous step's mode. A negative
    Rayleigh quotient proves instability (a direction of negative curvature); a positive
    estimate is called stable only when LOBPCG converged; otherwise the verdict is
    "not checked" with the reason.

Eigenvalues are those of the Jacobi-scaled tangent D^-1/2 T^T K T D^-1/2 (D its diagonal): the
scaling is a congruence (it keeps the signs, Sylvester) and makes the number dimensionless, the
largest eigenvalue of order one. The mode (eigenvector in q, unit 2-norm in the unscaled
unknowns) is kept on the verdict for the "perturb" option of :class:`Newton`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from gelkit_builtins.fe.linsolve import Bordered, reduce_blocks

#: verdicts written to the cell CSV's ``stability`` column
STABLE, UNSTABLE, NOT_CHECKED = "stable", "unstable", "not checked"
#: up to this many unknowns the smallest eigenvalue comes from a dense eigensolver, above from
#: shift-invert Lanczos with the factors. Small: from n = 32 on, numpy's eigh hands its work to
#: the BLAS threads, which on a loaded machine costs far more CPU time than the shift-invert path
#: at the same size
DENSE_MAX = 24
#: Lanczos vectors of the shift-invert eigen-solve started from the previous step's mode (ARPACK's
#: default, 20 for one eigenpair, without one): each costs a solve with the factors
WARM_NCV = 8


@dataclass
class StabilityVerdict:
    """The stability of one converged state.

    status : "stable", "unstable" or "not checked"
    min_eigenvalue : smallest eigenvalue of the Jacobi-scaled reduced tangent (None if not computed)
    negative : number of negative eigenvalues (inertia; None where not counted)
    method : "inertia", "lobpcg" or "none"
    reason : why the check was skipped or not decisive
    mode : eigenvector of ``min_eigenvalue`` in the unknowns q (unit norm), or None
    tangent : whose tangent was checked ("converged state" or Newton's last iterate), "" if none
    """

    status: str
    min_eigenvalue: float | None = None
    negative: int | None = None
    method: str = "none"
    reason: str = ""
    mode: np.ndarray | None = field(default=None, repr=False)
    tangent: str = ""

    def __repr__(self):
        lam = "" if self.min_eigenvalue is None else f", min_eigenvalue={self.min_eigenvalue:.4g}"
        neg = "" if self.negative is None else f", negative={self.negative}"
        why = f", reason={self.reason!r}" if self.reason else ""
        return f"StabilityVerdict({self.status!r}, method={self.method!r}{lam}{neg}{why})"

    def row(self) -> dict:
        """The CSV columns: ``stability`` and ``min_eigenvalue`` (NaN where not computed)."""
        lam = float("nan") if self.min_eigenvalue is None else float(self.min_eigenvalue)
        return {"stability": self.status, "min_eigenvalue": lam}

    @classmethod
    def skipped(cls, reason: str) -> "StabilityVerdict":
        return cls(NOT_CHECKED, reason=reason)


class _Reduced(Bordered):
    """T^T K T as symmetrised blocks (K_uu, K_um, K_mm, :class:`Bordered`) with its diagonal."""

    def __init__(self, K, cons):
        K_uu, K_um, K_mm = reduce_blocks(K, cons)
        super().__init__((0.5 * (K_uu + K_uu.T)).tocsc(), K_um.tocsc(), 0.5 * (K_mm + K_mm.T))
        diag = np.concatenate([self.K_uu.diagonal(), np.diag(self.K_mm)])
        # a non-positive diagonal entry already proves K indefinite; scale by |d| (kept > 0)
        self.d = np.maximum(np.abs(diag), 1e-300 + 1e-14 * np.abs(diag).max())
        self.s = 1.0 / np.sqrt(self.d)

    @property
    def n(self):
        return self.n_u + self.n_m

    def dense(self):
        A = np.zeros((self.n, self.n))
        A[: self.n_u, : self.n_u] = self.K_uu.toarray()
        if self.n_m:
            A[: self.n_u, self.n_u:] = self.K_um.toarray()
            A[self.n_u:, : self.n_u] = self.K_mu.toarray()
            A[self.n_u:, self.n_u:] = self.K_mm
        return A

    def scaled(self) -> spla.LinearOperator:
        """D^-1/2 (T^T K T) D^-1/2 as an operator (also on blocks of vectors)."""
        s = self.s

        def mv(x):
            x = np.asarray(x)
            if x.ndim == 2:
                return np.column_stack([mv(c) for c in x.T])
            return s * self.matvec(s * x)

        return spla.LinearOperator((self.n, self.n), matvec=mv, matmat=mv, dtype=float)


def _symmetric_ldl(K_uu):
    """SuperLU with diagonal pivots in symmetric mode; None if it pivoted off the diagonal."""
    lu = spla.splu(K_uu, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    return lu


def negative_pivots(lu) -> int | None:
    """The number of negative eigenvalues of K_uu from a symmetric factorisation of it: a
    PARDISO L D L^T reports it (``negative``, with ``exact`` when no pivot was perturbed: see
    :mod:`gelkit_builtins.fe.pardiso`); a SuperLU one in symmetric mode (perm_r == perm_c) has it
    as the non-positive entries of U's diagonal. None for any other factorisation."""
    if hasattr(lu, "negative"):
        return lu.negative if lu.exact else None
    if np.array_equal(lu.perm_r, lu.perm_c):
        return int((lu.U.diagonal() <= 0).sum())
    return None


def inertia_check(K, cons, eigen: bool = True, lu=None, x0=None) -> StabilityVerdict:
    """Exact count of the negative eigenvalues of T^T K T (module docstring), and the smallest
    eigenvalue of the scaled tangent with its mode if ``eigen``. ``lu``: a symmetric
    factorisation of K's block K_uu already made (the direct solver's: SuperLU in symmetric mode
    with perm_r == perm_c, or PARDISO's with an exact inertia, :func:`negative_pivots`), used
    instead of a new one; any other is ignored. ``x0``: a mode in q (the previous step's) to
    start the shift-invert Lanczos from, with a smaller Krylov space (``WARM_NCV``): along a
    path the lowest mode changes little, and fewer solves reach the same tolerance. The count
    never depends on it."""
    R = _Reduced(K, cons)
    neg = None if lu is None else negative_pivots(lu)
    if neg is None:
        try:
            lu = _symmetric_ldl(R.K_uu)
        except RuntimeError:  # an exactly zero pivot: singular, so not positive definite
            return StabilityVerdict(UNSTABLE, 0.0, None, "inertia", "the tangent is exactly singular")
        if lu is None:
            return lobpcg_check(K, cons, reason="the symmetric factorisation pivoted off the diagonal")
        neg = negative_pivots(lu)
    solve, S = R.factor_solve(lu, symmetric_schur=True)  # (T^T K T)^-1 b by the block factorisation
    if S is not None:
        neg += int((np.linalg.eigvalsh(S) <= 0).sum())
    status = UNSTABLE if neg else STABLE
    if not eigen:
        return StabilityVerdict(status, None, neg, "inertia")

    s = R.s
    if R.n <= DENSE_MAX:
        lam, vec = np.linalg.eigh(R.s[:, None] * R.dense() * R.s[None, :])
        return StabilityVerdict(status, float(lam[0]), neg, "inertia", "", _unscale(vec[:, 0], s))
    OPinv = spla.LinearOperator((R.n, R.n), matvec=lambda b: solve(b / s) / s, dtype=float)
    k = min(2 * neg + 1, R.n - 1)  # positive definite: the eigenvalue nearest 0 is the smallest
    warm = x0 is not None and len(x0) == R.n and bool(np.all(np.isfinite(x0))) and bool(np.any(x0))
    v0 = x0 / s if warm else np.ones(R.n)  # the mode in the scaled unknowns y = x / s
    for _ in range(3):  # the k eigenvalues nearest 0 must hold all the negative ones
        try:
            lam, vec = spla.eigsh(R.scaled(), k=k, sigma=0.0, which="LM", OPinv=OPinv, tol=1e-6,
                                  v0=v0, ncv=min(R.n, max(2 * k + 1, WARM_NCV)) if warm else None,
                                  maxiter=max(200, 20 * k))
        except spla.ArpackNoConvergence as e:
            lam, vec = e.eigenvalues, e.eigenvectors
        if int((lam < 0).sum()) >= neg or k >= R.n - 1:
            break
        k = min(2 * k, R.n - 1)
    if len(lam) == 0:
        return StabilityVerdict(status, None, neg, "inertia", "the eigen-solve did not converge")
    i = int(np.argmin(lam))
    reason = ""
    if int((lam < 0).sum()) < neg:
        reason = (f"{neg} negative eigenvalue(s), {int((lam < 0).sum())} computed: min_eigenvalue is "
                  "the lowest computed, an upper bound")
    return StabilityVerdict(status, float(lam[i]), neg, "inertia", reason, _unscale(vec[:, i], s))


def _unscale(y, s):
    x = s * y
    return x / np.linalg.norm(x)


def lobpcg_check(K, cons, precond=None, x0=None, tol: float = 1e-7, maxiter: int = 100,
                 reason: str = "") -> StabilityVerdict:
    """Smallest eigenvalue of the scaled T^T K T by LOBPCG (module docstring).

    ``precond`` : callable approximating (T^T K T)^-1 on an unscaled vector (the AMG
    preconditioner of the linear solver); ``x0`` : a starting mode in q (the previous step's).
    """
    R = _Reduced(K, cons)
    s = R.s
    A = R.scaled()
    M = None
    if precond is not None:
        def mp(b):
            b = np.asarray(b)
            if b.ndim == 2:
                return np.column_stack([mp(c) for c in b.T])
            return precond(b / s) / s

        M = spla.LinearOperator((R.n, R.n), matvec=mp, matmat=mp, dtype=float)
    rng = np.random.default_rng(0)
    X = rng.standard_normal((R.n, 4))
    if x0 is not None and len(x0) == R.n:
        X[:, 0] = np.asarray(x0) / s
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lam, vec, res = spla.lobpcg(A, X, M=M, largest=False, tol=tol, maxiter=maxiter,
                                        retResidualNormsHistory=True)
    i = int(np.argmin(lam))
    lam_min = float(lam[i])
    r_norm = float(res[-1][i]) if len(res) else float("inf")
    mode = _unscale(vec[:, i], s)
    if lam_min < 0:
        return StabilityVerdict(UNSTABLE, lam_min, None, "lobpcg", reason, mode)
    if r_norm <= 10 * tol:
        return StabilityVerdict(STABLE, lam_min, None, "lobpcg", reason, mode)
    why = f"LOBPCG did not converge in {maxiter} iterations (residual {r_norm:.2g}, estimate {lam_min:.3g})"
    return StabilityVerdict(NOT_CHECKED, lam_min, None, "lobpcg", "; ".join(filter(None, [reason, why])), mode)


def check(K, cons, method: str = "inertia", **kw) -> StabilityVerdict:
    """Dispatch to :func:`inertia_check` or :func:`lobpcg_check`."""
    if method == "inertia":
        return inertia_check(K, cons, **kw)
    if method == "lobpcg":
        return lobpcg_check(K, cons, **kw)
    raise ValueError(f"stability method must be 'inertia' or 'lobpcg', got {method!r}")


def mode_localisation(asm, cons, u, mode) -> dict:
    """Where a mode lives: the number of cells that carry half of its volume change (sum over
    the cell's Gauss points of |dJ| dV, dJ = J tr(F^-1 dF) for du = T mode at the state u), and
    those cells (of the gel's assembler where a fiber is bonded to it), for the report of
    :class:`Newton` ("perturb")."""
    from gelkit_builtins.fe.material import inv3

    asm = getattr(asm, "gel", asm)  # a bonded elastic fiber: the gel's cells
    du = cons.T @ mode
    dJ_c = np.empty(asm.mesh.n_cells)
    for sl in asm._slices:
        dNdX_aJqc, F_iJqc = asm._kinematics(u, sl)
        du_aic = du.reshape(-1, 3)[asm.cell_nodes[sl]].transpose(1, 2, 0)
        G_iJqc = np.einsum("aic,aJqc->iJqc", du_aic, dNdX_aJqc)
        Fi_JiQc, J_qc = inv3(F_iJqc)
        dJ_qc = J_qc * np.einsum("iKqc,Kiqc->qc", Fi_JiQc, G_iJqc)
        dJ_c[sl] = np.abs(dJ_qc * asm.dV_qc[:, sl]).sum(axis=0)
    order = np.argsort(dJ_c)[::-1]
    cum = np.cumsum(dJ_c[order])
    n_half = int(np.searchsorted(cum, 0.5 * cum[-1]) + 1)
    return {"cells_half": n_half, "n_cells": int(asm.mesh.n_cells), "cells": order[:n_half].tolist()}


def material_convexity(asm, u, s) -> dict:
    """The homogeneous theory's verdict at every Gauss point of the gel in the state u at
    stimulus s: is the free energy convex in J there, and is the material strongly elliptic?

    With the split of :mod:`gelkit_builtins.fe.material`, W = c1 I1 + U(J, s), and
    d2W/dJ2 = p'(J) (network and mixing parts, at fixed I1; for constant chi
    phi^2/J (1/(1 - phi) - 2 chi) + Nv/V_m phi0/(2 J^2) with phi = phi0/J): p' < 0 is the
    spinodal of the free energy (loss of convexity), where a local model without a gradient term
    has no length scale to set the size of the phases it separates into. The acoustic tensor
    Q = 2 c1 I + J^2 p' m m^T (m = F^-T n) has the smallest eigenvalue
    2 c1 + J^2 p'_neg |F^-1|_2^2 over the directions n (p'_neg: p' where negative, else 0):
    below 0 the material loses strong
    ellipticity (localisation). The mixed formulation evaluates the mixing part at the
    projected volume ratio theta = Pi J, as its energy does (p' = U_net''(J) + U_mix''(theta));
    its Gauss-point J may leave (phi0, inf) where theta does not. Returns counts and extremes
    (plain numbers, for run.json)."""
    asm = getattr(asm, "gel", asm)  # a bonded elastic fiber: the gel's cells
    n = nonconvex = nonelliptic = 0
    d2_min, d2_max, q_min = np.inf, -np.inf, np.inf
    for sl in asm._slices:
        _, F_iJqc = asm._kinematics(u, sl)
        # the assembler's own split: full, dp_theta None; mixed, the mixing part at theta = Pi J
        Fi_JiQc, J_qc, c1, _p, dp_q, dp_theta = asm._stress_terms(F_iJqc, s, sl)
        dp = np.broadcast_to(dp_q if dp_theta is None else dp_q + dp_theta, J_qc.shape)
        c1 = np.broadcast_to(c1, J_qc.shape)
        smax2 = np.linalg.norm(np.moveaxis(Fi_JiQc, (0, 1), (-2, -1)), ord=2, axis=(-2, -1)) ** 2
        q = (2 * c1 + J_qc**2 * np.minimum(dp, 0.0) * smax2) / (2 * c1)  # relative to the shear part
        n += J_qc.size
        nonconvex += int(np.count_nonzero(dp < 0))
        nonelliptic += int(np.count_nonzero(q <= 0))
        d2_min, d2_max = min(d2_min, float(dp.min())), max(d2_max, float(dp.max()))
        q_min = min(q_min, float(q.min()))
    return {"gauss_points": n, "nonconvex_points": nonconvex, "min_d2W_dJ2": d2_min,
            "max_d2W_dJ2": d2_max, "nonelliptic_points": nonelliptic, "min_acoustic_ratio": q_min}


__all__ = ["StabilityVerdict", "negative_pivots", "inertia_check", "lobpcg_check", "check", "mode_localisation",
           "material_convexity", "STABLE", "UNSTABLE", "NOT_CHECKED"]
