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


class _UphillKrylov:
    """Wraps a real linear solver as an iterative one (``iterations`` > 0) whose direction of the
    first ``bad`` solves is reversed, so not a descent direction, as an inexact Krylov solve of a
    nearly singular tangent may be; ``solve_exact`` is the wrapped exact solve."""

    def __init__(self, inner, bad):
        self.inner, self.bad, self.exact_calls = inner, bad, 0

    def new_step(self):
        self.inner.new_step()

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        x, info = self.inner.solve(K, cons, rhs, rtol=rtol)
        self.bad -= 1
        return (-x if self.bad >= 0 else x), {**info, "method": "amg-cg", "iterations": 7}

    def solve_exact(self, K, cons, rhs):
        self.exact_calls += 1
        return self.inner.solve(K, cons, rhs)


@pytest.mark.parametrize("line_search", ["energy", "residual"])
def test_a_failed_line_search_on_a_krylov_direction_is_retried_with_the_exact_one(model, line_search):
    """Where the line search finds no decrease along an iterative direction, Newton re-solves
    the tangent exactly and goes on (the state is the one of the exact solver throughout); a
    direct direction that fails is not re-solved."""
    cons, lin, newton = _direct_newton(model)
    newton.opt.line_search = line_search
    q_ref, _ = newton.solve_at(np.zeros(cons.n_q), CHI_I + 0.004, check=False)
    newton.lin = wrapped = _UphillKrylov(lin, bad=1)
    q, hist = newton.solve_at(np.zeros(cons.n_q), CHI_I + 0.004, check=False)
    assert wrapped.exact_calls == 1 and newton.counters["exact_resolves"] == 1
    assert hist["residual"][-1] < newton.opt.tol
    assert np.abs(q - q_ref).max() < 1e-8 * max(np.abs(q_ref).max(), 1.0)


def test_fail_fast_cuts_a_grown_step_whose_line_search_stalls(model):
    """A grown step whose line search has to cut below 1/4 is given up (and then halved by the
    stepper) rather than ground through; without fail_fast the same step is ground through."""
    from gelkit_builtins.fe.newton import StepFailure

    cons, lin, newton = _direct_newton(model)
    newton.opt.max_residual_growth = np.inf  # this test is about the fail-fast rule alone
    q0 = np.zeros(cons.n_q)
    with pytest.raises(StepFailure, match="line search cut"):
        newton.solve_at(q0, CHI_F, grown=True)  # chi_i -> chi_f at once: damped Newton needed
    newton.opt.fail_fast = False
    try:
        newton.solve_at(q0, CHI_F, grown=True)
    except StepFailure as e:  # the patient path may still fail, but not for the fail-fast reason
        assert "grown" not in e.reason


# ---------------------------------------------------------------- energy line search
from gelkit_builtins.fe import assembly as _assembly  # noqa: E402
from gelkit_builtins.fe.assembly import Assembler, first_root  # noqa: E402
from gelkit_builtins.fe.box import box_mesh  # noqa: E402
from gelkit_builtins.fe.material import GelMaterial  # noqa: E402
from gelkit_builtins.theory.network import GaussianNetwork  # noqa: E402

from .test_assembly import CASES, _energy  # noqa: E402


def _distorted(model, rng, element, formulation):
    mesh = box_mesh((2, 1, 2), size=(1.0, 1.3, 0.8), element=element)
    mesh.points[:] += 0.03 * rng.standard_normal(mesh.points.shape)
    return Assembler(mesh, GelMaterial(model, GaussianNetwork(NV_VM), PHI_I), formulation)


