"""The refine search: a bounded scalar search for the extremum of one output along one field.

It starts from the best point of a grid and searches the bracket of its two neighbours with
Brent's bounded method (golden-section steps with parabolic interpolation). It knows nothing
about executors or folders: ``f(x)`` is any callable returning the output at ``x`` (``None`` for a
failed evaluation, which counts as the worst value), so it can be tested on a closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence


@dataclass(frozen=True)
class Extremum:
    """The best point a search found: ``x``, the output ``value`` there, whether the grid's best
    point lay on the grid's boundary (then no search ran), evaluations spent, convergence to
    ``xtol``."""

    x: float
    value: float
    on_boundary: bool
    evaluations: int
    converged: bool | None


def find_extremum(xs: Sequence[float], values: Sequence[float | None],
                  f: Callable[[float], float | None], *, maximize: bool, xtol: float,
                  max_evals: int) -> Extremum | None:
    """Refine the extremum of ``values`` over the increasing grid ``xs`` with at most
    ``max_evals`` calls of ``f``. None when fewer than three grid values are known; a grid
    extremum at either end is returned as it is (``on_boundary``), as no bracket holds it."""
    import numpy as np
    from scipy.optimize import minimize_scalar

    sign = -1.0 if maximize else 1.0
    good = [(x, v) for x, v in zip(xs, values) if v is not None and math.isfinite(v)]
    if len(good) < 3:
        return None
    k = min(range(len(good)), key=lambda i: sign * good[i][1])
    if k in (0, len(good) - 1):
        return Extremum(good[k][0], good[k][1], True, 0, None)
    seen = [(sign * good[k][1], good[k][0])]  # the grid's best point counts too

    def objective(x):
        v = f(float(x))
        seen.append((math.inf if v is None or not math.isfinite(v) else sign * float(v), float(x)))
        return seen[-1][0]

    with np.errstate(invalid="ignore"):  # a failed point is +inf: no parabolic step from it
        res = minimize_scalar(objective, bounds=(good[k - 1][0], good[k + 1][0]), method="bounded",
                              options={"xatol": xtol, "maxiter": max_evals})
    best, best_x = min(seen)  # Brent's last iterate need not be the best one evaluated
    return Extremum(best_x, sign * best, False, int(res.nfev), bool(res.success))
