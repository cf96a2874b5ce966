"""The refine search on closed forms, without executors or folders."""

import math

import pytest

from gelkit.sweep.search import find_extremum


def parabola(x0, top=2.0):
    return lambda x: top - (x - x0) ** 2


@pytest.mark.parametrize("x0", [0.31, 0.5, 0.77])
def test_finds_the_maximum_of_a_parabola_inside_the_bracket(x0):
    f = parabola(x0)
    xs = [0.0, 0.25, 0.5, 0.75, 1.0]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=True, xtol=1e-4, max_evals=40)
    assert not found.on_boundary and found.converged
    assert found.x == pytest.approx(x0, abs=1e-3)
    assert found.value == pytest.approx(2.0, abs=1e-6)
    assert 1 <= found.evaluations <= 40


def test_minimum_is_the_maximum_of_the_negated_output():
    f = lambda x: (x - 0.4) ** 2 + 1.0  # noqa: E731
    xs = [0.0, 0.3, 0.6, 0.9]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=False, xtol=1e-4, max_evals=40)
    assert found.x == pytest.approx(0.4, abs=1e-3) and found.value == pytest.approx(1.0, abs=1e-6)


def test_grid_extremum_on_the_boundary_is_returned_without_evaluations():
    calls = []
    xs = [1.0, 2.0, 3.0]
    found = find_extremum(xs, [3.0, 2.0, 1.0], lambda x: calls.append(x), maximize=True,
                          xtol=1e-3, max_evals=10)
    assert found.on_boundary and found.x == 1.0 and found.value == 3.0 and found.evaluations == 0
    assert calls == []


def test_failed_evaluations_count_as_the_worst_value_and_the_best_seen_is_kept():
    # f fails (None) right of 0.5; the maximum of the working part is at the grid point 0.5
    f = lambda x: None if x > 0.5 else 1.0 - (x - 0.6) ** 2  # noqa: E731
    xs = [0.0, 0.25, 0.5, 0.75]
    vals = [f(x) for x in xs[:3]] + [0.0]
    found = find_extremum(xs, vals, f, maximize=True, xtol=1e-3, max_evals=12)
    assert found.x <= 0.5 and math.isfinite(found.value)
    assert found.value >= f(0.5) - 1e-12


def test_fewer_than_three_known_grid_values_give_no_search():
    assert find_extremum([0.0, 1.0, 2.0], [1.0, None, 0.5], lambda x: 0.0, maximize=True,
                         xtol=1e-3, max_evals=5) is None


# ---------------------------------------------------------------- errors of a refined extremum
def _errors_case(c=0.005, x0=3.47, E=2e-5, noise=1e-3):
    """A flat maximum y = 1 - c (x - x0)^2 (like A against D/d) evaluated with a smooth
    systematic error of size E (one mesh layout: it varies slowly with x) plus independent noise
    of relative size ``noise``; each value's error estimate is the bound E (1 + noise)."""
    import numpy as np

    rng = np.random.default_rng(7)
    seen: dict[float, float] = {}

    def f(x):
        if x not in seen:
            seen[x] = noise * E * rng.uniform(-1, 1)
        return 1 - c * (x - x0) ** 2 + E * math.sin((x - 2) / 2) + seen[x]

    shift = E * 0.5 * math.cos((x0 - 2) / 2) / (2 * c)  # of the maximum, to first order (f' = 0)
    return f, shift, E * (1 + noise)


@pytest.mark.parametrize("xtol", [1e-3, 0.05])
def test_location_error_bounds_the_true_one_and_is_not_blown_up_by_close_points(xtol):
    """The search's points crowd the maximum (Brent's steps), so two of them lie closer than xtol.
    The reported location error bounds the distance of the found x to the true maximum x0 of the
    error-free function, and stays within a few times the larger of that distance and xtol."""
    from gelkit.sweep.search import extremum_errors

    f, shift, e = _errors_case()
    assert shift > 5e-4  # the systematic error moves the maximum by about xtol or more
    xs = [2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=True, xtol=xtol, max_evals=20)
    assert not found.on_boundary and found.bracket == (3.0, 4.0)
    gaps = [b - a for (a, _), (b, _) in zip(sorted(found.points), sorted(found.points)[1:])]
    verr, xerr = extremum_errors(found, dict.fromkeys([x for x, _ in found.points], e), xtol)
    true = abs(found.x - 3.47)
    assert xerr >= true
    assert xerr <= 5 * max(true, xtol), (xerr, true, min(gaps))
    assert verr >= abs(found.value - 1.0)  # the top of the error-free parabola is 1


def test_location_error_of_two_nearly_coinciding_evaluations():
    """3.5 and 3.5025 around a maximum near 3.5 on a grid of spacing 0.5: their errors come from
    one mesh layout and are nearly equal, so the parabola through them may not turn their
    independent worst case into a slope (which would put the location error at ~0.5, the whole
    bracket); the bracket's ends give the stencil, and the bound still covers the true shift of
    a smooth systematic error."""
    from gelkit.sweep.search import Extremum, extremum_errors

    f, _shifted, e = _errors_case(x0=3.501)
    xs = (3.0, 3.5, 3.5025, 4.0)
    pts = tuple((x, f(x)) for x in xs)
    best = max(pts, key=lambda p: p[1])
    found = Extremum(best[0], best[1], False, 2, True, pts, (3.0, 4.0))
    _v, xerr = extremum_errors(found, dict.fromkeys(xs, e), xtol=0.05)
    narrow = extremum_errors(Extremum(best[0], best[1], False, 2, True, pts),
                             dict.fromkeys(xs, e), xtol=0.05)[1]
    assert xerr >= abs(best[0] - 3.501) and xerr <= 0.06
    assert narrow > 5 * xerr  # the nearest-neighbour stencil of a bare grid blows up here


