"""Stability of converged states: the verdict of every step (inertia / LOBPCG) against dense
eigenvalues of the reduced tangent, and the three ``on_unstable`` modes on a path that loses it."""

import math
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from gelkit.errors import ConvergenceError
from gelkit.interfaces import CellProblem
from gelkit_builtins.fe import stability as st
from gelkit_builtins.fe.newton import StabilityWarning
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.cell import CellContraction

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")

THROUGH = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex27", level=0)


def dense_reduced(K, cons):
    """T^T K T as a dense array, built without the stability module (independent reference)."""
    T = cons.T.toarray()
    return T.T @ K.toarray() @ T


def jacobi_eigenvalues(A):
    d = 1 / np.sqrt(np.abs(np.diag(A)))
    return np.linalg.eigvalsh(d[:, None] * A * d[None, :])


def cell_scene(geometry=THROUGH, scene=None, solver=None):
    """The cell as a full 3-D problem (``reduction = "none"``): the checks below are of the 3-D
    tangent; the z-invariant reduction's are in test_zinvariant.py."""
    geo = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**geometry))
    return CellContraction(CellContraction.Params(**(scene or {})), model=ConstantChi(), geometry=geo,
                           solver=HexFESolver(HexFESolver.Params(**{"reduction": "none", **(solver or {})})))


def tangent_at(problem, s, solver=None):
    """(K, constraints) at the equilibrium reached from the initial state at stimulus s."""
    _, cons, _, newton, _ = HexFESolver(HexFESolver.Params(**(solver or {}))).build(problem)
    newton.opt.stability = "off"
    q, _ = newton.solve_at(np.zeros(cons.n_q), problem.stimulus_path[0])
    for t in np.linspace(0, 1, 9)[1:]:
        q, _ = newton.solve_at(q, problem.stimulus_path[0] + t * (s - problem.stimulus_path[0]))
    _, _, K = newton.residual_q(q, s)
    return K, cons


@pytest.mark.parametrize("dense_max", [0, 10_000], ids=["lanczos", "dense"])
@pytest.mark.parametrize("shift", [0.0, 0.02])
def test_inertia_counts_the_negative_eigenvalues_of_the_reduced_tangent(model, monkeypatch, shift, dense_max):
    """Sylvester/Haynsworth inertia (symmetric LDL^T of K_uu plus the macroscopic Schur block)
    equals the count of a dense eigensolver, also for a tangent shifted to be indefinite; the
    smallest eigenvalue of the Jacobi-scaled tangent and its mode agree too (shift-invert
    Lanczos with the factors, or a dense solve on small cells)."""
    monkeypatch.setattr(st, "DENSE_MAX", dense_max)
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**{**THROUGH, "element": "hex8"})).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    K, cons = tangent_at(problem, CHI_F)
    K = K - shift * abs(K).max() * sp.identity(K.shape[0], format="csr")
    lam = jacobi_eigenvalues(dense_reduced(K, cons))
    v = st.inertia_check(K, cons)
    assert v.negative == int((lam <= 0).sum())
    assert v.status == (st.UNSTABLE if shift else st.STABLE)
    assert shift == 0 or v.negative >= 1
    assert v.min_eigenvalue == pytest.approx(lam[0], rel=1e-5, abs=1e-12)
    A = dense_reduced(K, cons)
    rq = v.mode @ A @ v.mode / (v.mode @ (np.abs(np.diag(A)) * v.mode))  # Rayleigh quotient
    assert rq == pytest.approx(lam[0], rel=1e-5, abs=1e-12)