@pytest.mark.parametrize("element,formulation", CASES)
def test_energy_method_is_the_potential_of_the_residual(model, rng, element, formulation):
    """Assembler.energy: its directional finite difference is f.v, and it equals the energy
    written independently in test_assembly (full W of Eq. 22; mixed with the projected J)."""
    asm = _distorted(model, rng, element, formulation)
    u = 0.03 * rng.standard_normal(asm.n_dof)
    s = 0.56
    assert asm.energy(u, s) == pytest.approx(_energy(asm, u, s), rel=1e-12)
    v = rng.standard_normal(asm.n_dof)
    h = 1e-5
    dE = (asm.energy(u + h * v, s) - asm.energy(u - h * v, s)) / (2 * h)
    assert dE == pytest.approx(asm.residual(u, s, tangent=False) @ v, rel=1e-6)


@pytest.mark.parametrize("element,formulation", CASES)
def test_energy_with_a_margin_is_inf_exactly_where_the_state_is_not_admissible(model, rng, element, formulation):
    """Assembler.energy(u, s, margin): the energy where :meth:`admissible` holds, inf where it does
    not (along a ray through the boundary, on both sides of the fraction-to-boundary step)."""
    asm = _distorted(model, rng, element, formulation)
    u = 0.02 * rng.standard_normal(asm.n_dof)
    du = 0.5 * rng.standard_normal(asm.n_dof)
    reach = asm.max_step(u, du, 1.0, 1e-10, cap=100.0)  # where some point reaches the boundary
    assert reach < 100.0
    seen = set()
    for x in reach * np.array([0.0, 0.5, 0.99, 1.01, 1.5, 3.0]):
        E = asm.energy(u + x * du, 0.56, margin=1e-10)
        ok = asm.admissible(u + x * du, 1e-10)
        seen.add(ok)
        if ok:
            assert E == asm.energy(u + x * du, 0.56) and np.isfinite(E)
        else:
            assert x > reach and E == np.inf
    assert seen == {True, False}


