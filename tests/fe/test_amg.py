"""Verification 6: AMG-CG convergence factor is mesh independent (within 1.5 in iterations)."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.amg import AMGSolver
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.geometry.fiber_cell import FiberCell

from .conftest import CHI_I, NV_VM, PHI_I


def _tangent(model, n):
    """Tangent of a box with a rigid square inclusion (capped), mid-way into the first step."""
    mesh = box_mesh((n, n, n), size=(20.0, 20.0, 20.0), element="hex8", fiber=(n // 4, n // 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, lin, newton, _ = HexFESolver(HexFESolver.Params(linear="amg")).build(problem)
    f, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    return K, cons, mesh.points


def _capped_tangent(model, level):
    """Tangent of the body-fitted capped cell of Fig. 7 (l/d = 20, L/l = 2, D = 40 nm, eighth,
    hex8 Q1/P0), mid-way into the first step: graded, elements stretched up to 20:1."""
    mesh = FiberCell(FiberCell.Params(element="hex8", level=level, d=10.0, l_over_d=20.0, L_over_l=2.0,
                                      D=40.0)).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg")).build(problem)
    f, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    return K, cons, mesh.points


def _factors(tangents):
    factors, iters = [], []
    for K, cons, X in tangents:
        b = np.random.default_rng(0).standard_normal(cons.n_q)
        x, info = AMGSolver(points=X).solve(K, cons, b, rtol=1e-8)
        assert info["method"] == "amg-cg" and info["status"] == "ok"
        factors.append(info["cg_history"][-1] ** (1 / info["iterations"]))
        iters.append(info["iterations"])
    return np.array(factors), iters


def test_amg_cg_convergence_factor_is_mesh_independent_on_the_capped_cell(model):
    """Three levels (0.8k, 6.6k, 52k unknowns) of the real mesh. With algebraic aggregation and
    translations this gave 24 -> 39 -> 60 iterations (factors 0.46, 0.62, 0.73)."""
    factors, iters = _factors(_capped_tangent(model, lv) for lv in (0, 1, 2))
    print("capped cell AMG-CG iterations", iters, "convergence factors", factors.round(3))
    assert factors.max() < 0.6
    implied = 1 / -np.log(factors)
    assert implied.max() / implied.min() < 1.5


def test_amg_cg_convergence_factor_is_mesh_independent(model):
    factors, iters = [], []
    for n in (8, 12, 16):
        K, cons, X = _tangent(model, n)
        b = np.random.default_rng(0).standard_normal(cons.n_q)
        amg = AMGSolver(points=X)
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


def test_amg_falls_back_to_algebraic_aggregation_without_coordinates(model):
    K, cons, _ = _tangent(model, 8)
    amg = AMGSolver()  # no points
    b = np.random.default_rng(2).standard_normal(cons.n_q)
    x, info = amg.solve(K, cons, b, rtol=1e-8)
    assert info["status"] == "ok" and amg._geo[2] == "standard" and amg._geo[1].shape[1] == 3
    with pytest.raises(ValueError, match="nullspace"):
        AMGSolver(nullspace="rotations")


def test_amg_reuses_coarse_levels_within_a_step(model):
    K, cons, X = _tangent(model, 8)
    amg = AMGSolver(points=X)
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


def test_preconditioner_is_spd_where_the_plain_schur_form_was_indefinite(model):
    """Capped cell, hex27 Q2/P1, after one Newton iteration of the first load step, with the
    step's first hierarchy reused (as the solver does): the macro Schur complement
    K_mm - K_mu Z (Z = one V-cycle on K_um) is indefinite there, because S is ~1e-3 of K_mm.
    The Galerkin form W^T A W keeps the preconditioner SPD, and CG converges."""
    from gelkit_builtins.fe.linsolve import Bordered as _Bordered, reduce_blocks

    mesh = FiberCell(FiberCell.Params(element="hex27", level=0, n_arc=1, d=10.0, l_over_d=20.0,
                                      L_over_l=2.0, D=40.0)).build()
    s = CHI_I + 0.0056
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, s))
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg", formulation="mixed")).build(problem)
    amg = AMGSolver(points=mesh.points)
    f, K = asm.residual(np.zeros(asm.n_dof), s)
    amg.setup(reduce_blocks(K, cons)[0], cons)  # the step's first tangent
    q = DirectSolver().solve(K, cons, -(cons.T.T @ f))[0]  # one full Newton step
    f, K = asm.residual(cons.expand(q), s)
    R = cons.T.T @ f
    A = _Bordered(*reduce_blocks(K, cons))
    amg.setup(A.K_uu, cons)  # reuse: the new tangent on the finest level
    Z = np.column_stack([amg.vcycle(A.K_um[:, k].toarray().ravel()) for k in range(A.n_m)])
    assert np.linalg.eigvalsh(A.K_mm - A.K_um.T @ Z).min() < 0  # the plain form fails here
    apply = amg.preconditioner(A)
    n = A.n_u + A.n_m
    P = np.column_stack([apply(e) for e in np.eye(n)])
    assert np.abs(P - P.T).max() < 1e-9 * np.abs(P).max()
    assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() > 0
    x, info = amg.solve(K, cons, -R, rtol=1e-8)
    assert info["method"] == "amg-cg" and info["status"] == "ok"


def test_q1_interpolation_into_q2_reproduces_trilinear_fields_exactly():
    """p-multigrid's prolongation: vertex values of a trilinear field f = (1 + x)(2 - y)(3 + z)
    (any Q1 function) give the same field at every hex27 node of a curved, graded mesh: Q1 is in Q2."""
    from gelkit_builtins.fe.p_multigrid import node_prolongation, q1_in_q2_weights

    assert np.allclose(q1_in_q2_weights().sum(axis=1), 1.0)  # partition of unity
    mesh = box_mesh((3, 2, 2), size=(3.0, 2.0, 5.0), element="hex27")
    P, vertices = node_prolongation(mesh.cells, mesh.n_points)
    assert len(vertices) == 4 * 3 * 3 and set(P.indices) == set(vertices)
    x, y, z = mesh.points.T
    f = (1 + x) * (2 - y) * (3 + z)
    g = np.zeros(mesh.n_points)
    g[vertices] = f[vertices]
    assert np.abs(P @ g - f).max() < 1e-12 * np.abs(f).max()


def test_p_multigrid_cg_converges_on_the_capped_hex27_cell_and_agrees_with_direct(model):
    """hex27 Q2/P1 on the Fig. 7 cell at level 0: the hex27 -> hex8 -> smoothed-aggregation
    hierarchy preconditions CG to 1e-8 (bench/bench_amg.py: 30 iterations against 21 for
    aggregation on the Q2 stencil, at an eighth of its set-up), same solution as SuperLU."""
    mesh = FiberCell(FiberCell.Params(element="hex27", level=0, d=10.0, l_over_d=20.0, L_over_l=2.0,
                                      D=40.0)).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg", formulation="mixed")).build(problem)
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    amg = AMGSolver({"p_multigrid": True}, points=mesh.points, cells=mesh.cells)
    x, info = amg.solve(K, cons, b, rtol=1e-8)
    assert amg.p_multigrid and info["method"] == "amg-cg" and info["status"] == "ok"
    assert info["iterations"] <= 45
    s = amg.summary()
    assert s["unknowns"][1] < s["unknowns"][0] / 5  # the hex8 vertices: about 1/8 of the hex27 nodes
    xd, _ = DirectSolver().solve(K, cons, b)
    assert np.abs(x - xd).max() < 1e-6 * np.abs(xd).max()


def test_a_hierarchy_built_outside_solve_is_rated_by_its_first_solve(model):
    """The stability check builds the hierarchy through ``setup`` (LOBPCG's preconditioner); the
    first CG solve on it is the reference rate, so a later slower solve still drops it (it
    was kept for the whole run before: CG iterations per solve grew 10 -> 98 on one hierarchy)."""
    from gelkit_builtins.fe.linsolve import Bordered, reduce_blocks

    K, cons, X = _tangent(model, 8)
    b = np.random.default_rng(1).standard_normal(cons.n_q)
    amg = AMGSolver(points=X, reuse="run", rebuild_growth=1e-9)  # every kept solve is "slower"
    amg.new_step()
    amg.setup(Bordered(*reduce_blocks(K, cons)).K_uu, cons)
    amg.solve(K, cons, b, rtol=1e-8)
    assert amg.ml is not None and amg.builds == 1  # the reference solve keeps it
    amg.solve(K, cons, b, rtol=1e-8)
    assert amg.ml is None  # slower than 1e-9 x the reference: rebuilt at the next solve
    _, info = amg.solve(K, cons, b, rtol=1e-8)
    assert info["status"] == "ok" and amg.builds == 2


@pytest.mark.parametrize("contrast", [1.0, 1e6])
def test_p_multigrid_cg_converges_on_an_elastic_hex27_fiber_and_agrees_with_direct(model, contrast):
    """A meshed neo-Hookean fiber bonded to the gel (capped Fig. 7 cell, hex27 level 0, gel and
    fiber cells in one hex27 -> hex8 prolongation, six rigid-body modes): CG to 1e-8 in a bounded
    number of iterations at fiber/gel stiffness contrasts 1 and 1e6, the same solution as SuperLU."""
    fiber = {"kind": "neo-hookean", "contrast": contrast}
    mesh = FiberCell(FiberCell.Params(element="hex27", level=0, d=10.0, l_over_d=20.0, L_over_l=2.0,
                                      D=40.0, fiber=fiber)).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, lin, *_ = HexFESolver(HexFESolver.Params(linear="amg")).build(problem)
    assert lin.p_multigrid and lin.nullspace == "rigid"  # the default for an elastic hex27 fiber
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    x, info = lin.solve(K, cons, b, rtol=1e-8)
    assert info["method"] == "amg-cg" and info["status"] == "ok" and info["iterations"] <= 45
    assert lin.summary()["unknowns"][1] < lin.summary()["unknowns"][0] / 5
    xd, _ = DirectSolver().solve(K, cons, b)
    assert np.abs(x - xd).max() < 1e-6 * np.abs(xd).max()


def test_a_hierarchy_kept_across_load_steps_is_rebuilt_when_cg_slows_down(model):
    K, cons, X = _tangent(model, 8)
    b = np.random.default_rng(1).standard_normal(cons.n_q)
    keep = AMGSolver(points=X, reuse="run", rebuild_growth=1e9)  # never slow enough
    for _ in range(3):
        keep.new_step()
        keep.solve(K, cons, b, rtol=1e-8)
    assert keep.builds == 1
    eager = AMGSolver(points=X, reuse="run", rebuild_growth=1e-9)  # every kept solve is "slower"
    for _ in range(3):
        eager.new_step()
        _, info = eager.solve(K, cons, b, rtol=1e-8)
        assert info["status"] == "ok"
    assert eager.builds == 2  # built, kept once (too slow), rebuilt, kept (too slow: next solve rebuilds)
    step = AMGSolver(points=X, reuse="step")
    for _ in range(3):
        step.new_step()
        step.solve(K, cons, b, rtol=1e-8)
    assert step.builds == 3
    with pytest.raises(ValueError, match="reuse"):
        AMGSolver(reuse="always")


def test_a_kept_hierarchy_is_rated_on_gmres_solves_of_an_indefinite_tangent(model):
    """Negative curvature sends CG to GMRES; that solve is rated as well (a hierarchy never rated
    there stayed for a whole run of indefinite tangents), and a kept hierarchy on which GMRES
    fails is dropped. K - c mean|diag K| I: indefinite, same pattern as K."""
    import scipy.sparse as sp

    K, cons, X = _tangent(model, 8)
    b = np.random.default_rng(1).standard_normal(cons.n_q)
    shifted = {c: (K - c * np.abs(K.diagonal()).mean() * sp.eye(K.shape[0])).tocsr() for c in (0.03, 0.1)}
    for growth, dropped in ((1e9, False), (1e-9, True)):
        amg = AMGSolver(points=X, reuse="run", rebuild_growth=growth)
        amg.new_step()
        amg.solve(K, cons, b, rtol=1e-8)  # built here: the reference rate
        amg.new_step()
        x, info = amg.solve(shifted[0.03], cons, b, rtol=1e-8)
        assert info["method"] == "amg-gmres" and info["status"] == "ok" and amg.builds == 1
        xd, _ = DirectSolver().solve(shifted[0.03], cons, b)
        assert np.linalg.norm(x - xd) <= 1e-6 * np.linalg.norm(xd)
        assert (amg.ml is None) is dropped
    amg = AMGSolver(points=X, reuse="run", rebuild_growth=1e9)  # never slow enough: only a failure drops it
    amg.solve(K, cons, b, rtol=1e-8)
    _, info = amg.solve(shifted[0.1], cons, b, rtol=1e-8)
    assert info["method"] == "amg-gmres->direct" and amg.ml is None


@pytest.mark.parametrize("coarse", [("cg", {"maxiter": 200}), ("pinv", {"rtol": 1e-12}),
                                    ("gauss_seidel", {"iterations": 20}), ("splu", {})],
                         ids=lambda c: c[0])
def test_a_coarse_solver_with_options_the_validator_accepts_solves(model, coarse):
    """Coarse solvers with options AMGParams accepts (it refuses options their pyamg or scipy
    function does not take) run in pyamg and give the direct solution of the same system."""
    from gelkit_builtins.fe.solver import AMGParams

    K, cons, X = _tangent(model, 4)
    b = np.random.default_rng(1).standard_normal(cons.n_q)
    params = AMGParams(coarse_solver=coarse, max_coarse=50)
    x, info = AMGSolver(params.model_dump(), points=X).solve(K, cons, b, rtol=1e-10)
    assert info["status"] == "ok", info
    xd, _ = DirectSolver().solve(K, cons, b)
    assert np.linalg.norm(x - xd) <= 1e-7 * np.linalg.norm(xd)


def test_strength_is_skipped_only_where_nothing_reads_it():
    """Levels with predefined aggregation and Jacobi (unfiltered) or Richardson smoothing get no
    strength matrix; the levels below keep the user's, level by level; any other smoother or
    aggregation keeps it everywhere."""
    from gelkit_builtins.fe.amg import strength_where_used

    sym, ev = ("symmetric", {"theta": 0.0}), ("evolution", {})
    pre = ("predefined", {"AggOp": None})
    jac = ("jacobi", {"omega": 4.0 / 3.0})
    assert strength_where_used(sym, [pre, pre, "standard"], jac) == [None, None, sym]
    assert strength_where_used([ev, sym], [pre, "standard"], jac) == [None, sym]
    assert strength_where_used([ev, sym, ev], [pre, pre], "richardson") == [None, None, ev]
    assert strength_where_used(sym, "standard", jac) == sym
    assert strength_where_used(sym, [pre, "standard"], ("energy", {})) == sym
    assert strength_where_used(sym, [pre, "standard"], ("jacobi", {"filter_entries": True})) == sym
    assert strength_where_used(sym, [pre, pre, "standard"], [jac, ("energy", {})]) == [None, sym]


def test_hierarchy_without_the_unused_strength_matrix_is_the_same(model, monkeypatch):
    """The hierarchy (A, P, R of every level) on the capped cell is the one pyamg builds with the
    strength matrix computed on every level (its random spectral-radius estimate seeded alike)."""
    from gelkit_builtins.fe import amg as amg_mod
    from gelkit_builtins.fe.linsolve import reduce_blocks

    K, cons, X = _capped_tangent(model, 0)
    K_uu = reduce_blocks(K, cons)[0]
    levels = []
    for skip in (True, False):
        if not skip:
            monkeypatch.setattr(amg_mod, "strength_where_used", lambda strength, aggregate, smooth: strength)
        np.random.seed(3)
        solver = AMGSolver(points=X)
        solver.setup(K_uu, cons)
        levels.append(solver.ml.levels)
    assert len(levels[0]) == len(levels[1]) >= 2
    for a, b in zip(*levels):
        for name in ("A", "P", "R"):
            if getattr(a, name, None) is not None:
                assert abs(getattr(a, name) - getattr(b, name)).max() == 0.0


def test_hierarchy_is_the_same_whatever_the_global_rng_and_leaves_it_alone(model):
    """pyamg's spectral-radius estimate draws its start from numpy's global generator; the
    solver seeds it for the set-up: two set-ups after different global draws build the same
    hierarchy and take the same CG iterations, and the caller's global stream goes on as if
    the set-up had not run."""
    from gelkit_builtins.fe.linsolve import reduce_blocks

    K, cons, X = _capped_tangent(model, 0)
    K_uu = reduce_blocks(K, cons)[0]
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    levels, iters = [], []
    for seed in (1, 2):
        np.random.seed(seed)
        expected = np.random.rand(3)
        np.random.seed(seed)
        solver = AMGSolver(points=X, reuse=False)
        solver.setup(K_uu, cons)
        assert np.array_equal(np.random.rand(3), expected)  # the global stream is untouched
        levels.append(solver.ml.levels)
        np.random.seed(seed + 10)
        iters.append(solver.solve(K, cons, b, rtol=1e-8)[1]["iterations"])
    assert len(levels[0]) == len(levels[1]) >= 2
    for a, c in zip(*levels):
        for name in ("A", "P", "R"):
            if getattr(a, name, None) is not None:
                assert abs(getattr(a, name) - getattr(c, name)).max() == 0.0
    assert iters[0] == iters[1]


def test_single_precision_vcycle_converges_to_the_double_tolerance_and_agrees_with_direct(model):
    """``precision = "single"``: the V-cycle in float32 inside float64 CG. CG reaches the same
    relative residual (checked on the float64 operator, not CG's own recurrence), the solution
    agrees with the direct solver's, and the preconditioner is symmetric to float32 rounding
    (u.M v = v.M u to 1e-5 relative, where double agrees to 1e-12). The finest level smooths with
    a float32 copy that shares K_uu's index arrays, refreshed when a kept hierarchy takes a new
    tangent; the coarsest level keeps its float64 direct solve."""
    from gelkit_builtins.fe.linsolve import reduce_blocks

    K, cons, X = _tangent(model, 8)
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    xd, _ = DirectSolver().solve(K, cons, b)
    its = {}
    for prec in ("double", "single"):
        amg = AMGSolver({"precision": prec, "max_coarse": 100}, points=X)  # three levels
        x, info = amg.solve(K, cons, b, rtol=1e-10)
        A = reduce_blocks(K, cons)
        assert info["method"] == "amg-cg" and info["status"] == "ok"
        its[prec] = info["iterations"]
        assert np.abs(x - xd).max() < 1e-7 * np.abs(xd).max()
        u, v = np.random.default_rng(3).standard_normal((2, cons.n_u))
        Mu, Mv = amg.vcycle(u), amg.vcycle(v)
        assert Mu.dtype == np.float64
        asym = abs(u @ Mv - v @ Mu) / abs(u @ Mv)
        assert asym < (1e-5 if prec == "single" else 1e-12)
    assert "single-precision" in repr(amg)
    levels = amg.ml.levels
    assert len(levels) == 3
    assert amg._A0.dtype == np.float32 and np.shares_memory(amg._A0.indices, levels[0].A.indices)
    assert levels[0].A.dtype == np.float64 and levels[-1].A.dtype == np.float64
    assert all(lv.A.dtype == np.float32 for lv in levels[1:-1]) and all(lv.P.dtype == np.float32 for lv in levels[:-1])
    assert its["single"] <= its["double"] + 2
    # a kept hierarchy takes the new tangent's values in its float32 copy
    _, info = amg.solve(1.01 * K, cons, b, rtol=1e-10)
    assert info["status"] == "ok" and not amg._fresh
    assert np.array_equal(amg._A0.data, levels[0].A.data.astype(np.float32))
    assert A[0].shape == amg._A0.shape
    with pytest.raises(ValueError, match="precision"):
        AMGSolver({"precision": "half"})
