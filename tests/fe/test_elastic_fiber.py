"""An elastic fiber bonded to the gel (stiffness contrast c = mu_f / mu_gel from 1 to 1e6).

Checked against what holds independently of the solver: a patch test (a homogeneous
deformation of a bonded two-material mesh whose materials are the same neo-Hookean solid),
the through-fiber cell's invariance along the fiber (uniform axial stretch in gel and fiber,
zero total axial force), the rigid-fiber limit (the difference falling like 1/c), monotonicity
in c, mesh convergence at the element order, and bounded Newton and CG iteration counts.
"""

from functools import lru_cache

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.bonded import BondedAssembler, SolidAssembler, cells_of
from gelkit_builtins.lagrange import element_for
from gelkit_builtins.fe.fiber_material import NeoHookean, jacobian_minus_one
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.geometry.fiber_cell import FiberCell, Params
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.richardson import richardson

from ..conftest import assert_stress_and_tangent_are_derivatives
from .conftest import CHI_F, CHI_I, NV_VM, PHI_I

THROUGH = dict(l=30.0, L=30.0, D_over_d=3.0)                 # Fig. 5 at D/d = 3
CAPPED = dict(l_over_d=4.0, L_over_l=1.5, D_over_d=3.0)      # a short capped fiber, coarse
CELLS = {"through": (THROUGH, "hex27"), "capped": (CAPPED, "hex8")}
MU_GEL = NV_VM * PHI_I ** (1 / 3)


def neo_hookean(c, nu=0.3):
    return {"kind": "neo-hookean", "contrast": float(c), "nu": nu}


def mesh_of(geometry, element, fiber, **kw):
    return FiberCell(Params(d=10.0, element=element, fiber=fiber, **geometry, **kw)).build()


def solve(mesh, **solver):
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F))
    return HexFESolver(HexFESolver.Params(**{"linear": "direct", **solver})).solve(problem)


@lru_cache(maxsize=None)
def final(cell: str, c: float | None, linear: str = "direct", level: int = 0):
    """(alpha_perp, alpha_par, A) and the step records of a cell at contrast c (None: rigid)."""
    geometry, element = CELLS[cell]
    res = solve(mesh_of(geometry, element, "rigid" if c is None else neo_hookean(c), level=level),
                linear=linear)
    last = res.steps[-1]
    return np.array([last["alpha_perp"], last["alpha_par"], last["A"]]), res.steps, res.stats


# ---------------------------------------------------------------- the bonded assembly

class NeoHookeanGel:
    """The neo-Hookean solid written in the gel material's split (2 c1 = mu,
    p = (lambda ln J - mu)/J), so that it runs through the gel's own fast assembler."""

    def __init__(self, mu, nu):
        self.mu, self.lam, self.phi0, self.mixing = mu, 2 * mu * nu / (1 - 2 * nu), 1e-9, None

    shear_modulus = property(lambda self: self.mu)

    def c1(self, I1, J):
        return 0.5 * self.mu * np.ones_like(J)

    def network_pressure(self, I1, J):
        lnJ = np.log(J)
        return (self.lam * lnJ - self.mu) / J, (self.lam + self.mu - self.lam * lnJ) / J**2

    def mixing_pressure(self, J, s):
        return np.zeros_like(J), np.zeros_like(J)

    def pressure_terms(self, I1, J, s):
        return self.network_pressure(I1, J)


def _patch(mesh, contrast, formulation, G):
    """Bonded assembler with the same neo-Hookean law on both sides (fiber: contrast times
    stiffer), the affine field u = G X and the boundary DOFs of the eighth's six planes."""
    asm = BondedAssembler(mesh, NeoHookeanGel(MU_GEL, 0.3), NeoHookean(NeoHookean.Params(contrast=contrast)),
                          formulation)
    u = (mesh.points @ G.T).ravel()
    boundary = np.unique(np.concatenate([mesh.point_sets[n] for n in
                                         ("sym_x", "sym_y", "sym_z", "face_x", "face_y", "face_z")]))
    fixed = np.zeros((mesh.n_points, 3), dtype=bool)
    fixed[boundary] = True
    return asm, u, np.flatnonzero(~fixed.ravel())


@pytest.mark.parametrize("cell, element, formulation", [
    ("through", "hex8", "mixed"), ("through", "hex27", "full"),
    ("capped", "hex8", "full"), ("capped", "hex27", "full")])
