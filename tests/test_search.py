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
