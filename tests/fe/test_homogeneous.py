"""Verification 1, 2 and 5 on boxes without a fiber (paper Fig. S3)."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.theory.flory_rehner import chi_constrained, sigma3

from .conftest import ALPHA0, CHI_F, CHI_I, NV_VM, PHI_F, PHI_I


@pytest.mark.parametrize("element,formulation,part", [("hex8", "mixed", "eighth"), ("hex8", "full", "eighth"),
                                                      ("hex27", "full", "eighth"), ("hex8", "mixed", "whole")])
def test_no_fiber_contracts_isotropically(model, element, formulation, part):
    """1. No fiber: alpha_perp = alpha_par = alpha0 to 1e-8."""
    mesh = box_mesh((2, 2, 2), size=(15.0, 15.0, 20.0), element=element, part=part)
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    res = HexFESolver(HexFESolver.Params(formulation=formulation, linear="direct")).solve(problem)
    last = res.steps[-1]
    assert last["stimulus"] == CHI_F
    assert abs(last["alpha_perp"] - ALPHA0) < 1e-8
    assert abs(last["alpha_perp_y"] - ALPHA0) < 1e-8
    assert abs(last["alpha_par"] - ALPHA0) < 1e-8
    assert abs(last["mean_phi"] - PHI_F) < 1e-8
    assert len(res.steps) - 1 <= 8  # ~5 adaptive steps (fe-notes)


@pytest.mark.parametrize("lam_par", [1.0, 1.25])
def test_constrained_path_is_eq6_and_stress_is_eq7(model, lam_par):
    """2. lambda_par held fixed: every converged (chi, phi) lies on Eq. 6 and sigma_zz is Eq. 7."""
    mesh = box_mesh((1, 1, 2), size=(15.0, 15.0, 15.0), element="hex8")
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F), lam_par=lam_par)
    solver = HexFESolver(HexFESolver.Params(linear="direct"))
    seen = []
    solver.add_hook("after_step", lambda rec, u, st: seen.append(
        (rec, st["assembler"].cell_fields(u, rec["stimulus"]))))
    res = solver.solve(problem)
    lam_molten = PHI_I ** (-1 / 3) * lam_par
    assert len(seen) == len(res.steps) >= 5
    for rec, fields in seen:
        phi = fields["polymer_fraction"]
        sig = fields["cauchy_stress"]
        np.testing.assert_allclose(phi, phi[0], rtol=1e-12)  # homogeneous
        assert abs(rec["stimulus"] - chi_constrained(phi[0], NV_VM, lam_molten)) < 1e-8
        assert np.abs(sig[:, 2, 2] - sigma3(phi[0], NV_VM, lam_molten)).max() < 1e-8 * NV_VM
        assert np.abs(sig[:, 0, 0]).max() < 1e-8 * NV_VM
        assert rec["alpha_par"] == pytest.approx(1.0, abs=1e-14)
    # the constrained gel contracts less in volume than the free one (Eq. 13)
    assert res.steps[-1]["mean_phi"] < PHI_F


def test_newton_converges_quadratically(model):
    """5. Consistent tangent: one large step from chi_i; the residual sequence is quadratic."""
    mesh = box_mesh((2, 2, 2), size=(15.0, 15.0, 15.0), element="hex8", fiber=(1, 1))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.004))
    solver = HexFESolver(HexFESolver.Params(linear="direct", initial_substeps=1, tol=1e-12))
    asm, cons, lin, newton, _ = solver.build(problem)
    q, hist = newton.solve_at(np.zeros(cons.n_q), CHI_I + 0.004)
    r = np.array(hist["residual"])
    print("residual sequence", r)
    assert r[-1] < 1e-12
    assert all(a == 1.0 for a in hist["line_search"])  # full Newton steps
    # r_{k+1} <= C r_k^2 on the iterations that are not at round-off
    k = np.nonzero((r[:-1] < 0.2) & (r[1:] > 5e-13))[0]
    assert len(k) >= 3
    assert np.all(r[k + 1] < 10 * r[k] ** 2)