def test_patch_test_bonded_mesh_reproduces_a_homogeneous_deformation(cell, element, formulation, rng):
    """Gel and fiber given the same neo-Hookean law: with the affine field on the boundary the
    interior (fiber and interface nodes included) is in equilibrium at the affine field, and
    Newton from a perturbed start returns to it. A contrast of 10 breaks it (the test can fail)."""
    refined = {"n_fiber": 2, "level": 1} if cell == "through" else {}    # interior nodes along z
    mesh = mesh_of(CELLS[cell][0], element, neo_hookean(1.0), **refined)
    G = np.array([[0.08, 0.02, -0.01], [0.03, -0.05, 0.02], [0.01, 0.04, 0.06]])
    asm, u_aff, free = _patch(mesh, 1.0, formulation, G)
    scale = asm.force_scale() * np.abs(G).max()
    f = asm.residual(u_aff, 0.0, tangent=False)
    assert np.abs(f[free]).max() < 1e-12 * scale
    u = u_aff.copy()
    u[free] += 1e-2 * rng.standard_normal(free.size)
    for _ in range(8):
        f, K = asm.residual(u, 0.0)
        if np.linalg.norm(f[free]) < 1e-13 * scale:
            break
        u[free] -= spla.spsolve(K[free][:, free].tocsc(), f[free])
    assert np.abs(u - u_aff).max() < 1e-10 * np.abs(u_aff).max()
    stiff, u_aff, free = _patch(mesh, 10.0, formulation, G)
    assert np.abs(stiff.residual(u_aff, 0.0, tangent=False)[free]).max() > 1e-3 * scale


@pytest.mark.parametrize("element, stretch", [("hex8", None), ("hex27", None), ("hex8", (0.9, 0.9, 1.2))])
def test_fiber_residual_and_tangent_against_finite_differences(element, stretch, rng):
    """Force = gradient of the strain energy, tangent = gradient of the force (also for a fiber
    stress-free in a prestretched state)."""
    mesh = mesh_of(CAPPED, element, neo_hookean(1e3))
    fib = SolidAssembler(cells_of(mesh, mesh.cell_sets["fiber_body"]),
                         NeoHookean(NeoHookean.Params(contrast=1e3)), MU_GEL, stretch=stretch)
    u = 0.05 * rng.standard_normal(fib.n_dof) + fib._u_p
    du = rng.standard_normal(fib.n_dof)
    f, K = fib.residual(u, 0.0)
    h = 1e-6
    fd = (fib.residual(u + h * du, 0.0, tangent=False) - fib.residual(u - h * du, 0.0, tangent=False)) / (2 * h)
    np.testing.assert_allclose(K @ du, fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
    e = lambda v: fib.energy(v)  # noqa: E731
    assert (e(u + h * du) - e(u - h * du)) / (2 * h) == pytest.approx(f @ du, rel=1e-6)
    assert abs(K - K.T).max() < 1e-10 * abs(K).max()


# ---------------------------------------------------------------- exactness of the through fiber

def test_through_fiber_axial_stretch_is_uniform_and_the_axial_force_vanishes():
    """The through-fiber cell is invariant along the fiber: u_z = (alpha_par - 1) z in gel and
    fiber alike, u_x, u_y independent of z; the axial force the fiber carries (compression)
    balances the gel's (tension) over the cross-section, by Gauss quadrature of P_zZ."""
    mesh = mesh_of(THROUGH, "hex27", neo_hookean(100.0), n_fiber=2)
    res = solve(mesh, formulation="full")
    u = res.fields["displacement"]
    lam = res.steps[-1]["alpha_par"]
    assert 0.8 < lam < 1.0
    X = mesh.points
    np.testing.assert_allclose(u[:, 2], (lam - 1) * X[:, 2], rtol=0, atol=1e-12 * X[:, 2].max())
    key = np.round(X[:, :2], 9)
    _, col, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    assert count.min() == 5                                  # 2 hex27 layers: 5 node planes
    for i in range(2):
        mean = np.bincount(col.ravel(), weights=u[:, i]) / count
        assert np.abs(u[:, i] - mean[col.ravel()]).max() < 1e-12 * X[:, 0].max()
    # axial force by quadrature: sum over cells and Gauss points of P_zZ dV, over the height
    solver = HexFESolver(HexFESolver.Params(linear="direct", formulation="full"))
    gel_mat = solver.material(CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F)))
    fiber_mat = NeoHookean(NeoHookean.Params(contrast=100.0))
    el = element_for(27)
    xi, w = el.default_quadrature()
    _, dN_aJq = el.shape(xi)
    body = np.zeros(mesh.n_cells, dtype=bool)
    body[mesh.cell_sets["fiber_body"]] = True
    forces = {}
    for name, cells in (("gel", mesh.cells[~body]), ("fiber", mesh.cells[body])):
        dXdxi = np.einsum("caI,aJq->IJqc", X[cells], dN_aJq)
        dxidX = np.linalg.inv(dXdxi.transpose(2, 3, 0, 1)).transpose(2, 3, 0, 1)
        dV = np.linalg.det(dXdxi.transpose(2, 3, 0, 1)) * w[:, None]
        H = np.einsum("cai,aKq,KJqc->iJqc", u[cells], dN_aJq, dxidX)
        P = (gel_mat.first_piola(H + np.eye(3)[:, :, None, None], CHI_F) if name == "gel"
             else fiber_mat.first_piola(H, MU_GEL))
        forces[name] = float((P[2, 2] * dV).sum()) / (X[:, 2].max())
    assert forces["gel"] > 0 > forces["fiber"]
    area = X[:, 0].max() * X[:, 1].max()
    assert abs(forces["gel"] + forces["fiber"]) < 1e-9 * forces["gel"]
    assert forces["gel"] > 1e-3 * MU_GEL * area                 # a real force, not round-off