def test_lobpcg_with_the_amg_preconditioner_agrees_with_the_inertia(model):
    """Above the direct-solver size the verdict comes from LOBPCG preconditioned with the AMG
    hierarchy: on a cell small enough for both, the same verdict and smallest eigenvalue."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**{**THROUGH, "element": "hex8", "level": 1})).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    _, cons, lin, newton, _ = HexFESolver(HexFESolver.Params(linear="amg")).build(problem)
    K, cons = tangent_at(problem, CHI_F, {"linear": "amg"})
    exact = st.inertia_check(K, cons)
    est = st.lobpcg_check(K, cons, precond=newton._preconditioner(K))
    assert exact.status == est.status == st.STABLE
    assert est.min_eigenvalue == pytest.approx(exact.min_eigenvalue, rel=1e-3)
    shifted = K - 0.02 * abs(K).max() * sp.identity(K.shape[0], format="csr")
    assert st.lobpcg_check(shifted, cons, precond=None).status == st.UNSTABLE


def test_a_stable_state_passes_every_step():
    """The paper's through-fiber cell (D/d = 3, Nv/Vm = 1e-4, hex27 level 0): every step is
    checked and stable, with a positive smallest eigenvalue; nothing is reported lost."""
    sc = cell_scene()
    with warnings.catch_warnings():
        warnings.simplefilter("error", StabilityWarning)
        out = sc.run(None)
    steps = sc.result.steps
    assert all(r["stability"] == "stable" and r["min_eigenvalue"] > 0 for r in steps)
    stab = out["stability"]
    assert stab["steps"] == {"stable": len(steps), "unstable": 0, "not checked": 0}
    assert stab["lost"] is None and out["headline"]["stability"].startswith("stable at all")
    assert out["stability_verdict"] == "stable" and out["unstable_steps"] == 0


def test_not_checked_where_the_check_is_switched_off():
    """check_stability = false: every row says "not checked" without an eigenvalue, and the
    summary counts no stable or unstable step (no claim about a check that was not made)."""
    sc = cell_scene(scene={"nv_vm": 1e-6}, solver={"check_stability": False})
    out = sc.run(None)
    assert all(r["stability"] == "not checked" and math.isnan(r["min_eigenvalue"]) for r in sc.result.steps)
    stab = sc.result.stats["stability"]
    assert stab["steps"]["stable"] == stab["steps"]["unstable"] == 0 and stab["lost"] is None
    assert "unstable" not in sc.result.stats["iterations"]
    assert out["headline"]["stability"] == "not checked" and out["stability_verdict"] == "not checked"


def _dense_min_eigenvalues(*stimuli):
    """Smallest Jacobi-scaled eigenvalue of the Nv/Vm = 1e-6 through-fiber tangent at each
    stimulus (ascending), from a dense eigensolver (independent of the stability module)."""
    problem = cell_scene(scene={"nv_vm": 1e-6}).problem()
    _, cons, _, newton, _ = HexFESolver(HexFESolver.Params(reduction="none")).build(problem)
    newton.opt.stability = "off"
    s0 = problem.stimulus_path[0]
    q, _ = newton.solve_at(np.zeros(cons.n_q), s0)
    out = []
    for s in stimuli:
        for t in np.linspace(0, 1, 7)[1:]:
            q, _ = newton.solve_at(q, s0 + t * (s - s0))
        s0 = s
        _, _, K = newton.residual_q(q, s)
        out.append(jacobi_eigenvalues(dense_reduced(K, cons))[0])
    return out


@pytest.fixture(scope="module")
def onset():
    """The Nv/Vm = 1e-6 path in "warn" mode (hex27 level 0); ``sc.bisection_starts`` holds
    (Newton object, stimulus, relative residual of the starting state) of every Newton solve
    of the onset bisections (the run's and its error-estimate companion's)."""
    from gelkit_builtins.fe import newton as nw

    real_bisect, real_solve_at = nw.Newton._bisect_onset, nw.Newton.solve_at
    inside, starts = [], []

    def bisect(self, *a, **kw):
        inside.append(True)
        try:
            return real_bisect(self, *a, **kw)
        finally:
            inside.pop()

    def solve_at(self, q0, s, *a, **kw):
        if inside:
            _, R, _ = self.residual_q(q0, s, tangent=False)
            starts.append((id(self), s, float(np.linalg.norm(R) / self.scale)))
        return real_solve_at(self, q0, s, *a, **kw)

    sc = cell_scene(scene={"nv_vm": 1e-6})
    nw.Newton._bisect_onset, nw.Newton.solve_at = bisect, solve_at
    try:
        with pytest.warns(StabilityWarning, match=r"loses stability between chi = 0\.559"):
            sc.run(None)
    finally:
        nw.Newton._bisect_onset, nw.Newton.solve_at = real_bisect, real_solve_at
    sc.bisection_starts = starts
    return sc


def test_warn_marks_the_steps_past_the_onset_and_names_the_stimulus(onset):
    lost = onset.result.stats["stability"]["lost"]
    s_lo, s_hi = lost["stimulus_stable"], lost["stimulus_unstable"]
    assert 0 < s_hi - s_lo < 2e-4
    lam_lo, lam_hi = _dense_min_eigenvalues(s_lo, s_hi)
    assert lam_lo > 0 > lam_hi  # the bracket is right
    verdicts = [(r["stimulus"], r["stability"]) for r in onset.result.steps]
    assert all((v == "unstable") == (s >= s_hi) for s, v in verdicts)
    assert verdicts[-1][0] == onset.stimulus_path()[1]  # the run went on to the end


def test_stop_fails_at_the_onset_keeping_the_stable_steps(onset):
    sc = cell_scene(scene={"nv_vm": 1e-6}, solver={"on_unstable": "stop"})
    with pytest.raises(ConvergenceError, match="loses stability") as ei:
        sc.run(None)
    err, ref = ei.value, onset.result.stats["stability"]["lost"]
    steps = err.history["steps"]
    assert steps and all(r["stability"] == "stable" for r in steps)
    assert err.history["stability_lost"]["stimulus_unstable"] == pytest.approx(ref["stimulus_unstable"], abs=1e-9)
    assert steps[-1]["stimulus"] < ref["stimulus_unstable"]


def test_a_step_that_fails_on_the_unstable_branch_says_so_and_what_to_do(onset, monkeypatch):
    """In "warn" mode a step that fails after the onset (here forced: every Newton solve past it
    fails) names the branch, where it turned unstable, and the other two modes; before the onset
    (or in "stop"/"perturb") the message has no such hint."""
    from gelkit_builtins.fe import newton as nw

    real = nw.Newton._newton

    def fail_past_the_onset(self, q0, s, grown=False, descent=False):
        if self.stability_lost is not None:
            raise nw.StepFailure("forced failure", {"residual": [1.0]})
        return real(self, q0, s, grown, descent)

    monkeypatch.setattr(nw.Newton, "_newton", fail_past_the_onset)
    sc = cell_scene(scene={"nv_vm": 1e-6})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", StabilityWarning)
        with pytest.raises(ConvergenceError, match="forced failure") as ei:
            sc.run(None)
    msg = str(ei.value)
    s_hi = onset.result.stats["stability"]["lost"]["stimulus_unstable"]
    assert "unstable branch since chi = " in msg and f"{s_hi:.8g}" in msg
    assert "on_unstable = 'perturb'" in msg and "'stop'" in msg
    bare = nw.Newton.__new__(nw.Newton)  # the hint alone: none before the onset or off "warn"
    bare.opt, bare.stimulus_name, bare.stability_lost = nw.NewtonOptions(), "chi", None
    assert bare._unstable_branch_hint() == ""
    bare.stability_lost = {"stimulus_unstable": s_hi}
    assert "turning point" in bare._unstable_branch_hint()
    bare.opt.on_unstable = "perturb"
    assert bare._unstable_branch_hint() == ""


def test_perturb_reports_both_energies_at_the_onset(onset):
    sc = cell_scene(scene={"nv_vm": 1e-6}, solver={"on_unstable": "perturb"})
    with pytest.warns(StabilityWarning, match="lower-energy branch") as caught:
        out = sc.run(None)
    assert any("perturb\" follows is mesh-dependent: the onset moves" in str(w.message) for w in caught)
    stab = sc.result.stats["stability"]
    assert stab["lost"]["stimulus_unstable"] == pytest.approx(onset.result.stats["stability"]["lost"]["stimulus_unstable"], abs=1e-9)
    rep = stab["perturbed"][0]
    assert rep["stimulus"] >= stab["lost"]["stimulus_unstable"]
    assert math.isfinite(rep["energy_unstable"]) and rep["branches"]
    for b in rep["branches"]:
        if b["converged"] and b["stability"] == "stable":
            assert b["energy"] < rep["energy_unstable"]  # a stable branch lies below the saddle
    # mesh dependence, decided by computation: the gel is convex and elliptic at every Gauss point
    # of the perturbed states (no material instability), but the onset moves with the companion
    # mesh of the error estimate (refine 2) by far more than the run's estimated errors
    for r in stab["perturbed"]:
        assert r["material"]["nonconvex_points"] == 0 and r["material"]["min_d2W_dJ2"] > 0
        assert r["material"]["nonelliptic_points"] == 0
    md = stab["mesh_dependence"]
    assert md["verdict"] == "mesh-dependent", md
    onset_text = f"the onset moves from {stab['lost']['stimulus_unstable']:.6g} (refine 1)"
    assert any(onset_text in t and "companion refine 2" in t for t in md["reasons"]), md
    assert any("convex in J" in t for t in md["evidence"])
    assert sc.estimate.companions and out["headline"]["lower-energy branch"] == md["message"]


def test_an_estimate_across_meshes_that_disagree_on_stability_says_so(onset):
    """Where the run loses stability and a companion of its error estimate stays stable (or the
    other way round) the meshes may end on different branches: the estimate's note says so.
    Where both lose it (the Nv/Vm = 1e-6 path and its refine-2 companion) there is no note."""
    from gelkit_builtins.scenes.cell import branch_mismatch

    lost = {"steps": {"stable": 5, "unstable": 3}, "lost": {"stimulus_unstable": 0.5872}}
    stable = {"steps": {"stable": 8, "unstable": 0}, "lost": None}
    unchecked = {"steps": {"stable": 0, "unstable": 0}, "lost": None}
    note = branch_mismatch(lost, {1: stable}, 2)
    assert "refine 2 loses stability at 0.5872 while its companion refine 1 stays stable" in note
    assert "different branches" in note
    assert "companion refine 3 loses stability at 0.5872 while refine 2 stays stable" in branch_mismatch(
        stable, {3: lost}, 2)
    assert branch_mismatch(lost, {1: lost}, 2) == branch_mismatch(stable, {1: stable}, 2) == ""
    assert branch_mismatch(unchecked, {1: lost}, 2) == branch_mismatch(lost, {1: unchecked}, 2) == ""
    assert onset.companion_stability and all(c.get("lost") for c in onset.companion_stability.values())
    assert "different branches" not in onset.estimate.note


def test_the_mesh_dependence_advice_follows_its_reasons():
    """Past the spinodal the advice is that no mesh converges the pattern (not a finer mesh or
    another element); an onset of the mesh alone asks for a finer mesh, and for the mixed
    element only where the run used the full one."""
    from gelkit_builtins.scenes.cell import branch_mesh_dependence

    def material(nonconvex):
        return {"gauss_points": 100, "nonconvex_points": nonconvex, "nonelliptic_points": 0,
                "min_d2W_dJ2": -1e-3 if nonconvex else 1e-3, "max_d2W_dJ2": 1.0}

    stab = {"lost": {"stimulus_unstable": 0.56}, "perturbed": [{"material": material(0)}]}
    companions = {3: {"steps": {"stable": 10, "unstable": 0}, "lost": None}}  # finer, stable
    full = branch_mesh_dependence(stab, companions, 2, 1e-4, "full")
    mixed = branch_mesh_dependence(stab, companions, 2, 1e-4, "mixed")
    assert full["verdict"] == mixed["verdict"] == "mesh-dependent"
    assert full["message"].endswith('Refine the mesh or use formulation = "mixed"')
    assert mixed["message"].endswith("Refine the mesh") and "formulation" not in mixed["message"]
    stab["perturbed"] = [{"material": material(7)}]
    spin = branch_mesh_dependence(stab, companions, 2, 1e-4, "mixed")
    assert "the spinodal" in spin["message"] and "refining does not converge the pattern" in spin["message"]
    assert "Refine the mesh" not in spin["message"]


def test_a_coarser_companion_that_stays_stable_does_not_decide_mesh_dependence():
    """A coarser mesh can miss an unstable mode it cannot resolve (the thin end gap: refine 1
    stays stable while refine 2, 3 and n_arc = 2 all lose stability, the finer the earlier), so a
    stable coarser companion is evidence, not a reason; a stable finer one is a reason."""
    from gelkit_builtins.scenes.cell import branch_mesh_dependence

    mat = {"gauss_points": 100, "nonconvex_points": 0, "nonelliptic_points": 0,
           "min_d2W_dJ2": 1e-3, "max_d2W_dJ2": 1.0}
    stab = {"lost": {"stimulus_unstable": 0.5658}, "perturbed": [{"material": mat}]}
    stable = {"steps": {"stable": 12, "unstable": 0}, "lost": None}
    coarse = branch_mesh_dependence(stab, {1: stable}, 2, 1e-4, "mixed")
    assert coarse["verdict"] == "undecided" and not coarse["reasons"], coarse
    assert any("a coarser mesh may not resolve the unstable mode" in t for t in coarse["evidence"])
    fine = branch_mesh_dependence(stab, {3: stable}, 2, 1e-4, "mixed")
    assert fine["verdict"] == "mesh-dependent" and "refine 3 stays stable" in fine["reasons"][0]


def test_material_convexity_is_the_homogeneous_d2W_dJ2():
    """At a uniform isotropic state J = lam^3 the Gauss-point check equals the closed form of the
    homogeneous theory for constant chi, d2W/dJ2 = phi^2/J (1/(1 - phi) - 2 chi) + Nv/Vm phi0/(2 J^2)
    (phi = phi0/J); past the spinodal every point is non-convex, and the acoustic tensor's
    smallest eigenvalue, 2 c1 + J^2 d2W/dJ2 |F^-1|^2 = 2 c1 + J^(4/3) d2W/dJ2, is negative exactly
    where that closed form is."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**{**THROUGH, "element": "hex8"})).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    # the 3-D assembler: an isotropic stretch of the cell (u_z = (lam - 1) z against a fiber
    # holding the length) is not a field of the z-invariant reduction
    asm = HexFESolver(HexFESolver.Params(reduction="none")).build(problem)[0]
    phi0, c1 = PHI_I, NV_VM * PHI_I ** (1 / 3) / 2   # 2 c1 = the gel's shear modulus (Eq. 2)
    for lam, chi in [(0.9, CHI_F), (0.8, 0.45), (0.95, 0.7), (0.8, 0.9)]:
        J = lam**3
        u = ((lam - 1.0) * mesh.points).ravel()
        phi = phi0 / J
        d2 = phi**2 / J * (1 / (1 - phi) - 2 * chi) + NV_VM * phi0 / (2 * J**2)
        got = st.material_convexity(asm, u, chi)
        assert got["min_d2W_dJ2"] == pytest.approx(d2, rel=1e-9) and got["max_d2W_dJ2"] == pytest.approx(d2, rel=1e-9)
        assert got["nonconvex_points"] == (got["gauss_points"] if d2 < 0 else 0)
        q = 1 + J ** (4 / 3) * min(d2, 0.0) / (2 * c1)
        assert got["min_acoustic_ratio"] == pytest.approx(q, rel=1e-9, abs=1e-12)
        assert got["nonelliptic_points"] == (got["gauss_points"] if q <= 0 else 0)


