"""The optional PARDISO direct solver (``linear = "pardiso"``, the gelkit[pardiso] extra).

Always run: without pypardiso a case asking for it is refused before the run (exit 2, the field
and the install line named), and ``auto`` keeps SuperLU, saying why. With pypardiso installed
(skipped otherwise): its solves and stability verdicts agree with SuperLU's on a small cell, its
inertia of an indefinite tangent matches a dense eigensolver's count and is what the stability
check uses, and a factorisation with perturbed pivots is not offered for the inertia."""

import sys

import numpy as np
import pytest
import scipy.sparse as sp
from pydantic import ValidationError
from typer.testing import CliRunner

from gelkit.cli import app
from gelkit.interfaces import CellProblem
from gelkit_builtins.fe import pardiso
from gelkit_builtins.fe import solver as fe_solver
from gelkit_builtins.fe import stability as st
from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I
from .test_stability import dense_reduced, jacobi_eigenvalues, tangent_at

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")

HAVE = pardiso.missing() is None
needs_pardiso = pytest.mark.skipif(not HAVE, reason="pypardiso (MKL PARDISO) not installed: pip install 'gelkit[pardiso]'")
#: a capped hex27 cell of 130 unknowns (3 macroscopic)
CAPPED = dict(d=10.0, l_over_d=2.0, L_over_l=2.0, D_over_d=2.0, n_arc=1, element="hex27", refine=1)
THROUGH8 = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex8", level=0)

CELL = """
[scene]
kind = "cell"
[model]
kind = "constant-chi"
[geometry]
kind = "fiber-cell"
d = 10
l_over_d = 2
L_over_l = 2
D_over_d = 2
n_arc = 1
element = "hex27"
[solver]
kind = "hex-fe"
linear = "pardiso"
"""


@pytest.fixture
def without_pypardiso(monkeypatch):
    """pypardiso cannot be imported (as on CI): the real import path fails."""
    monkeypatch.setitem(sys.modules, "pypardiso", None)
    pardiso._library.cache_clear()
    yield
    monkeypatch.undo()
    pardiso._library.cache_clear()


def problem_of(geometry):
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**geometry)).build()
    return CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))


def test_a_case_asking_for_pardiso_without_it_is_refused_before_the_run(tmp_path, without_pypardiso):
    assert pardiso.missing() is not None
    case = tmp_path / "p.toml"
    case.write_text(CELL)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
    msg = f"exit {res.exit_code}\n{res.output}"
    assert res.exit_code == 2, msg
    assert "Traceback" not in res.output, msg
    assert res.output.startswith(str(case) + ": "), msg
    for part in ("solver.linear", "pypardiso", "pip install 'gelkit[pardiso]'", 'linear = "direct"'):
        assert part in res.output, f"{part!r} missing from:\n{msg}"
    assert not out.exists(), "bad input must leave no output folder"
    with pytest.raises(ValidationError, match=r"gelkit\[pardiso\]"):
        HexFESolver.Params(linear="pardiso")


def test_a_convergence_variant_asking_for_pardiso_without_it_is_refused_before_the_study(tmp_path, without_pypardiso):
    case = tmp_path / "conv.toml"
    case.write_text(CELL.replace('kind = "cell"', 'kind = "convergence"\nlevels = [0]\n'
                                 'variants = [{ element = "hex27" }, { element = "hex27", linear = "pardiso" }]')
                        .replace('linear = "pardiso"\n', ""))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "scene.variants.1.linear" in res.output and "gelkit[pardiso]" in res.output, res.output
    assert not out.exists()


def test_auto_keeps_superlu_without_pardiso_and_says_why(monkeypatch, without_pypardiso):
    monkeypatch.setitem(fe_solver.AUTO_PARDISO_MIN_DOFS, 27, 100)  # this small cell would qualify
    s = HexFESolver(HexFESolver.Params(formulation="mixed"))
    _, cons, lin, _, _ = s.build(problem_of(CAPPED))
    assert cons.n_q >= 100
    assert isinstance(lin, DirectSolver) and lin.name == "direct"
    assert s.linear_choice["chosen"] == "direct"
    assert "pip install 'gelkit[pardiso]'" in s.linear_choice["direct_solver"]


def test_auto_keeps_superlu_below_the_measured_size():
    s = HexFESolver(HexFESolver.Params(formulation="mixed"))
    _, cons, lin, _, _ = s.build(problem_of(CAPPED))
    assert cons.n_q < fe_solver.AUTO_PARDISO_MIN_DOFS[27]
    assert lin.name == "direct" and "not measured faster" in s.linear_choice["direct_solver"]


@needs_pardiso
def test_auto_picks_pardiso_where_installed_and_measured_faster(monkeypatch):
    monkeypatch.setitem(fe_solver.AUTO_PARDISO_MIN_DOFS, 27, 100)
    s = HexFESolver(HexFESolver.Params(formulation="mixed"))
    _, _, lin, _, _ = s.build(problem_of(CAPPED))
    assert lin.name == "pardiso" and s.linear_choice["chosen"] == "pardiso"
    assert "measured faster" in s.linear_choice["direct_solver"]


