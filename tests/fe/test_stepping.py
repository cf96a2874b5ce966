"""Adaptive stepping on the through-fiber cell: a too-large step is cut back, the answer is unchanged."""

import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.solver import HexFESolver

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")


def test_one_step_is_cut_back_and_converges_to_the_same_state(model):
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10, l=30, L=30, D_over_d=3, element="hex27")).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    ref = HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
    one = HexFESolver(HexFESolver.Params(linear="direct", initial_substeps=1)).solve(problem)
    it_ref, it_one = ref.stats["iterations"], one.stats["iterations"]
    assert it_ref["cutbacks"] == 0 and len(ref.steps) - 1 <= 6 and it_ref["newton"] <= 25  # fe-notes: 5 / ~20
    assert it_one["cutbacks"] >= 1  # chi_i -> chi_f in one step fails (tangent indefinite beyond ~11 %)
    assert one.steps[-1]["stimulus"] == CHI_F
    assert one.steps[-1]["alpha_perp"] == pytest.approx(ref.steps[-1]["alpha_perp"], abs=1e-9)
    # steps grow after easy steps: the accepted increments are non-decreasing until the last one
    dts = [b["t"] - a["t"] for a, b in zip(ref.steps[:-1], ref.steps[1:])]
    assert all(d2 >= d1 - 1e-12 for d1, d2 in zip(dts[:-2], dts[1:-1]))
