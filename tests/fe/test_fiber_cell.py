"""Verification 3 and 4 on the body-fitted fiber cell (paper Fig. 5; whole cell = eighth)."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.theory.flory_rehner import phi_constrained_roots

from .conftest import ALPHA0, CHI_F, CHI_I, NV_VM, PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")


def _solve(model, **geometry):
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, level=0, **geometry)).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    return HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)


def test_through_fiber_alpha_perp_falls_to_the_constrained_limit(model):
    """3. L = l: alpha_par = 1; alpha_perp decreases with D/d towards sqrt(phi_i/phi'_f) from above."""
    phi_cf = phi_constrained_roots(CHI_F, NV_VM, PHI_I ** (-1 / 3))[0]
    limit = np.sqrt(PHI_I / phi_cf)
    assert limit == pytest.approx(0.71614, abs=1e-5)
    alphas = []
    for Dd in (1.5, 3.0, 6.0, 12.0):
        res = _solve(model, l=30.0, L=30.0, D_over_d=Dd, element="hex27")
        last = res.steps[-1]
        assert last["alpha_par"] == pytest.approx(1.0, abs=1e-12)
        assert last["alpha_perp_y"] == pytest.approx(last["alpha_perp"], abs=1e-10)
        alphas.append(last["alpha_perp"])
    alphas = np.array(alphas)
    assert np.all(np.diff(alphas) < 0)
    assert np.all(alphas > limit)
    assert alphas[-1] - limit < 3e-3  # D/d = 12: 0.71801
    # D/d = 3 (mesh-converged 0.745375...; level 0 of hex27 is within 1e-5)
    assert alphas[1] == pytest.approx(0.745376, abs=2e-5)


@pytest.mark.parametrize("geometry", [
    dict(l=30.0, L=30.0, D_over_d=3.0, element="hex27"),
    dict(l_over_d=4.0, L_over_l=1.5, D=30.0, element="hex8"),
], ids=["through-hex27", "capped-hex8"])
def test_whole_periodic_cell_equals_symmetric_eighth(model, geometry):
    """4. Periodic whole cell (free macroscopic gradient, Eq. 15-16) = eighth with plane faces."""
    eighth = _solve(model, part="eighth", **geometry)
    whole = _solve(model, part="whole", **geometry)
    assert whole.stats["mesh"]["constraints"] == "periodic"
    assert eighth.stats["mesh"]["constraints"] == "eighth"
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert whole.steps[-1][key] == pytest.approx(eighth.steps[-1][key], abs=1e-6)
    last = eighth.steps[-1]
    if "capped" in str(geometry) or geometry.get("L_over_l"):
        assert last["alpha_perp"] < ALPHA0 < last["alpha_par"] < 1.0
        assert last["A"] > 1.0


def test_prestretched_through_fiber_approaches_its_constrained_limit(model):
    """Fig. S4: eps_par = 0.2 prestretch (fiber attached to the prestretched free-transverse gel)."""
    eps = 0.2
    lam_molten = PHI_I ** (-1 / 3) * (1 + eps)
    phi_ci = phi_constrained_roots(CHI_I, NV_VM, lam_molten)[0]
    phi_cf = phi_constrained_roots(CHI_F, NV_VM, lam_molten)[0]
    limit = np.sqrt(phi_ci / phi_cf)
    alphas = []
    for Dd in (3.0, 6.0):
        mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, l=30.0, L=30.0, D_over_d=Dd,
                                                                element="hex27")).build()
        problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F), lam_par=1 + eps)
        res = HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
        assert res.steps[-1]["alpha_par"] == pytest.approx(1.0, abs=1e-12)
        alphas.append(res.steps[-1]["alpha_perp"])
    assert limit < alphas[1] < alphas[0]


def test_gel_squeezed_at_the_fiber_tip_keeps_every_gauss_point_open(model):
    """Fig. 6 at D/d = 8, L/l = 1.1: the gel between the fiber tips is squeezed towards phi = 1.
    The mixed element projects only the mixing energy; the network's -ln J (Eq. 2) stays at the
    Gauss points as a barrier, so no single point collapses and the path reaches chi_f. (With
    the whole J-dependent energy projected, one Gauss point went to J -> 0 and this cell failed
    at chi = 0.5874.)"""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, l=200.0, L_over_l=1.1, D_over_d=8.0,
                                                            element="hex8", level=0)).build()
    solver = HexFESolver(HexFESolver.Params(linear="direct"))
    j_min = []
    solver.hooks["after_step"].append(
        lambda rec, u, state: j_min.append(state["assembler"].min_volume_ratio(u)[1]))
    res = solver.solve(CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F)))
    last = res.steps[-1]
    assert last["stimulus"] == pytest.approx(CHI_F, abs=1e-12)
    assert res.stats["mesh"]["formulation"] == "mixed"
    assert 0 < min(j_min) < PHI_I  # squeezed past the molten state at a point, yet open
    assert last["alpha_perp"] < ALPHA0 < last["alpha_par"] < 1.0