# ---------------------------------------------------------------- rigid limit and monotonicity

CONTRASTS = (1e3, 1e4, 1e5, 1e6)


@pytest.mark.parametrize("cell", ["through", "capped"])
def test_rigid_limit_difference_falls_like_one_over_the_contrast(cell):
    """alpha_perp, alpha_par and A approach the rigid-fiber values (same gel mesh, fiber
    interior not meshed) with |difference| ~ C / c over c = 1e3 .. 1e6."""
    rigid = final(cell, None)[0]
    diff = np.array([final(cell, c)[0] - rigid for c in CONTRASTS])       # (contrast, quantity)
    slopes = np.diff(np.log(np.abs(diff)), axis=0) / np.diff(np.log(CONTRASTS))[:, None]
    assert np.abs(slopes + 1).max() < 0.03, slopes
    assert diff[:, 2].max() < 0 and diff[:, 1].max() < 0 and diff[:, 0].min() > 0
    assert np.abs(diff[-1, 2]) < 2e-5


@pytest.mark.parametrize("cell", ["through", "capped"])
def test_anisotropy_grows_monotonically_with_the_contrast(cell):
    """A stiffer fiber holds the gel more along it: A and alpha_par rise and alpha_perp falls
    with c, from near-isotropic contraction at c = 1 up to the rigid values."""
    rigid = final(cell, None)[0]
    values = np.array([final(cell, c)[0] for c in (1.0, 10.0, 100.0, *CONTRASTS)] + [rigid])
    assert np.all(np.diff(values[:, 2]) > 0) and np.all(np.diff(values[:, 1]) > 0)
    assert np.all(np.diff(values[:, 0]) < 0)
    assert values[0, 2] == pytest.approx(1.0, abs=0.01)     # c = 1: a soft, barely anisotropic cell


def test_newton_and_cg_iterations_stay_bounded_up_to_a_contrast_of_1e6():
    """AMG-CG with the rigid-body modes as near-nullspace across the jump: the Newton
    iterations per step and the CG iterations per Newton iteration do not grow with c, and the
    answer is the direct solver's."""
    per_newton = []
    for c in (1.0, 1e3, 1e6):
        values, steps, stats = final("capped", c, "amg")
        assert stats["linear_solver"] == "amg"
        assert len(steps) - 1 <= 8
        assert max(s["newton_iterations"] for s in steps) <= 6
        per_newton.append(stats["iterations"]["krylov"] / stats["iterations"]["newton"])
        np.testing.assert_allclose(values, final("capped", c)[0], rtol=0, atol=1e-9)
    assert max(per_newton) <= 40, per_newton
    assert per_newton[-1] <= 1.3 * per_newton[0], per_newton


