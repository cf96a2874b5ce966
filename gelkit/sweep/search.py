"""The refine search: a bounded scalar search for the extremum of one output along one field.

It starts from the best point of a grid and searches the bracket of its two neighbours by
safeguarded parabolic interpolation seeded with the grid's own three values there (the first
evaluation is the vertex of the parabola through them, not a golden-section point that ignores
them), falling back on golden-section steps as Brent's method does. It knows nothing about
executors or folders: ``f(x)`` is any callable returning the output at ``x`` (``None`` for a
failed evaluation, which counts as the worst value), so it can be tested on a closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

#: golden-section fraction (3 - sqrt 5) / 2 of Brent's fallback step
GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))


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
    points: tuple[tuple[float, float], ...] = ()
    """every (x, value) the search knew: the grid's and its own evaluations"""
    bracket: tuple[float, float] | None = None
    """the grid neighbours (x_left, x_right) of the grid's best point, which the search stayed
    inside; None on the boundary"""


def find_extremum(xs: Sequence[float], values: Sequence[float | None],
                  f: Callable[[float], float | None], *, maximize: bool, xtol: float,
                  max_evals: int) -> Extremum | None:
    """Refine the extremum of ``values`` over the increasing grid ``xs`` with at most
    ``max_evals`` calls of ``f``. None when fewer than three grid values are known; a grid
    extremum at either end is returned as it is (``on_boundary``), as no bracket holds it.

    Inside the bracket (a, b) of the grid's best point x, every step evaluates f at the vertex
    of the parabola through x and its nearest known neighbours on either side (at first the
    grid's three points). Safeguards as in Brent's method: a vertex that is not finite, leaves
    the bracket or moves less than half as far as the step before last is replaced by a
    golden-section step into the larger side; no evaluation comes closer than xtol / 2 to a
    known point, and a vertex on a side already resolved (its neighbour within xtol) gives way
    to a probe xtol / 2 into the other side. Converged when the best point's neighbours on
    both sides lie within ``xtol`` of it: a unimodal output then has its extremum within xtol
    of the returned x."""
    sign = -1.0 if maximize else 1.0
    good = [(x, v) for x, v in zip(xs, values) if v is not None and math.isfinite(v)]
    if len(good) < 3:
        return None
    k = min(range(len(good)), key=lambda i: sign * good[i][1])
    if k in (0, len(good) - 1):
        return Extremum(good[k][0], good[k][1], True, 0, None, tuple(good))
    lo, hi = good[k - 1][0], good[k + 1][0]
    known = {float(x): sign * float(v) for x, v in good[k - 1:k + 2]}  # objective: minimised
    delta = 0.5 * xtol
    steps: list[float] = []   # |u - x| of every parabolic or golden step (Brent's e)
    evaluations, converged = 0, False
    while True:
        inner = {x: v for x, v in known.items() if lo < x < hi}
        x = min(inner, key=lambda p: (inner[p], abs(p - good[k][0])))
        a = max(p for p in known if p < x)
        b = min(p for p in known if p > x)
        if max(x - a, b - x) <= xtol * (1 + 1e-12):
            converged = True
            break
        if evaluations >= max_evals:
            break
        fa, fx, fb = known[a], known[x], known[b]
        u = vertex((a, x, b), (fa, fx, fb)) if math.isfinite(fa) and math.isfinite(fb) else math.nan
        far = a if x - a > b - x else b
        golden = (not math.isfinite(u) or not a < u < b
                  or (abs(u - x) >= delta and len(steps) >= 2 and abs(u - x) >= 0.5 * steps[-2]))
        if golden:
            u = x + GOLDEN * (far - x)
        else:
            side = b if u > x else a
            if abs(side - x) <= xtol:  # that side is resolved: probe the other one
                side = far
                u = x + math.copysign(delta, side - x)
            elif abs(u - x) < delta:
                u = x + math.copysign(delta, side - x)
        # keep the new point at least delta from the neighbour on its side (the middle of a
        # narrower gap)
        left, right = (x, b) if u > x else (a, x)
        u = min(max(u, left + delta), right - delta) if right - left > 2 * delta else 0.5 * (left + right)
        steps.append(abs(u - x))
        v = f(float(u))
        evaluations += 1
        known[float(u)] = math.inf if v is None or not math.isfinite(v) else sign * float(v)
    inner = {x: v for x, v in known.items() if lo < x < hi}
    best_x = min(inner, key=lambda p: (inner[p], abs(p - good[k][0])))
    points = sorted({(x, v) for x, v in good} | {(x, sign * v) for x, v in known.items() if math.isfinite(v)})
    return Extremum(best_x, sign * known[best_x], False, evaluations, converged, tuple(points), (lo, hi))


