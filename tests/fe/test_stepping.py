"""Adaptive stepping on the through-fiber cell: a too-large step is cut back, the answer is unchanged."""

import numpy as np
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


class _ScriptedLinear:
    """Wraps a real linear solver; reports CG negative curvature when told to, as AMGSolver
    does with ``indefinite_ok=False``, and records the flag it was called with."""

    def __init__(self, inner, indefinite):
        self.inner, self.indefinite, self.calls = inner, indefinite, []

    def new_step(self):
        self.inner.new_step()

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        self.calls.append(indefinite_ok)
        x, info = self.inner.solve(K, cons, rhs, rtol=rtol)
        if self.indefinite and not indefinite_ok:
            return x, {**info, "status": "indefinite"}
        return x, info


def _direct_newton(model):
    """(constraints, SuperLU solver, Newton) of the hex8 through-fiber cell at D/d = 3."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10, l=30, L=30, D_over_d=3, element="hex8")).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    _, cons, lin, newton, _ = HexFESolver(HexFESolver.Params(linear="direct")).build(problem)
    return cons, lin, newton


@pytest.mark.parametrize("grown", [True, False])
def test_a_grown_step_with_an_indefinite_predictor_is_cut_at_once(model, grown):
    """fail_fast: the first iteration of a grown step may not fall back to GMRES; an indefinite
    tangent there is a StepFailure (cut back), while a step that was not grown goes on."""
    from gelkit_builtins.fe.newton import StepFailure

    cons, lin, newton = _direct_newton(model)
    newton.lin = scripted = _ScriptedLinear(lin, indefinite=True)
    q0 = np.zeros(cons.n_q)
    if grown:
        with pytest.raises(StepFailure, match="indefinite tangent"):
            newton.solve_at(q0, CHI_I + 0.004, grown=True)
        assert scripted.calls == [False]
    else:
        q, hist = newton.solve_at(q0, CHI_I + 0.004, grown=False)
        assert all(scripted.calls) and len(scripted.calls) >= 2


def test_fail_fast_cuts_a_grown_step_whose_line_search_stalls(model):
    """A grown step whose line search has to cut below 1/4 is given up (and then halved by the
    stepper) rather than ground through; without fail_fast the same step is ground through."""
    from gelkit_builtins.fe.newton import StepFailure

    cons, lin, newton = _direct_newton(model)
    q0 = np.zeros(cons.n_q)
    with pytest.raises(StepFailure, match="line search cut"):
        newton.solve_at(q0, CHI_F, grown=True)  # chi_i -> chi_f at once: damped Newton needed
    newton.opt.fail_fast = False
    try:
        newton.solve_at(q0, CHI_F, grown=True)
    except StepFailure as e:  # the patient path may still fail, but not for the fail-fast reason
        assert "grown" not in e.reason