def test_first_root_of_cubics_matches_numpy_roots(rng):
    coef = rng.standard_normal((4, 400))
    coef[0] = np.abs(coef[0]) + 0.1
    cap = 2.0
    for n in range(coef.shape[1]):
        r = np.roots(coef[::-1, n])
        r = r[(np.abs(r.imag) < 1e-12) & (r.real > 0) & (r.real <= cap)].real
        want = r.min() if r.size else cap
        assert first_root(coef[:, n:n + 1], cap) == pytest.approx(want, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("element,formulation", CASES)
def test_fraction_to_boundary_step_keeps_every_point_admissible(model, rng, element, formulation):
    """max_step: along the whole segment [0, a_max] every Gauss point keeps J > phi0 (theta > phi0
    and J > 0 mixed), and at a_max the binding point has used exactly the allowed fraction."""
    asm = _distorted(model, rng, element, formulation)
    u = 0.02 * rng.standard_normal(asm.n_dof)
    du = 0.5 * rng.standard_normal(asm.n_dof)
    tau = 0.9
    a = asm.max_step(u, du, tau, cap=100.0)
    assert a < 100.0
    for x in np.linspace(0, a, 41):
        assert asm.admissible(u + x * du)
    vol0, j0 = asm.min_volume_ratio(u)
    phi0 = asm.material.phi0

    def used(x):  # the largest fraction of its slack any point has used at step x
        fr = 0.0
        for sl in asm._slices:
            J0 = _assembly.det3(asm._kinematics(u, sl)[1])
            J1 = _assembly.det3(asm._kinematics(u + x * du, sl)[1])
            if formulation == "mixed":
                fr = max(fr, float((1 - J1 / J0).max()))
                J0, J1 = asm._project(J0, sl), asm._project(J1, sl)
            fr = max(fr, float((1 - (J1 - phi0) / (J0 - phi0)).max()))
        return fr

    assert used(a) == pytest.approx(tau, abs=1e-6)
    assert used(1.01 * a) > tau


def test_energy_line_search_evaluates_each_state_once(model, monkeypatch):
    """What one Newton iteration of the energy rule assembles (hex8 through fiber, a step with
    damped iterations): one tangent per iterate, one fraction-to-boundary step per search, one
    energy per trial (the admissibility check on the energy's own kinematics: no separate pass),
    and E(q) of an iterate reached by an energy trial taken from that trial, not evaluated again.
    Residual-mode trials (energy change below round-off, near convergence) are checked for
    admissibility and evaluated by their residual, and the next search then evaluates E(q)."""
    cons, lin, newton = _direct_newton(model)
    calls, states = {}, {}
    for name in ("energy", "admissible", "max_step", "residual"):
        orig = getattr(Assembler, name)

        def spy(self, u, *a, _orig=orig, _name=name, **kw):
            key = "tangent" if _name == "residual" and kw.get("tangent", True) else _name
            calls[key] = calls.get(key, 0) + 1
            states.setdefault(key, []).append(u.tobytes())
            return _orig(self, u, *a, **kw)

        monkeypatch.setattr(Assembler, name, spy)
    searches = []  # (mode, trials) of each energy line search
    orig_search = newton._energy_line_search

    def search(*a, **kw):
        out = orig_search(*a, **kw)
        searches.append((newton._trace[0].split()[-1], out[3] + 1))
        return out

    monkeypatch.setattr(newton, "_energy_line_search", search)
    q, hist = newton.solve_at(np.zeros(cons.n_q), CHI_I + 0.5 * (CHI_F - CHI_I), check=False)
    n_it = len(hist["line_search"])
    assert n_it >= 5 and min(hist["line_search"]) < 0.2  # damped iterations with rejected trials
    modes = [m for m, _ in searches]
    assert len(searches) == n_it and modes[0] == "energy" and modes[-1] == "residual"
    trials = {m: sum(t for mm, t in searches if mm == m) for m in ("energy", "residual")}
    assert trials["energy"] > n_it  # some energy trials were rejected
    # E(q) is evaluated for the first search and after a residual-mode one, else known
    known = 1 + sum(1 for a, b in zip(modes[:-1], modes[1:]) if a == "residual")
    assert calls["energy"] == trials["energy"] + known
    assert len(set(states["energy"])) == calls["energy"]  # no state's energy twice
    assert calls["admissible"] == trials["residual"]
    assert calls["max_step"] == n_it
    # a tangent per iterate (the last one converged on its trial's residual: none there)
    assert calls["tangent"] == n_it and len(set(states["tangent"])) == n_it


def test_line_search_never_evaluates_a_state_with_J_at_or_below_phi0(model, monkeypatch):
    """The whole path as one first step between nearly touching fibers (alpha0 = 0.6, D/d = 1.05):
    no residual, tangent or energy is ever evaluated at J <= phi0 (theta <= phi0), and the Newton
    count stays bounded (measured: 114 with the energy line search, 147 without its cut-back
    rules on the residual's growth over its smallest and on stalled damped steps; 103 with the
    residual rule)."""
    bad, seen = [], [0]
    for name in ("residual", "energy"):
        orig = getattr(Assembler, name)

        def spy(self, u, s, *a, _orig=orig, **kw):
            vol, jmin = self.min_volume_ratio(u)
            seen[0] += 1
            if not (vol > self.material.phi0 and jmin > 0):
                bad.append((vol, jmin))
            return _orig(self, u, s, *a, **kw)

        monkeypatch.setattr(Assembler, name, spy)
    from gelkit_builtins.scenes.cell import CellContraction

    geo = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10, l=30, L=30, D_over_d=1.05, element="hex27"))
    sc = CellContraction(CellContraction.Params(alpha0=0.6), model=model, geometry=geo,
                         solver=HexFESolver(HexFESolver.Params(initial_substeps=1, check_stability=False)))
    sc.run(None)
    assert bad == [] and seen[0] > 10
    assert sc.result.stats["iterations"]["newton"] <= 130


def _iterations(geometry, solver):
    from gelkit_builtins.models.constant_chi import ConstantChi

    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**geometry)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    res = HexFESolver(HexFESolver.Params(check_stability=False, **solver)).solve(problem)
    return res.stats["iterations"], res.steps[-1]["A"]