def test_material_convexity_of_the_mixed_element_reads_the_mixing_at_theta():
    """The mixed element's energy has the mixing part at theta = Pi J (the projected volume
    ratio) and the network at the Gauss-point J, so its d2W/dJ2 is Nv/Vm phi0/(2 J^2) +
    phi_t^2/theta (1/(1 - phi_t) - 2 chi) with phi_t = phi0/theta. At a non-affine state, where
    J and theta differ, the check gives that; the Gauss-point formula (the full element's) gives
    other numbers there."""
    from gelkit_builtins.fe.material import det3

    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    asm = HexFESolver(HexFESolver.Params(reduction="none", formulation="mixed")).build(problem)[0]
    assert asm.formulation == "mixed"
    h = np.ptp(mesh.points, axis=0).max() / 20   # about a node spacing
    u = (-0.1 * mesh.points + 0.05 * h * np.random.default_rng(1).standard_normal(mesh.points.shape)).ravel()
    chi = 0.56
    J, theta = [], []
    for sl in asm._slices:
        J_qc = det3(asm._kinematics(u, sl)[1])
        J.append(J_qc.ravel())
        theta.append(asm._project(J_qc, sl).ravel())
    J, theta = np.concatenate(J), np.concatenate(theta)
    assert np.abs(J - theta).max() > 1e-2 * J.mean() and J.min() > 0 and theta.min() > PHI_I  # not affine
    phi_t, phi = PHI_I / theta, PHI_I / J
    net = NV_VM * PHI_I / (2 * J**2)
    d2 = net + phi_t**2 / theta * (1 / (1 - phi_t) - 2 * chi)
    got = st.material_convexity(asm, u, chi)
    assert got["gauss_points"] == J.size
    assert got["min_d2W_dJ2"] == pytest.approx(d2.min(), rel=1e-9)
    assert got["max_d2W_dJ2"] == pytest.approx(d2.max(), rel=1e-9)
    assert got["nonconvex_points"] == int((d2 < 0).sum())
    pointwise = net + phi**2 / J * (1 / (1 - phi) - 2 * chi)
    assert abs(pointwise.min() - d2.min()) > 1e-6 * abs(d2.min())