def vertex(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Abscissa of the extremum of the parabola through three points (x_i, y_i)."""
    (x0, x1, x2), (y0, y1, y2) = xs, ys
    num = (x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)
    den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
    return x1 - 0.5 * num / den if den != 0 else math.nan


def stencil(found: Extremum) -> tuple[tuple[float, float], ...] | None:
    """The three points (x, value) the extremum's errors are propagated through: the best point
    and the *farthest* known point on either side inside the search's bracket (the grid
    neighbours of the grid's best point), so the widest stencil the search's points give. None
    where no point lies on one side."""
    pts = sorted(found.points)
    xs = [x for x, _v in pts]
    if found.on_boundary or found.x not in xs:
        return None
    k = xs.index(found.x)
    lo, hi = found.bracket if found.bracket is not None else (-math.inf, math.inf)
    left = [p for p in pts[:k] if p[0] >= lo]
    right = [p for p in pts[k + 1:] if p[0] <= hi]
    if not left or not right:
        return None
    if found.bracket is None:  # no bracket known: the nearest neighbours (a grid's own points)
        return left[-1], pts[k], right[0]
    return left[0], pts[k], right[-1]


def extremum_errors(found: Extremum, errors: dict[float, float], xtol: float) -> tuple[float, float]:
    """(error of the value, error of the location) of a refined extremum, from the errors of the
    values (``errors``: x -> error estimate of the output there).

    Location: the parabola through the best point and the farthest known points on either side
    inside the search's bracket (:func:`stencil`) has its vertex at x* = vertex(x, y); errors
    e_i of the three values move it by at most sum_i |dx*/dy_i| e_i (linear propagation, signs
    unknown; dx*/dy_i by central differences). The stencil is the widest one because the
    errors of nearby points on one mesh layout are correlated: the discretisation error varies
    smoothly with the swept parameter, so two evaluations close together carry nearly the same
    error and their difference, which is what a narrow stencil turns into a slope, is far
    smaller than either error. Treating them as independent would bound a slope of the error
    of 2 e / (their spacing), whereas over the bracket a smooth error of size e has a slope
    of order e / (the bracket's half width), which the wide stencil bounds. The search itself
    only resolves x to ``xtol``, so the location error is the larger of the two (near a flat
    maximum, where the curvature is small, the value errors dominate). Value: the error of the
    best value plus the parabola's drop over xtol, |y''| xtol^2 / 2 (the extremum may lie up
    to xtol from the best point). nan where no bracket holds the extremum."""
    pts = stencil(found)
    if pts is None:
        return errors.get(found.x, math.nan), math.nan
    (x0, y0), (x1, y1), (x2, y2) = pts
    e = [errors.get(x, math.nan) for x in (x0, x1, x2)]
    ys = [y0, y1, y2]
    dx = 0.0
    for i in range(3):
        step = max(abs(ys[i]), 1.0) * 1e-7
        up, dn = list(ys), list(ys)
        up[i] += step
        dn[i] -= step
        dx += abs((vertex((x0, x1, x2), up) - vertex((x0, x1, x2), dn)) / (2 * step)) * e[i]
    curv = 2.0 * abs((y2 - y1) / (x2 - x1) - (y1 - y0) / (x1 - x0)) / (x2 - x0)   # |y''|
    return e[1] + 0.5 * curv * xtol**2, max(dx, xtol)