@needs_pardiso
def test_auto_picks_pardiso_on_the_small_fig6_cells():
    """The Fig. 6 case's cell at D/d = 2, L/l = 1.1 (refine 2, 1,852 unknowns): PARDISO took less
    CPU time than SuperLU on the whole point there (bench/bench_fig6_cost.py), so "auto" takes it
    as it does on the case's larger cells."""
    fig6 = dict(d=10.0, l=200.0, L_over_l=1.1, D_over_d=2.0, element="hex27", n_arc=1, n_fiber=3, refine=2)
    s = HexFESolver(HexFESolver.Params(formulation="mixed"))
    _, cons, lin, _, _ = s.build(problem_of(fig6))
    assert 1_800 <= cons.n_q < 2_000
    assert lin.name == "pardiso" and s.linear_choice["chosen"] == "pardiso"


def test_auto_above_the_superlu_limit_keeps_amg_without_pardiso_and_says_why(monkeypatch, without_pypardiso):
    monkeypatch.setitem(fe_solver.AUTO_DIRECT_MAX_DOFS, 27, 50)   # this small cell is "large"
    monkeypatch.setitem(fe_solver.AUTO_PARDISO_MAX_DOFS, 27, 1000)
    s = HexFESolver(HexFESolver.Params(formulation="mixed"))
    _, cons, lin, _, _ = s.build(problem_of(CAPPED))
    assert 50 < cons.n_q <= 1000
    assert lin.name == "amg" and s.linear_choice["chosen"] == "amg"
    assert "pip install 'gelkit[pardiso]'" in s.linear_choice["direct_solver"]


@needs_pardiso
def test_auto_above_the_superlu_limit_takes_pardiso_up_to_its_measured_size(monkeypatch):
    """Above SuperLU's limit "auto" takes AMG-CG, unless PARDISO is installed and the cell is
    within the size it was measured faster than AMG-CG (AUTO_PARDISO_MAX_DOFS); beyond it, AMG."""
    monkeypatch.setitem(fe_solver.AUTO_DIRECT_MAX_DOFS, 27, 50)
    for hi, expected in ((1000, "pardiso"), (60, "amg")):
        monkeypatch.setitem(fe_solver.AUTO_PARDISO_MAX_DOFS, 27, hi)
        s = HexFESolver(HexFESolver.Params(formulation="mixed"))
        _, cons, lin, _, _ = s.build(problem_of(CAPPED))
        assert 60 < cons.n_q <= 1000
        assert lin.name == expected and s.linear_choice["chosen"] == expected, (hi, s.linear_choice)


@needs_pardiso
def test_pardiso_runs_agree_with_superlu_on_a_small_cell():
    """The same contraction with both direct solvers: the same A (Newton's tolerance), the same
    stability verdicts and smallest eigenvalues, and the check reused PARDISO's factorisations."""
    out = {}
    for lin in ("direct", "pardiso"):
        res = HexFESolver(HexFESolver.Params(linear=lin, formulation="mixed")).solve(problem_of(CAPPED))
        out[lin] = res
    d, p = out["direct"], out["pardiso"]
    assert p.stats["linear_solver"] == "pardiso"
    assert p.stats["linear"]["fallbacks"] == 0 and p.stats["linear"]["analyses"] == 1
    assert len(d.steps) == len(p.steps)
    assert p.steps[-1]["A"] == pytest.approx(d.steps[-1]["A"], rel=1e-9)
    assert [r["stability"] for r in p.steps] == [r["stability"] for r in d.steps]
    lam_d = np.array([r["min_eigenvalue"] for r in d.steps[1:]])
    lam_p = np.array([r["min_eigenvalue"] for r in p.steps[1:]])
    np.testing.assert_allclose(lam_p, lam_d, rtol=1e-5, atol=1e-12)
    assert p.stats["stability"]["cost"]["factorisations_reused"] > 0


@needs_pardiso
def test_the_check_factorises_with_pardiso_where_newton_left_no_factorisation():
    """The initial state converges without a Newton iteration, so no factorisation of its tangent
    is left to reuse: the check factorises it with PARDISO (the solver's kept analysis) instead of
    SuperLU, and its verdict and smallest eigenvalue are SuperLU's (a run with the direct solver)."""
    out = {lin: HexFESolver(HexFESolver.Params(linear=lin, formulation="mixed")).solve(problem_of(CAPPED))
           for lin in ("direct", "pardiso")}
    d, p = out["direct"], out["pardiso"]
    assert p.stats["linear"]["stability_factorisations"] >= 1
    assert p.stats["linear"]["analyses"] == 1 and p.stats["linear"]["fallbacks"] == 0
    assert p.steps[0]["newton_iterations"] == 0 and p.steps[0]["stability"] == d.steps[0]["stability"] == "stable"
    assert p.steps[0]["min_eigenvalue"] == pytest.approx(d.steps[0]["min_eigenvalue"], rel=1e-5)