def test_the_check_reuses_newtons_tangent_and_agrees_with_a_fresh_one():
    """Along a stable path the check assembles no tangent of its own (the run assembles as many
    as with the check off) and reuses Newton's factorisation where the direct solver made one;
    each verdict and smallest eigenvalue equal those of a tangent freshly assembled and
    factorised at the converged state (the reused one may be the last iterate's)."""
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**THROUGH)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    off = HexFESolver(HexFESolver.Params(linear="direct", check_stability=False)).solve(problem)
    _, cons, _, newton, _ = HexFESolver(HexFESolver.Params(linear="direct")).build(problem)
    checks = []

    def record(t, s, q, u, hist, dt):
        checks.append((s, q.copy(), hist["stability"]))
        return {"t": t}

    newton.run(lambda t: CHI_I + t * (CHI_F - CHI_I), record=record)
    assert newton.stability_cost["tangents_assembled"] == 0
    assert newton.stability_cost["tangents_reused"] == len(checks) == len(off.steps)
    assert newton.stability_cost["factorisations_reused"] >= 1
    for s, q, v in checks:
        _, _, K = newton.residual_q(q, s)
        fresh = st.inertia_check(K, cons)
        assert v.status == fresh.status == "stable" and v.negative == fresh.negative == 0
        assert v.min_eigenvalue == pytest.approx(fresh.min_eigenvalue, rel=1e-4)
    assert sum(c[2].tangent.startswith("last Newton iterate") for c in checks) >= 1