def test_an_extremum_on_the_boundary_has_no_location_error():
    from gelkit.sweep.search import extremum_errors

    found = find_extremum([1.0, 2.0, 3.0], [3.0, 2.0, 1.0], lambda x: None, maximize=True, xtol=0.1, max_evals=5)
    verr, xerr = extremum_errors(found, {1.0: 1e-3}, 0.1)
    assert verr == 1e-3 and math.isnan(xerr)


def test_the_headline_of_an_extremum_on_the_boundary_says_so():
    """An extremum at the end of the swept range has no location error: the sweep's headline says
    it lies on the boundary of the range instead of "not computed"."""
    from gelkit.output import checked_summary
    from gelkit.sweep.run import extremum_text

    row = {"extremum": "max A", "on_boundary": True, "geometry.D_over_d": 10.0, "A": 1.2,
           "err_A": 1e-4, "err_geometry.D_over_d": math.nan}
    text = checked_summary({"headline": {"extremum 0": extremum_text(row)}}, "cell")["headline"]["extremum 0"]
    assert "err_geometry.D_over_d=none (on the boundary of the range" in text and "A=1.2" in text
    assert "not computed" not in text
    inside = extremum_text(row | {"on_boundary": False, "err_A": math.nan, "err_geometry.D_over_d": 0.05})
    assert "err_A=not estimated" in inside and "err_geometry.D_over_d=0.05" in inside


# ---------------------------------------------------------------- the seeded parabolic search
def _brent_evaluations(f, lo, hi, xtol):
    """Evaluations Brent's bounded method (scipy) needs on the bracket alone, for comparison."""
    from scipy.optimize import minimize_scalar

    return minimize_scalar(lambda x: -f(x), bounds=(lo, hi), method="bounded",
                           options={"xatol": xtol}).nfev


def test_first_evaluation_is_the_vertex_of_the_grids_parabola():
    """On a parabola the grid's three values around its best point already give the maximum: the
    search evaluates there first, then only confirms the bracket (two probes xtol / 2 away)."""
    calls = []
    f = parabola(0.37)
    xs = [0.0, 0.25, 0.5, 0.75, 1.0]
    found = find_extremum(xs, [f(x) for x in xs], lambda x: calls.append(x) or f(x), maximize=True,
                          xtol=0.05, max_evals=8)
    assert calls[0] == pytest.approx(0.37, abs=1e-12)
    assert found.converged and found.x == pytest.approx(0.37, abs=1e-12) and found.evaluations <= 3
    assert found.bracket == (0.0, 0.5)  # the grid neighbours of its best point, 0.25


@pytest.mark.parametrize("x0", [3.2, 3.44, 3.62, 3.9])
@pytest.mark.parametrize("skew", [-0.003, 0.0, 0.002])
def test_converges_to_xtol_with_fewer_evaluations_than_brent_on_the_bracket(x0, skew):
    """A skewed flat maximum like A against D/d (cubic term) on the Fig. 6 grid, xtol = 0.05:
    converged, the true maximum within xtol of the returned x, both neighbours within xtol, and
    fewer evaluations than Brent's method needs on the same bracket from scratch."""
    f = lambda x: 1.3 - 0.01 * (x - x0) ** 2 + skew * (x - x0) ** 3  # noqa: E731
    xs = [1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=True, xtol=0.05, max_evals=8)
    assert found.converged and not found.on_boundary
    assert abs(found.x - x0) <= 0.05
    pts = sorted(x for x, _ in found.points)
    i = pts.index(found.x)
    assert pts[i] - pts[i - 1] <= 0.05 * (1 + 1e-9) and pts[i + 1] - pts[i] <= 0.05 * (1 + 1e-9)
    assert found.evaluations < _brent_evaluations(f, *found.bracket, 0.05)
    assert found.evaluations <= 4


def test_golden_steps_take_over_where_the_parabola_misleads():
    """A unimodal kink |x - x0| (no parabola fits it): the safeguards still shrink the bracket
    to xtol around x0."""
    x0 = 0.61
    f = lambda x: -abs(x - x0) ** 0.5  # noqa: E731
    xs = [0.0, 0.5, 1.0, 1.5]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=True, xtol=1e-3, max_evals=60)
    assert found.converged and abs(found.x - x0) <= 1e-3
    assert found.bracket == (0.0, 1.0)


def test_unconverged_within_max_evals_says_so():
    f = lambda x: -abs(x - 0.61) ** 0.5  # noqa: E731
    xs = [0.0, 0.5, 1.0, 1.5]
    found = find_extremum(xs, [f(x) for x in xs], f, maximize=True, xtol=1e-6, max_evals=3)
    assert found.evaluations == 3 and found.converged is False
    assert found.value >= f(0.5)  # the best point seen, the grid's included
