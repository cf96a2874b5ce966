"""Vectorised bracketed root finding (Chandrupatla, via scipy's elementwise solver)."""

from __future__ import annotations

import numpy as np
from scipy.optimize.elementwise import find_root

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
    res = find_root(f, (lo, hi), args=tuple(args), tolerances=TOL)
    return np.where(res.success, res.x, np.nan)
