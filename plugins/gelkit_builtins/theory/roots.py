"""Vectorised bracketed root finding (Chandrupatla, via scipy's elementwise solver)."""

from __future__ import annotations

import numpy as np

#: tolerances: phi is resolved to a few ulps, far below the 1e-9 the A_max bound needs
TOL = {"xatol": 1e-300, "xrtol": 4 * np.finfo(float).eps, "fatol": 0.0, "frtol": 0.0}


def bracketed_root(f, lo, hi, args=()):
    """Root of ``f`` in [lo, hi] elementwise; NaN where the bracket is invalid or fails.

    ``f(x, *args)`` must be elementwise and change sign between ``lo`` and ``hi``.
    """
    lo, hi, *args = np.broadcast_arrays(np.asarray(lo, float), np.asarray(hi, float),
                                        *[np.asarray(a, float) for a in args])
    if lo.size == 0:
        return lo.copy()
    from scipy.optimize.elementwise import find_root  # here: scipy.optimize is slow to import

    res = find_root(f, (lo, hi), args=tuple(args), tolerances=TOL)
    return np.where(res.success, res.x, np.nan)


def newton_bracketed(fdf, lo, hi, args=(), xtol=1e-14, maxiter=200, x0=None):
    """Safeguarded Newton (Newton steps, bisection whenever a step leaves the bracket).

    ``fdf(x, *args) -> (f, df/dx)`` elementwise; f must change sign on [lo, hi]; ``x0`` is
    an optional start inside the bracket (default its midpoint). Converges
    quadratically from the bracket, with none of the per-iteration bookkeeping of a general
    solver; the iteration stops per element once |step| <= xtol * max(1, |x|). NaN where the
    bracket is invalid.
    """
    lo, hi, *args = np.broadcast_arrays(*(np.asarray(a, float) for a in (lo, hi, *args)))
    shape = lo.shape
    lo, hi = lo.astype(float).ravel().copy(), hi.astype(float).ravel().copy()
    args = [a.ravel() for a in args]
    f_lo, _ = fdf(lo, *args)
    f_hi, _ = fdf(hi, *args)
    x = 0.5 * (lo + hi) if x0 is None else np.clip(np.broadcast_to(x0, shape).ravel(), lo, hi)
    ok = np.sign(f_lo) * np.sign(f_hi) <= 0
    x[~ok] = np.nan
    act = np.flatnonzero(ok & (lo != hi))
    rising = f_hi > f_lo
    for _ in range(maxiter):
        if act.size == 0:
            break
        xa = x[act]
        f, df = fdf(xa, *(a[act] for a in args))
        up = (f > 0) == rising[act]  # the root lies below xa
        hi[act] = np.where(up, xa, hi[act])
        lo[act] = np.where(up, lo[act], xa)
        xn, newton = _step(xa, f, df, lo[act], hi[act])
        x[act] = xn
        tol = xtol * np.maximum(1.0, np.abs(xn))
        done = (f == 0) | (newton & (np.abs(xn - xa) <= tol)) | (hi[act] - lo[act] <= tol)
        act = act[~done]
    return x.reshape(shape)


def _step(x, f, df, lo, hi):
    """Newton step, and whether it was one. Where Newton leaves the bracket the root is close
    to the end it overshot: step to 1/64 of the bracket from that end (geometric convergence
    rather than bisection's one bit per step)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        newton = x - f / df
    w = (hi - lo) / 64
    inside = np.isfinite(newton) & (newton > lo) & (newton < hi)
    out = np.where(~np.isfinite(newton), 0.5 * (lo + hi),
                   np.where(newton <= lo, lo + w, np.where(newton >= hi, hi - w, newton)))
    return np.where(f == 0, x, out), inside | (f == 0)