def test_large_first_step_with_amg_stays_within_its_iteration_budget():
    """The whole path as one step with AMG-CG on the through fiber (indefinite tangent at the
    start): cut back once, then converged in a bounded number of Newton and Krylov iterations
    (bench/bench_stepping.py, solved as its z-invariant problem: residual rule 14 Newton / 29 cuts /
    15 Krylov, energy rule 15 / 10 / 16; 900 Krylov on the 3-D problem while GMRES solves did not
    rate the kept AMG hierarchy); the
    answer is the one of the default stepping with the direct solver."""
    geo = dict(d=10, l=30, L=30, D_over_d=3, element="hex27")
    it, A = _iterations(geo, {"linear": "amg", "initial_substeps": 1})
    _, A_ref = _iterations(geo, {"linear": "direct"})
    assert it["cutbacks"] <= 2 and it["newton"] <= 24 and it["line_search_cuts"] <= 12
    assert it["krylov"] <= 600
    assert A == pytest.approx(A_ref, abs=1e-8)


def test_thin_end_gap_converges_within_its_iteration_budget():
    """Capped fiber with a thin end gap (L/l = 1.02, D/d = 5; hex8 Q1/P0 level 0, l = 30 nm, the
    coarse variant of bench/bench_stepping.py), to the answer of the residual rule. By default a
    secant predictor that would leave the fraction-to-boundary set is dropped (the step starts
    from the last converged state; measured: 9 steps, 58 Newton iterations, 3 line-search cuts,
    1 cut-back, against the residual rule's 9, 57, 14, 1). Shortened to the fraction-to-boundary
    length instead (``shorten_predictor``, the earlier default), it saves iterations on this hex8
    cell (measured: 6 steps, 43 iterations, 2 cuts, 0 cut-backs; 49 iterations when Armijo alone
    accepts a trial near the admissibility boundary whose residual rises,
    ``boundary_residual_growth = inf``), while on the hex27 Q2/P1 thin gaps it collapses single
    Gauss points and costs more than it saves (bench/bench_stepping.py)."""
    geo = dict(d=10, l=30, L_over_l=1.02, D_over_d=5, element="hex8")
    it, A = _iterations(geo, {"formulation": "mixed", "tol": 1e-8})
    assert it["newton"] <= 62 and it["line_search_cuts"] <= 5 and it["cutbacks"] <= 1
    it_s, A_s = _iterations(geo, {"formulation": "mixed", "tol": 1e-8, "shorten_predictor": True})
    assert it_s["newton"] <= 46 and it_s["line_search_cuts"] <= 5 and it_s["cutbacks"] <= 1
    _, A_res = _iterations(geo, {"formulation": "mixed", "tol": 1e-8, "line_search": "residual"})
    assert A == pytest.approx(A_res, abs=1e-9) and A_s == pytest.approx(A_res, abs=1e-9)


def test_energy_rule_drops_a_secant_predictor_that_leaves_the_fraction_to_boundary_set(model):
    """The next step's start (Newton._predictor): the secant where all of it keeps every Gauss
    point within the fraction-to-boundary limit; else, with the energy rule, the last converged
    state itself (not the secant shortened to that limit, which puts a Gauss point at 1 % of its
    distance to the boundary: ``shorten_predictor``); with the residual rule the secant where it
    is admissible."""
    cons, lin, newton = _direct_newton(model)
    asm = newton.asm
    q = np.zeros(cons.n_q)
    v = np.random.default_rng(0).standard_normal(cons.n_q)  # distorts some element to collapse
    reach = asm.max_step(cons.expand(q), cons.T @ v, 1.0, cap=1e6)  # where it first hits the boundary
    assert 0 < reach < 1e6
    far, near = -2.0 * reach * v, -0.2 * reach * v  # q_prev: the secant q - q_prev goes 2x / 0.2x as far
    assert newton._predictor(q, far, 1.0) is q
    qn = newton._predictor(q, near, 1.0)
    assert np.allclose(qn, q - near)
    newton.opt.shorten_predictor = True
    qs = newton._predictor(q, far, 1.0)
    a = asm.max_step(cons.expand(q), cons.T @ (q - far), newton.opt.boundary_fraction, newton.opt.admissible_margin)
    assert np.allclose(qs, q + a * (q - far)) and 0.4 < a < 0.5 and asm.admissible(cons.expand(qs))
    newton.opt.shorten_predictor = False
    newton.opt.line_search = "residual"
    assert newton._predictor(q, far, 1.0) is q  # inadmissible
    assert np.allclose(newton._predictor(q, -0.9 * reach * v, 1.0), 0.9 * reach * v)