def test_mesh_convergence_of_A_at_a_finite_contrast():
    """Through fiber at c = 100, hex8 Q1/P0 levels 0-2: A converges at the observed order ~2
    (the element order) and the Richardson estimate bounds the level-2 error."""
    A = [final("through_hex8", 100.0, level=k)[0][2] for k in (0, 1, 2)]
    r = richardson(A)
    assert r["observed"] and 1.7 < r["order"] < 2.3, r
    assert abs(A[-1] - r["value"]) == pytest.approx(r["uncertainty"])
    assert r["uncertainty"] < 5e-5
    # the hex27 level-1 value (a second discretisation) lies within the estimate of the limit
    hex27 = final("through", 100.0, level=1)[0][2]
    assert abs(hex27 - r["value"]) < 3 * r["uncertainty"]


CELLS["through_hex8"] = (THROUGH, "hex8")


def test_whole_periodic_cell_equals_the_eighth_with_an_elastic_fiber():
    """Periodic whole cell (free macroscopic gradient, no node of the fiber held) = symmetric
    eighth, for a through fiber free to stretch along its axis."""
    mesh = {part: mesh_of(THROUGH, "hex8", neo_hookean(1e4), part=part) for part in ("eighth", "whole")}
    res = {part: solve(m) for part, m in mesh.items()}
    assert res["whole"].stats["mesh"]["constraints"] == "periodic"
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert res["whole"].steps[-1][key] == pytest.approx(res["eighth"].steps[-1][key], abs=1e-9)
    assert res["eighth"].steps[-1]["alpha_par"] < 1 - 1e-5             # the fiber does stretch


def test_prestretched_elastic_fiber_approaches_the_rigid_prestretched_cell():
    """Fig. S4 set-up (eps_par = 0.2): the fiber is bonded to the prestretched gel and
    stress-free there, as the rigid fiber held in that state; the difference falls like 1/c."""
    def cell(fiber):
        problem = CellProblem(mesh_of(CAPPED, "hex8", fiber), ConstantChi(), NV_VM, PHI_I, (CHI_I, CHI_F),
                              lam_par=1.2)
        last = HexFESolver(HexFESolver.Params(linear="direct")).solve(problem).steps[-1]
        return np.array([last["alpha_perp"], last["A"]])

    rigid = cell("rigid")
    diff = np.array([cell(neo_hookean(c)) - rigid for c in (1e4, 1e5)])
    np.testing.assert_allclose(diff[0] / diff[1], 10.0, rtol=0.05)
    assert np.abs(diff[1]).max() < 1e-5


@pytest.mark.parametrize("part, output_part", [("eighth", None), ("eighth", "whole"), ("whole", "eighth")])
def test_vtu_output_carries_the_fiber_fields_and_its_named_set(part, output_part, tmp_path):
    """The fiber as the named cell set ``set_fiber_body``, its strain energy (positive in the
    fiber, zero in the gel), no polymer in it, and its Cauchy stress: the through fiber is
    compressed along its axis by the contracting gel, which it holds in tension."""
    pytest.importorskip("vtk")
    from gelkit.output import RunContext
    from gelkit.vtkio import read_vtu
    from gelkit_builtins.scenes.cell import CellContraction

    geometry = FiberCell(Params(d=10.0, element="hex8", fiber=neo_hookean(100.0), part=part, **THROUGH))
    scene = CellContraction(CellContraction.Params(name="elastic"), model=ConstantChi(), geometry=geometry,
                            solver=HexFESolver(HexFESolver.Params(linear="direct", output_part=output_part)))
    out = scene.run(RunContext(tmp_path))
    # the error estimate is computed for this run (its own companion solve), not a rigid fiber's
    assert out["error_method"] != "none" and np.isfinite(out["err_A"]) and out["err_A"] > 0
    last = sorted((tmp_path / "elastic").glob("elastic_*.vtu"))[-1]
    vtu = read_vtu(last)
    body = vtu.cell_data["set_fiber_body"].astype(bool)
    n_eighth = len(mesh_of(THROUGH, "hex8", neo_hookean(100.0)).cell_sets["fiber_body"])
    whole_out = (output_part or part) == "whole"
    assert body.sum() == n_eighth * (8 if whole_out else 1) and (~body).sum() > 0
    W = vtu.cell_data["fiber_strain_energy"]
    assert W[body].min() > 0 and np.all(W[~body] == 0)
    phi = vtu.cell_data["polymer_fraction"]
    assert np.all(phi[body] == 0) and phi[~body].min() > PHI_I
    szz = vtu.cell_data["sigma_zz"]
    assert szz[body].max() < 0 < szz[~body].mean()


