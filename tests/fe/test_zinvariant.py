"""The z-invariant reduction of a through-fiber cell (fe/zinvariant.py) against the full 3-D
problem on the same mesh: the same alpha_perp, alpha_par, A and energy at every step, the full
3-D residual zero at the reduced equilibrium, the same stability verdicts on stable paths, and
the reduced tangent as the 3-D one restricted to the tied fields (which is why the reduced
check does not see the z-dependent element artefact of the known unstable path)."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.constraints import constraints_for
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.fe.zinvariant import prism_columns, tie_constraints
from gelkit_builtins.lagrange import element_for
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.cell import CellContraction

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")

THROUGH = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, level=0)


def solve(element, formulation, reduction, lam_par=None, part="auto"):
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element=element, part=part)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F), lam_par=lam_par)
    solver = HexFESolver(HexFESolver.Params(formulation=formulation, reduction=reduction))
    return mesh, solver.solve(problem)


@pytest.mark.parametrize("element, formulation, lam_par, part", [
    ("hex8", "mixed", None, "auto"), ("hex8", "full", 1.2, "auto"), ("hex27", "full", None, "auto"),
    ("hex27", "mixed", 1.2, "auto"), ("hex8", "mixed", None, "whole")])
def test_the_reduced_run_is_the_3d_run(element, formulation, lam_par, part):
    """Every step's alpha_perp, alpha_par and A agree to 1e-10, the energy of the final state to
    1e-10 relative (both evaluated by the 3-D assembler with its 3-D Gauss rule), the reduced
    energy equals the 3-D energy of the same field, the full 3-D residual vanishes at the reduced
    equilibrium, and the stability verdicts are the same."""
    mesh, full = solve(element, formulation, "none", lam_par, part)
    _, red = solve(element, formulation, "auto", lam_par, part)
    assert full.stats["mesh"]["reduction"]["kind"] == "none"
    assert red.stats["mesh"]["reduction"]["kind"] == "z-invariant"
    assert red.stats["mesh"]["n_unknowns"] < full.stats["mesh"]["n_unknowns"]
    assert [r["stimulus"] for r in red.steps] == [r["stimulus"] for r in full.steps]
    for a, b in zip(red.steps, full.steps):
        for key in ("alpha_perp", "alpha_par", "A", "mean_phi"):
            assert a[key] == pytest.approx(b[key], abs=1e-10)
        assert a["stability"] == b["stability"] == "stable"
    mat = HexFESolver().material(CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F)))
    asm3 = Assembler(mesh, mat, formulation)
    u_red, u_full = red.fields["displacement"].ravel(), full.fields["displacement"].ravel()
    E_red, E_full = asm3.energy(u_red, CHI_F), asm3.energy(u_full, CHI_F)
    assert E_red == pytest.approx(E_full, rel=1e-10)
    # the reduced assembler's energy of the same field: one Gauss point along z is exact
    solver = HexFESolver(HexFESolver.Params(formulation=formulation))
    asm_red, cons_red, *_ = solver.build(CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F),
                                                     lam_par=lam_par))
    assert asm_red.energy(u_red, CHI_F) == pytest.approx(E_red, rel=1e-12)
    # the 3-D residual at the reduced equilibrium (relative to the force scale, as Newton's tol)
    lam_g = solver.prestretch_state(mat, CHI_I, lam_par) if lam_par else np.ones(3)
    cons3 = constraints_for(mesh, np.diag(lam_g - 1.0), fix_par=lam_par is not None)
    r3 = cons3.T.T @ asm3.residual(u_red, CHI_F, tangent=False)
    assert np.linalg.norm(r3) / asm3.force_scale() < 1e-9


def test_a_packed_hexagonal_cell_reduces_exactly():
    """The hexagonal packing's quarter (a second rigid fiber riding the faces, translating with
    them): the reduced run has the 3-D run's alpha_perp, alpha_perp_y, A to 1e-10."""
    from gelkit_builtins.geometry.packing import PackedCell, Params

    mesh = PackedCell(Params(D_over_d=2.5, element="hex8")).build()
    out = {}
    for reduction in ("auto", "none"):
        problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
        out[reduction] = HexFESolver(HexFESolver.Params(reduction=reduction)).solve(problem)
    assert out["auto"].stats["mesh"]["reduction"]["kind"] == "z-invariant"
    for key in ("alpha_perp", "alpha_perp_y", "A"):
        assert out["auto"].steps[-1][key] == pytest.approx(out["none"].steps[-1][key], abs=1e-10)


