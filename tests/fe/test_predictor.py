"""The load-step predictor: ``predictor = "quadratic"`` extrapolates the parabola through the last
three accepted states. It is exact on a quadratic path (closed form), and a contraction run with
it ends in the same equilibrium as with the secant (to Newton's tolerance) in fewer Newton
iterations."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.newton import Newton, NewtonOptions
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")
#: a capped hex27 cell of 130 unknowns (3 macroscopic)
CAPPED = dict(d=10.0, l_over_d=2.0, L_over_l=2.0, D_over_d=2.0, n_arc=1, element="hex27", refine=1)


def test_the_quadratic_extrapolation_is_exact_on_a_parabola(rng):
    a, b, c = rng.normal(size=(3, 5))
    q = lambda t: a + b * t + c * t**2  # noqa: E731
    newton = Newton.__new__(Newton)
    newton.opt = NewtonOptions(predictor_order=2)
    path = [(t, q(t)) for t in (0.1, 0.25, 0.475)]   # uneven steps, as the step control makes them
    np.testing.assert_allclose(path[-1][1] + newton._extrapolation(path, 0.8125), q(0.8125), rtol=1e-12)
    assert newton._extrapolation(path[1:], 0.8125) is None   # two states: the secant's turn
    newton.opt = NewtonOptions(predictor_order=1)
    assert newton._extrapolation(path, 0.8125) is None


def test_a_run_with_the_quadratic_predictor_ends_in_the_same_state_in_fewer_iterations():
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**CAPPED)).build()
    out = {}
    for pred in ("secant", "quadratic"):
        problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
        out[pred] = HexFESolver(HexFESolver.Params(formulation="mixed", tol=1e-10, predictor=pred)).solve(problem)
    sec, quad = out["secant"], out["quadratic"]
    for key in ("A", "alpha_perp", "alpha_par"):
        assert quad.steps[-1][key] == pytest.approx(sec.steps[-1][key], rel=1e-9, abs=0)
    assert [r["stability"] for r in quad.steps] == [r["stability"] for r in sec.steps]
    assert quad.stats["iterations"]["newton"] < sec.stats["iterations"]["newton"]