def test_fiber_fraction_to_boundary_step_keeps_every_gauss_point_open(rng):
    """max_step: along u + a du no fiber Gauss point loses more than ``fraction`` of its J, and
    the bound is sharp (a little further, one does)."""
    mesh = mesh_of(CAPPED, "hex8", neo_hookean(1e3))
    fib = SolidAssembler(cells_of(mesh, mesh.cell_sets["fiber_body"]),
                         NeoHookean(NeoHookean.Params(contrast=1e3)), MU_GEL)
    u = 0.02 * rng.standard_normal(fib.n_dof)
    du = 2.0 * rng.standard_normal(fib.n_dof)          # large enough to invert some element
    J0 = fib.min_volume_ratio(u)[0]
    alpha = fib.max_step(u, du, fraction=0.9, cap=10.0)
    assert 0 < alpha < 10.0

    def J_min_rel(a):                                  # min over points of J(a) / J(0)
        return min(float(((1 + jacobian_minus_one(fib._gradient(u + a * du, sl)[1]))
                          / (1 + jacobian_minus_one(fib._gradient(u, sl)[1]))).min()) for sl in fib._slices)

    for a in np.linspace(0, alpha, 9):
        assert J_min_rel(a) >= 0.1 - 1e-9
    assert J_min_rel(alpha) == pytest.approx(0.1, abs=1e-8)
    assert J0 > 0 and fib.max_step(u, 1e-6 * du, cap=1.0) == 1.0


class SaintVenantKirchhoff:
    """A third-party solid registered in-process: W = lambda/2 (tr E)^2 + mu tr E^2,
    E = (H + H^T + H^T H)/2, with the neo-Hookean's moduli (contrast, nu)."""

    Params = NeoHookean.Params

    def __init__(self, params):
        self.params = params
        self.lame = NeoHookean(params).lame

    def shear_modulus(self, mu_ref):
        return self.lame(mu_ref)[0]

    def _E_S(self, H, mu_ref):
        mu, lam = self.lame(mu_ref)
        E = 0.5 * (H + np.swapaxes(H, 0, 1) + np.einsum("kI...,kJ...->IJ...", H, H))
        trE = np.einsum("II...->...", E)
        return E, lam * trE * np.eye(3).reshape((3, 3) + (1,) * (H.ndim - 2)) + 2 * mu * E, mu, lam

    def energy(self, H, mu_ref):
        E, S, mu, lam = self._E_S(H, mu_ref)
        return 0.5 * np.einsum("IJ...,IJ...->...", S, E)

    def first_piola(self, H, mu_ref):
        _, S, _, _ = self._E_S(H, mu_ref)
        return S + np.einsum("iK...,KJ...->iJ...", H, S)

    def tangent(self, H, mu_ref):
        _, S, mu, lam = self._E_S(H, mu_ref)
        F = H + np.eye(3).reshape((3, 3) + (1,) * (H.ndim - 2))
        d = np.eye(3)
        C = lam * np.einsum("MJ,NL->MJNL", d, d) + mu * (np.einsum("MN,JL->MJNL", d, d)
                                                       + np.einsum("ML,JN->MJNL", d, d))
        return (np.einsum("ik,JL...->iJkL...", d, S)
                + np.einsum("iM...,MJNL,kN...->iJkL...", F, C, F))


def test_a_third_party_material_runs_and_agrees_with_neo_hookean_at_small_fiber_strain(rng):
    """A solid registered in-process (here Saint Venant-Kirchhoff) is selected by a geometry's
    fiber table and solved. Its linearisation equals the neo-Hookean one with the same moduli,
    so at c = 1e3 (fiber strain ~1e-3) the two fibers give A within O(strain^2) of each other,
    while both are O(strain) from the rigid fiber."""
    from gelkit import registry

    svk = SaintVenantKirchhoff(NeoHookean.Params(contrast=1e3))
    assert_stress_and_tangent_are_derivatives(svk, 0.1 * rng.standard_normal((3, 3, 4)), 1.0, atol_A=1e-9)
    registry.register("material", "svk-test", SaintVenantKirchhoff)
    try:
        A_svk = solve(mesh_of(THROUGH, "hex8", {"kind": "svk-test", "contrast": 1e3})).steps[-1]["A"]
    finally:
        registry.unregister("material", "svk-test")
    A_nh = final("through_hex8", 1e3)[0][2]
    A_rigid = solve(mesh_of(THROUGH, "hex8", "rigid")).steps[-1]["A"]
    assert abs(A_rigid - A_nh) > 1e-3
    assert abs(A_svk - A_nh) < 0.02 * abs(A_rigid - A_nh)