def test_the_known_unstable_path_is_stable_with_the_mixed_element():
    """Evidence that the Nv/Vm = 1e-6 instability of the fully integrated hex27 through-fiber
    cell is an element artefact, not physics: the same cell and path on the locking-free
    Q2/P1 element (same mesh) is stable at every step, including those past the onset that
    full integration flags, and ends at the same alpha_perp as the full element's unstable
    branch to 1e-4 (README, "What the known unstable states are"). With on_unstable = "perturb"
    the stable path reports no branch."""
    sc = cell_scene(scene={"nv_vm": 1e-6}, solver={"formulation": "mixed", "on_unstable": "perturb"})
    with warnings.catch_warnings():
        warnings.simplefilter("error", StabilityWarning)
        out = sc.run(None)
    assert all(r["stability"] == "stable" and r["min_eigenvalue"] > 0 for r in sc.result.steps)
    # "perturb" on this stable path: nothing to follow, no branch verdict (and no warning)
    stab = sc.result.stats["stability"]
    assert "perturbed" not in stab and "mesh_dependence" not in stab
    assert "lower-energy branch" not in out["headline"]
    assert sc.result.steps[-1]["stimulus"] > 0.5605  # past the full element's onset (chi ~ 0.5599)
    full = cell_scene(scene={"nv_vm": 1e-6}, solver={"check_stability": False}).run(None)
    assert out["alpha_perp"] == pytest.approx(full["alpha_perp"], abs=1e-4)