@pytest.mark.slow
def test_thin_end_gap_hex27_is_not_held_at_the_admissibility_boundary():
    """The thin end gap on hex27 Q2/P1 (l = 30 nm, level 0, direct solver; about 45 s CPU, both rules):
    Armijo alone accepted trials at 99 % of a Gauss point's distance to J = phi0 whose residual
    rose 3-60-fold, and the residual-growth cap then cut the step back (measured: 46 steps, 297
    Newton iterations, 22 cut-backs). With such a trial also required not to raise the residual
    (backing off to the residual rule's power-of-2 step): 18 steps, 155 iterations, 4 cut-backs;
    with the secant predictor dropped rather than shortened where it would take a Gauss point past
    the fraction-to-boundary limit: 14 steps, 121 iterations, 30 cuts, 3 cut-backs (residual rule:
    15, 130, 91 cuts, 4); the answer is the residual rule's."""
    geo = dict(d=10, l=30, L_over_l=1.02, D_over_d=5, element="hex27")
    it, A = _iterations(geo, {"formulation": "mixed", "tol": 1e-8})
    assert it["cutbacks"] <= 4 and it["newton"] <= 135
    _, A_res = _iterations(geo, {"formulation": "mixed", "tol": 1e-8, "line_search": "residual"})
    assert A == pytest.approx(A_res, abs=1e-8)


class _CountedKrylov:
    """Wraps a real linear solver as an iterative one that reports ``per_solve`` Krylov
    iterations for each solve."""

    def __init__(self, inner, per_solve):
        self.inner, self.per_solve = inner, per_solve

    def new_step(self):
        self.inner.new_step()

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        x, info = self.inner.solve(K, cons, rhs, rtol=rtol)
        return x, {**info, "method": "amg-cg", "iterations": self.per_solve}


def test_a_step_that_converges_on_the_iteration_that_crosses_the_krylov_cap_is_kept(model):
    """max_step_krylov cuts back a step that is still iterating, not one whose last iteration
    converged (thin end gap, full-size AMG cell: a converged step was thrown away for 2167 Krylov
    iterations against the cap of 2000, and halved); one iteration earlier the cap still cuts."""
    from gelkit_builtins.fe.newton import StepFailure

    cons, lin, newton = _direct_newton(model)
    newton.lin = _CountedKrylov(lin, per_solve=10)
    s = CHI_I + 0.004
    _, hist = newton.solve_at(np.zeros(cons.n_q), s, check=False)
    n = len(hist["krylov"])  # solves to convergence, the last one converging
    assert n >= 3 and hist["residual"][-1] < newton.opt.tol
    newton.opt.max_step_krylov = 10 * n - 1  # crossed by the converging solve
    q, hist2 = newton.solve_at(np.zeros(cons.n_q), s, check=False)
    assert hist2["residual"][-1] < newton.opt.tol and len(hist2["krylov"]) == n
    newton.opt.max_step_krylov = 10 * (n - 1) - 1  # crossed one iteration before convergence
    with pytest.raises(StepFailure, match="Krylov iterations"):
        newton.solve_at(np.zeros(cons.n_q), s, check=False)
