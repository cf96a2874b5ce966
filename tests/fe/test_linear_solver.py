"""The linear-solver interface (fe/linsolve.py): every shipped solver keeps the contract, the FE
solver takes a solver object as well as a name, and solvers, meshes and problems describe
themselves."""

import json

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.amg import AMGSolver
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.linear_solvers import make_linear_solver
from gelkit_builtins.fe.linsolve import Bordered, LinearSolver, reduce_blocks
from gelkit_builtins.fe.solver import HexFESolver

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I


def _system(model, n=6):
    """A first-step tangent of a capped box (periodic-free eighth cell with macro DOFs)."""
    mesh = box_mesh((n, n, n), size=(20.0, 20.0, 20.0), element="hex8", fiber=(max(1, n // 4), n // 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.006))
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="direct")).build(problem)
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI_I + 0.004)
    return mesh, K, cons


@pytest.mark.parametrize("make", [lambda X: DirectSolver(), lambda X: AMGSolver(points=X),
                                  lambda X: AMGSolver(), lambda X: make_linear_solver("amg", points=X),
                                  lambda X: make_linear_solver("direct")])
def test_every_shipped_linear_solver_keeps_the_contract(model, make):
    mesh, K, cons = _system(model)
    assert cons.n_m > 0  # the macro Schur step is exercised
    lin = make(mesh.points)
    assert isinstance(lin, LinearSolver) and isinstance(lin.name, str)
    assert type(lin).__name__ in repr(lin)
    b = np.random.default_rng(3).standard_normal(cons.n_q)
    lin.new_step()
    x, info = lin.solve(K, cons, b, rtol=1e-9, indefinite_ok=True)
    assert x.shape == (cons.n_q,) and np.all(np.isfinite(x))
    assert {"method", "iterations", "status"} <= set(info) and info["status"] == "ok"
    assert isinstance(info["iterations"], int) and info["iterations"] >= 0
    A = Bordered(*reduce_blocks(K, cons))
    res = np.linalg.norm(A.matvec(x) - b) / np.linalg.norm(b)
    assert res < 1e-8  # every solver reaches the asked tolerance (the direct one far below)
    # and agrees with the reduced matrix assembled independently: (T^T K T) x = b
    assert np.linalg.norm(cons.T.T @ (K @ (cons.T @ x)) - b) / np.linalg.norm(b) < 1e-8
    assert set(lin.timings) >= {"setup", "solve", "reduce"} and lin.timings["solve"] > 0
    json.dumps(lin.describe())  # run.json-ready


def test_amg_describes_its_hierarchy_as_pyamg_counts_it(model):
    mesh, K, cons = _system(model, 8)
    amg = AMGSolver(points=mesh.points)
    assert "no hierarchy yet" in repr(amg)
    amg.solve(K, cons, np.ones(cons.n_q), rtol=1e-8)
    s = amg.summary()
    assert s["levels"] == len(amg.ml.levels) >= 2
    assert s["unknowns"][0] == cons.n_u and s["nonzeros"][0] == reduce_blocks(K, cons)[0].nnz
    assert s["operator_complexity"] == pytest.approx(amg.ml.operator_complexity(), rel=1e-12)
    assert all(a > b for a, b in zip(s["unknowns"], s["unknowns"][1:]))  # coarsening coarsens
    text = repr(amg)
    assert f"{s['levels']} levels" in text and "operator complexity" in text and "geometric" in text


class _Counting(LinearSolver):
    """A user's solver: SuperLU behind a call counter."""

    name = "counting"

    def __init__(self):
        super().__init__()
        self.inner, self.calls, self.steps = DirectSolver(), 0, 0

    def __repr__(self):
        return f"_Counting({self.calls} solves)"

    def new_step(self):
        self.steps += 1

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        self.calls += 1
        x, info = self.inner.solve(K, cons, rhs)
        for k in ("setup", "solve", "reduce"):
            self.timings[k] = self.inner.timings[k]
        return x, info


def test_the_fe_solver_uses_an_injected_linear_solver_object(model):
    mesh = box_mesh((4, 4, 4), size=(20.0, 20.0, 20.0), element="hex8", fiber=(1, 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    lin = _Counting()
    params = HexFESolver.Params(linear=lin)
    assert "_Counting" in json.dumps(params.model_dump(mode="json"))  # a case record stays writable
    injected = HexFESolver(params).solve(problem)
    by_name = HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
    assert lin.calls == injected.stats["iterations"]["linear_solves"] > 0
    assert lin.steps == len(injected.steps) - 1  # new_step before every load step
    assert injected.stats["linear_solver"] == "counting" and injected.stats["linear"]["requested"] == "object"
    assert injected.steps[-1]["A"] == pytest.approx(by_name.steps[-1]["A"], abs=1e-12)


def test_auto_records_which_solver_it_chose_and_why(model):
    mesh = box_mesh((4, 4, 4), size=(20.0, 20.0, 20.0), element="hex8", fiber=(1, 2))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_I + 0.002))
    res = HexFESolver(HexFESolver.Params(linear="auto", initial_substeps=1)).solve(problem)
    choice = res.stats["linear"]
    assert choice["requested"] == "auto" and choice["chosen"] == res.stats["linear_solver"] == "direct"
    assert choice["unknowns"] <= choice["direct_max_unknowns"] and str(choice["unknowns"]) in choice["reason"]


def test_unknown_linear_solver_names_are_refused():
    with pytest.raises(ValueError, match="'amg', 'direct', 'pardiso' or a LinearSolver"):
        make_linear_solver("cholesky")


def test_mesh_and_problem_describe_themselves(model):
    mesh = box_mesh((2, 3, 4), size=(20.0, 20.0, 20.0), element="hex8")
    text = repr(mesh)
    assert text.startswith(f"Mesh({2 * 3 * 4} hex8 cells, {3 * 4 * 5} points")
    for name, idx in mesh.point_sets.items():
        assert f"{name} ({len(idx)})" in text
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    assert repr(problem).startswith("CellProblem(ConstantChi, chi: ") and "lam_par free" in repr(problem)
    assert text in repr(problem)