@needs_pardiso
def test_pardiso_inertia_of_an_indefinite_tangent():
    """A tangent shifted to be indefinite (a known-unstable state): PARDISO's solve matches a
    dense one, its count of negative eigenvalues (K_uu's and the Schur block's) equals a dense
    eigensolver's, and the stability check from its factorisation agrees with SuperLU's."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH8)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    K, cons = tangent_at(problem, CHI_F)
    K = K - 0.02 * abs(K).max() * sp.identity(K.shape[0], format="csr")
    A = dense_reduced(K, cons)
    lam = jacobi_eigenvalues(A)
    rhs = np.random.default_rng(3).standard_normal(cons.n_q)
    lin = pardiso.PardisoSolver()
    x, info = lin.solve(K, cons, rhs)
    assert info["method"] == "pardiso" and info["inertia"]
    np.testing.assert_allclose(x, np.linalg.solve(A, rhs), rtol=1e-8, atol=1e-12 * np.abs(x).max())
    assert lin.factor is not None and lin.factor[0] is K
    v = st.inertia_check(K, cons, lu=lin.factor[1])
    assert v.negative == int((lam <= 0).sum()) >= 1
    assert v.status == st.UNSTABLE
    assert v.min_eigenvalue == pytest.approx(lam[0], rel=1e-5)
    ref = st.inertia_check(K, cons)  # SuperLU's own factorisation
    assert ref.negative == v.negative and ref.min_eigenvalue == pytest.approx(v.min_eigenvalue, rel=1e-6)


@needs_pardiso
def test_perturbed_pivots_are_not_offered_for_the_inertia():
    """A singular matrix (a stored zero diagonal block): PARDISO perturbs the pivot, so its count
    is of a nearby matrix; the stability check must not take it."""
    h = pardiso._Pardiso()
    U = sp.csr_matrix((np.array([2.0, 0.0, 3.0]), np.array([0, 1, 2]), np.array([0, 1, 2, 3])), shape=(3, 3))
    h.analyse(U)
    h.factorise(U.data)
    f = pardiso._Factor(h)
    assert f.perturbed >= 1 and not f.exact
    assert st.negative_pivots(f) is None
    h.factorise(np.array([2.0, -1.0, 3.0]))  # nonsingular: exact, one negative
    g = pardiso._Factor(h)
    assert g.exact and st.negative_pivots(g) == 1
    with pytest.raises(RuntimeError, match="replaced"):
        f.solve(np.ones(3))


@needs_pardiso
def test_a_solve_above_the_residual_bound_is_redone_by_superlu(monkeypatch):
    monkeypatch.setattr(pardiso.PardisoSolver, "max_residual", 0.0)
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH8)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    K, cons = tangent_at(problem, CHI_F)
    rhs = np.random.default_rng(4).standard_normal(cons.n_q)
    lin = pardiso.PardisoSolver()
    x, info = lin.solve(K, cons, rhs)
    assert info["method"] == "pardiso -> direct" and "residual" in info["fallback"]
    assert lin.counts["fallbacks"] == 1
    np.testing.assert_allclose(x, DirectSolver().solve(K, cons, rhs)[0], rtol=1e-10, atol=1e-14)


@needs_pardiso
def test_pardiso_inertia_of_a_shifted_laplacian_matches_its_closed_form():
    """The 7-point Laplacian on an m^3 grid (Dirichlet) has the eigenvalues
    sum_i (2 - 2 cos(pi k_i / (m + 1))); shifted by sigma, PARDISO's negative pivots are the
    count of those below sigma, with one thread and with two."""
    m, sigma = 10, 0.7
    L1 = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(m, m))
    eye = sp.identity(m)
    A = (sp.kron(sp.kron(L1, eye), eye) + sp.kron(sp.kron(eye, L1), eye) + sp.kron(sp.kron(eye, eye), L1)
         - sigma * sp.identity(m**3)).tocsr()
    lam1 = 2 - 2 * np.cos(np.pi * np.arange(1, m + 1) / (m + 1))
    lam = (lam1[:, None, None] + lam1[None, :, None] + lam1[None, None, :]).ravel() - sigma
    assert np.abs(lam).min() > 1e-3  # no eigenvalue at the shift
    U = sp.triu(A, format="csr")
    U.sort_indices()
    b = np.ones(m**3)
    for threads in (1, 2):
        h = pardiso._Pardiso(threads)
        h.analyse(U)
        h.factorise(U.data)
        f = pardiso._Factor(h)
        assert f.exact and f.negative == int((lam < 0).sum()) > 0
        assert np.linalg.norm(A @ f.solve(b) - b) <= 1e-10 * np.linalg.norm(b)
