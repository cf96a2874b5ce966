"""Verification 6: AMG-CG convergence factor is mesh independent (within 1.5 in iterations)."""

import numpy as np

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.linsolve import AMGSolver, DirectSolver
from gelkit_builtins.fe.solver import HexFESolver

from .conftest import CHI_I, NV_VM, PHI_I


def _tangent(model, n):
    """Tangent of a box with a rigid square inclusion (capped), mid-way into the first step."""
    mesh = box_mesh((n, n, n), size=(20.0, 20.0, 20.0), element="hex8", fiber=(n // 4, n // 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, lin, newton, _ = HexFESolver(HexFESolver.Params(linear="amg")).build(problem)
    f, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    return K, cons


def test_amg_cg_convergence_factor_is_mesh_independent(model):
    factors, iters = [], []
    for n in (8, 12, 16):
        K, cons = _tangent(model, n)
        b = np.random.default_rng(0).standard_normal(cons.n_q)
        amg = AMGSolver()
        x, info = amg.solve(K, cons, b, rtol=1e-8)
        assert info["method"] == "amg-cg" and info["status"] == "ok"
        hist = info["cg_history"]
        factors.append(hist[-1] ** (1 / info["iterations"]))
        iters.append(info["iterations"])
        if n == 8:  # AMG and the direct solver agree
            xd, _ = DirectSolver().solve(K, cons, b)
            assert np.abs(x - xd).max() < 1e-6 * np.abs(xd).max()
    factors = np.array(factors)
    print("AMG-CG iterations", iters, "convergence factors", factors.round(3))
    assert factors.max() < 0.7
    # iterations to a fixed tolerance scale as 1/|log factor|: within a factor 1.5 over the levels
    implied = 1 / -np.log(factors)
    assert implied.max() / implied.min() < 1.5


def test_amg_reuses_coarse_levels_within_a_step(model):
    K, cons = _tangent(model, 8)
    amg = AMGSolver()
    b = np.random.default_rng(1).standard_normal(cons.n_q)
    amg.solve(K, cons, b, rtol=1e-8)
    ml = amg.ml
    _, info = amg.solve(1.01 * K, cons, b, rtol=1e-8)
    assert amg.ml is ml and info["status"] == "ok"
    amg.new_step()
    amg.solve(K, cons, b, rtol=1e-8)
    assert amg.ml is not ml


def test_full_solve_with_amg_equals_direct(model):
    from .conftest import CHI_F

    mesh = box_mesh((4, 4, 4), size=(20.0, 20.0, 20.0), element="hex8", fiber=(1, 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    amg = HexFESolver(HexFESolver.Params(linear="amg")).solve(problem)
    direct = HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
    assert amg.stats["linear_solver"] == "amg" and amg.stats["iterations"]["krylov"] > 0
    for key in ("alpha_perp", "alpha_par", "A"):
        assert abs(amg.steps[-1][key] - direct.steps[-1][key]) < 1e-9
    t = amg.stats["timings"]
    assert t["amg_setup"] > 0 and t["krylov"] > 0 and t["assembly"] > 0