def test_amg_cg_solves_the_reduced_problem():
    """AMG-CG (geometric aggregation on the tied columns) reaches the direct solver's state."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element="hex8")).build()
    steps = {}
    for linear in ("amg", "direct"):
        problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
        res = HexFESolver(HexFESolver.Params(linear=linear)).solve(problem)
        assert res.stats["mesh"]["reduction"]["kind"] == "z-invariant"
        steps[linear] = res.steps[-1]
    assert steps["amg"]["krylov_iterations"] > 0
    assert steps["amg"]["alpha_perp"] == pytest.approx(steps["direct"]["alpha_perp"], abs=1e-10)


def test_a_mode_localises_on_the_reduced_cells_as_in_3d():
    """The "perturb" report's mode localisation (cells carrying half of a mode's volume change)
    of a tied mode is the same on the reduced assembler as on the 3-D one."""
    from gelkit_builtins.fe.stability import mode_localisation

    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element="hex27")).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    asm, cons, *_ = HexFESolver().build(problem)
    mode = np.random.default_rng(2).standard_normal(cons.n_q)
    u = cons.expand(np.zeros(cons.n_q))
    red = mode_localisation(asm, cons, u, mode)
    full = mode_localisation(Assembler(mesh, asm.material, "full"), cons, u, mode)
    assert red == full and 0 < red["cells_half"] < red["n_cells"]


def test_the_tied_fields_are_z_invariant_and_admissible():
    """Any q of the tied constraints gives u_x, u_y equal along every node column and u_z - g_z
    equal along it; the columns cover the mesh and a capped cell has none."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element="hex27", n_fiber=2)).build()
    cols, why = prism_columns(mesh, element_for(27))
    assert cols is not None, why
    cons = tie_constraints(constraints_for(mesh, np.diag([0.0, 0.0, 0.1])), cols)
    u = (cons.T @ np.random.default_rng(1).standard_normal(cons.n_q)).reshape(-1, 3)
    assert np.array_equal(u, u[cols.rep])
    assert np.allclose(mesh.points[:, :2], mesh.points[cols.rep, :2], atol=1e-12)
    capped = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, l=30.0, L=45.0, D_over_d=3.0,
                                                              element="hex8")).build()
    assert prism_columns(capped, element_for(8))[0] is None


def test_a_capped_or_elastic_cell_runs_in_3d():
    """The reduction is chosen only where it is exact; run.json says why not otherwise."""
    capped = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, l=30.0, L=45.0, D_over_d=3.0,
                                                              element="hex8")).build()
    problem = CellProblem(capped, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    solver = HexFESolver()
    solver.build(problem)
    assert solver.reduction == {"kind": "none", "reason": "the fiber does not run through the cell"}
    elastic = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(
        **THROUGH, element="hex8", fiber={"kind": "neo-hookean", "contrast": 1e3})).build()
    solver.build(CellProblem(elastic, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F)))
    assert solver.reduction["kind"] == "none" and "elastic" in solver.reduction["reason"]


def test_a_column_held_at_one_node_only_runs_in_3d():
    """A node held (added to the fiber set) whose column's lowest node is free: the tied fields
    would leave the constraints, so the solver runs the 3-D problem and says why."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element="hex8")).build()
    top = np.setdiff1d(mesh.point_sets["face_z"], mesh.point_sets["fiber"])[0]
    mesh.point_sets["fiber"] = np.append(mesh.point_sets["fiber"], top)
    solver = HexFESolver()
    _, cons, *_ = solver.build(CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F)))
    assert solver.reduction["kind"] == "none" and "constrained differently" in solver.reduction["reason"]
    assert cons.rows is None


def test_the_reduced_check_covers_the_z_invariant_modes_only():
    """On the known unstable Nv/Vm = 1e-6 through path (hex27 level 0, README "What the known
    unstable states are") at its final stimulus: the reduced tangent is the 3-D tangent
    restricted to the tied fields (T^T K_3D T, K_3D from the 3-D assembler, equals the reduced
    assembler's), it is positive definite, and the 3-D tangent of the same state is not: the
    element artefact's unstable mode varies along z, which the reduction excludes."""
    from gelkit_builtins.fe import stability as st

    geo = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH, element="hex27"))
    sc = CellContraction(CellContraction.Params(nv_vm=1e-6), model=ConstantChi(), geometry=geo,
                         solver=HexFESolver())
    problem = sc.problem()
    solver = HexFESolver()
    asm, cons, _, newton, _ = solver.build(problem)
    assert solver.reduction["kind"] == "z-invariant"
    newton.opt.stability = "off"
    s0, s1 = problem.stimulus_path
    q = np.zeros(cons.n_q)
    for t in np.linspace(0, 1, 9):
        q, _ = newton.solve_at(q, s0 + t * (s1 - s0))
    u, _, K_red = newton.residual_q(q, s1)
    asm3 = Assembler(problem.mesh, asm.material, "full")
    _, K3 = asm3.residual(u, s1)
    T = cons.T.toarray()
    A3 = T.T @ K3.toarray() @ T
    A_red = T.T @ K_red.toarray() @ T
    assert np.abs(A_red - A3).max() < 1e-10 * np.abs(A3).max()
    assert st.inertia_check(K3, cons).status == st.STABLE
    assert st.inertia_check(K_red, cons).status == st.STABLE
    cons3 = constraints_for(problem.mesh)
    assert st.inertia_check(K3, cons3).status == st.UNSTABLE