def test_an_onset_narrower_than_eight_digits_is_written_with_the_digits_that_tell_its_ends_apart():
    """The warning names the bracket of the onset; a bisection can narrow it below what 8
    significant digits show (0.59384935 .. 0.59384935), so the ends get the digits they need."""
    from gelkit_builtins.fe.newton import distinct_digits

    assert distinct_digits(0.56093912, 0.56098654) == ("0.56093912", "0.56098654")
    lo, hi = distinct_digits(0.593849351, 0.593849354)
    assert lo != hi and float(lo) < float(hi) and lo == "0.593849351"
    assert distinct_digits(1.0, 1.0) == ("1", "1")  # equal ends stay as they are


def test_the_onset_bisection_starts_each_midpoint_on_the_chord_of_its_bracket(onset):
    """Each bisection's Newton starts halfway along the chord between the bracket's two
    equilibria: its distance to the midpoint's equilibrium is of the path's curvature times the
    bracket's width squared, so the starting residual falls about 4-fold per halving (from the
    stable end it fell 2-fold, its distance being of the width). Where Newton fails from the
    chord (the companion's fifth midpoint, next to the onset) it starts again from the stable
    end: every path still gets all its bisections, and the run's bracket is the one the dense
    eigenvalues confirm (test_warn_marks_the_steps_past_the_onset_and_names_the_stimulus)."""
    from gelkit_builtins.fe.newton import NewtonOptions

    by_newton: dict[int, list] = {}
    for who, s, r in onset.bisection_starts:
        by_newton.setdefault(who, []).append((s, r))
    assert len(by_newton) == 2  # the run and its companion
    n = NewtonOptions().onset_bisections
    for solves in by_newton.values():
        assert len({s for s, _r in solves}) == n
    run = list(by_newton.values())[0]
    assert len(run) == n
    ratios = np.array([r for _s, r in run[1:]]) / np.array([r for _s, r in run[:-1]])
    assert np.all(ratios < 0.35), ratios


def test_the_lanczos_eigen_solve_started_from_the_previous_mode_agrees_in_fewer_solves(model, monkeypatch):
    """The check of a step starts its shift-invert Lanczos from the previous step's mode with a
    smaller Krylov space (``WARM_NCV``): the same inertia and, to the solve's tolerance, the same
    smallest eigenvalue as a dense eigensolver, with fewer solves with the factors than from the
    constant vector."""
    monkeypatch.setattr(st, "DENSE_MAX", 0)
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**{**THROUGH, "element": "hex8"})).build()
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    K_prev, cons = tangent_at(problem, CHI_F - 0.02 * (CHI_F - CHI_I))
    K, _ = tangent_at(problem, CHI_F)
    solves = []
    real = st.spla.eigsh

    def counting(A, *a, OPinv=None, **kw):
        n = [0]

        def matvec(b):
            n[0] += 1
            return OPinv.matvec(b)

        out = real(A, *a, OPinv=st.spla.LinearOperator(OPinv.shape, matvec=matvec, dtype=float), **kw)
        solves.append(n[0])
        return out

    monkeypatch.setattr(st.spla, "eigsh", counting)
    mode = st.inertia_check(K_prev, cons).mode
    cold = st.inertia_check(K, cons)
    warm = st.inertia_check(K, cons, x0=mode)
    lam = jacobi_eigenvalues(dense_reduced(K, cons))
    assert warm.negative == cold.negative == int((lam <= 0).sum()) == 0
    assert warm.min_eigenvalue == pytest.approx(lam[0], rel=1e-6)
    assert solves[2] < solves[1], solves
