"""Through fibers on square and hexagonal lattices (packed-cell) on the hex-fe solver: the
lattice's symmetry, two periodic cells, a second discretisation of the square cell, the low
fiber-fraction limit and mesh convergence. hex8 Q1/P0 (second order in h) keeps them fast."""

import math

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.geometry.fiber_cell import FiberCell
from gelkit_builtins.geometry.packing import PackedCell, Params
from gelkit_builtins.theory.flory_rehner import phi_constrained_roots

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I


def _solve(model, mesh):
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    return HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)


def _packed(model, **kw):
    kw.setdefault("element", "hex8")
    return _solve(model, PackedCell(Params(**kw)).build()).steps[-1]


def _richardson(a1, a2, a4):
    """Observed order, extrapolated value and error estimate of the finest of three meshes
    h, h/2, h/4."""
    order = math.log2(abs(a2 - a1) / abs(a4 - a2))
    extrap = a4 + (a4 - a2) / (2 ** order - 1)
    return order, extrap, abs(a4 - extrap)


@pytest.fixture(scope="module")
def hex_family():
    from gelkit_builtins.models.constant_chi import ConstantChi

    return [_packed(ConstantChi(), D_over_d=3.0, refine=m) for m in (1, 2, 4)]


def test_through_fibers_keep_alpha_par_one_in_every_packing(model, hex_family):
    for last in (_packed(model, packing="square", D_over_d=2.0), *hex_family):
        assert last["alpha_par"] == pytest.approx(1.0, abs=1e-12)
        assert last["alpha_perp"] < 1.0


def test_alpha_perp_of_the_hexagonal_array_converges_at_second_order(hex_family):
    """Mesh convergence of alpha_perp (hex8 Q1/P0, h, h/2, h/4): observed order about 2."""
    order, _, err = _richardson(*(r["alpha_perp"] for r in hex_family))
    assert 1.7 < order < 2.3
    assert err < 1e-4


def test_hexagonal_array_contracts_equally_along_x_and_y(hex_family):
    """The triangular lattice's 60-degree symmetry makes alpha_x = alpha_y exactly; the quarter's
    mesh does not have it, so the two differ by a discretisation error: it must vanish with h (at
    least first order), and the extrapolated alpha_x and alpha_y agree within the sum of their
    Richardson error estimates."""
    _assert_x_equals_y(hex_family)


def _assert_x_equals_y(family):
    gap = [abs(r["alpha_perp"] - r["alpha_perp_y"]) for r in family]
    assert gap[0] > gap[1] > gap[2]
    assert math.log2(gap[1] / gap[2]) > 1.0
    _, ax, ex = _richardson(*(r["alpha_perp"] for r in family))
    _, ay, ey = _richardson(*(r["alpha_perp_y"] for r in family))
    assert abs(ax - ay) < ex + ey


def test_quarter_and_whole_periodic_cell_agree(model):
    """The quarter with four mirror planes (corner fiber riding the faces x = a, y = b) and the
    whole D x sqrt(3) D cell with a free macroscopic gradient (stretches and shears) and a free
    rigid translation of the second fiber give the same state."""
    quarter = _packed(model, D_over_d=2.5)
    whole_res = _solve(model, PackedCell(Params(D_over_d=2.5, element="hex8", part="whole")).build())
    whole = whole_res.steps[-1]
    assert whole_res.stats["mesh"]["constraints"] == "periodic"
    assert whole_res.stats["mesh"]["n_macro"] == 9       # 6 in-plane H entries + 3 translations
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "mean_phi"):
        assert whole[key] == pytest.approx(quarter[key], abs=1e-9)


def test_square_packed_cell_is_a_second_discretisation_of_fiber_cell(model):
    """The square lattice on packed-cell's ray mesh (extrapolated from h, h/2, h/4) equals
    fiber-cell's O-grid + Cartesian mesh (hex27 level 1, error ~1e-6 here) within the
    extrapolation's error estimate."""
    fam = [_packed(model, packing="square", D_over_d=3.0, refine=m)["alpha_perp"] for m in (1, 2, 4)]
    order, extrap, err = _richardson(*fam)
    assert 1.7 < order < 2.3
    ref = _solve(model, FiberCell(FiberCell.Params(d=10.0, l=30.0, L=30.0, D_over_d=3.0,
                                                   element="hex27", level=1)).build())
    assert abs(extrap - ref.steps[-1]["alpha_perp"]) < err


def test_packings_meet_at_low_fiber_fraction(model):
    """At a fiber fraction of 2 % square and hexagonal arrays give the same alpha_perp within the
    mesh error, and both lie just above the uniaxially constrained gel's sqrt(phi_i / phi'_f),
    closer than at 30 %."""
    limit = math.sqrt(PHI_I / phi_constrained_roots(CHI_F, NV_VM, PHI_I ** (-1 / 3))[0])
    out = {}
    for frac in (0.02, 0.3):
        for packing in ("square", "hexagonal"):
            a2, a4 = (_packed(model, packing=packing, fiber_fraction=frac, refine=m) for m in (2, 4))
            out[frac, packing] = (0.5 * (a4["alpha_perp"] + a4["alpha_perp_y"]),
                                  abs(a4["alpha_perp"] - a2["alpha_perp"]))
    (sq, e_sq), (hx, e_hx) = out[0.02, "square"], out[0.02, "hexagonal"]
    assert abs(sq - hx) < max(e_sq, e_hx)
    for packing in ("square", "hexagonal"):
        assert limit < out[0.02, packing][0] < out[0.3, packing][0]
        assert out[0.02, packing][0] - limit < 0.01


def test_packing_case_coarse(tmp_path):
    """The shipped case at one fiber fraction: every row reports alpha_x, alpha_y and the
    fiber fraction it was asked for; the table extrapolates each packing at about second order
    and the figure is written."""
    import copy
    import tomllib
    from pathlib import Path

    from gelkit import sweep
    from gelkit.output import RunContext
    from gelkit_builtins.scenes.packing_plots import packing_table

    case = Path(__file__).resolve().parents[2] / "cases" / "packing_through_fibers.toml"
    data = copy.deepcopy(tomllib.loads(case.read_text()))
    data["sweep"]["parameters"].update({"geometry.fiber_fraction": [0.3],
                                        "geometry.refine": [1, 2, 4]})
    data["sweep"]["executor"] = "serial"
    data["sweep"].pop("workers", None)
    out = tmp_path / "o"
    out.mkdir()
    res = sweep.run_sweep(data, str(case), out, RunContext(out, case={}, case_file=str(case), quiet=True))
    rows = res["rows"]
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    for r in rows:
        assert r["fiber_fraction"] == pytest.approx(r["geometry.fiber_fraction"], rel=1e-12)
        assert r["alpha_par"] == pytest.approx(1.0, abs=1e-12)
        assert r["alpha_x"] == r["alpha_perp"]
        if r["geometry.packing"] == "square":
            assert r["alpha_y"] == pytest.approx(r["alpha_x"], abs=1e-12)
    table = packing_table(rows)
    assert [t["fiber_fraction"] for t in table] == [0.3]
    for t in table:
        for packing in ("square", "hexagonal"):
            assert 1.5 < t[f"order_{packing}"] < 2.5
            assert 0 < t[f"error_{packing}"] < 1e-3
    from gelkit_builtins.scenes.cell_plots import plot_sweep

    fig = plot_sweep(rows, list(data["sweep"]["parameters"]), [])
    fig.savefig(tmp_path / "packing.png")
    assert (tmp_path / "packing.png").stat().st_size > 10_000
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel().startswith(r"$\alpha_\perp$(hexagonal)")


def test_second_fiber_of_the_whole_cell_is_one_rigid_body_in_four_pieces():
    """The corner quarters of the whole hexagonal cell are lattice images of one fiber: offsets
    0, (D, 0), (0, sqrt 3 D), (D, sqrt 3 D) from the first piece; the fiber's own period is L."""
    from gelkit_builtins.fe.constraints import _rigid_pieces

    mesh = PackedCell(Params(D_over_d=2.5, element="hex8", part="whole")).build()
    D = mesh.info["D"]
    body = mesh.point_sets["fiber_free"]
    offset, periods = _rigid_pieces(mesh, body)
    corner = np.sign(mesh.points[body, :2])
    assert np.allclose(offset[:, :2] - offset[:, :2].min(axis=0),
                       (corner + 1) / 2 * [D, math.sqrt(3) * D], atol=1e-12 * D)
    assert np.all(offset[:, 2] == 0)
    assert np.allclose(np.abs(periods), [0, 0, 30.0])


def test_a_second_fiber_off_every_plane_is_refused(model):
    """On the quarter the second fiber must touch a mirror plane or a face in each direction (its
    translation is otherwise an unknown the eighth-cell constraints do not have)."""
    from gelkit_builtins.fe.constraints import eighth_constraints

    mesh = PackedCell(Params(D_over_d=2.5, element="hex8")).build()
    mesh.point_sets["face_y"] = mesh.point_sets["face_y"][:0]
    with pytest.raises(ValueError, match="fiber_free touches neither sym_y nor face_y"):
        eighth_constraints(mesh)


@pytest.mark.slow
def test_hex27_hexagonal_cell_converges_and_its_two_cells_agree(model):
    """hex27 (full integration): alpha_perp converges at h, h/2, h/4 (observed order > 3),
    alpha_x = alpha_y within the extrapolation's error, and the whole cell equals the quarter."""
    fam = [_packed(model, D_over_d=3.0, element="hex27", refine=m) for m in (1, 2, 4)]
    order, _, err = _richardson(*(r["alpha_perp"] for r in fam))
    assert order > 3 and err < 1e-5
    _assert_x_equals_y(fam)
    quarter = fam[0]
    whole = _solve(model, PackedCell(Params(D_over_d=3.0, element="hex27", part="whole")).build())
    for key in ("alpha_perp", "alpha_perp_y", "mean_phi"):
        assert whole.steps[-1][key] == pytest.approx(quarter[key], abs=1e-9)


# ---------------------------------------------------------------- capped fibers

CAPPED = dict(d=10.0, l=20.0, L_over_l=1.5)


def _capped(model, **kw):
    return _packed(model, **CAPPED, **kw)


def _two_mesh(a1, a2, order=2.0):
    """Extrapolated value and error estimate of the finer of h, h/2 at the nominal order."""
    extrap = a2 + (a2 - a1) / (2 ** order - 1)
    return extrap, abs(a2 - extrap)


@pytest.fixture(scope="module")
def capped_hex_family():
    from gelkit_builtins.models.constant_chi import ConstantChi

    return [_capped(ConstantChi(), D_over_d=2.0, refine=m) for m in (1, 2)]


def test_capped_square_packed_cell_equals_fiber_cell_on_the_same_mesh(model):
    """At D/d = 3 the packed cell's column has fiber-cell's node lines: the same state."""
    packed = _capped(model, packing="square", D_over_d=3.0)
    ref = _solve(model, FiberCell(FiberCell.Params(**CAPPED, D_over_d=3.0, element="hex8")).build())
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A"):
        assert packed[key] == pytest.approx(ref.steps[-1][key], abs=1e-10)


def test_capped_square_packed_cell_is_a_second_discretisation_of_fiber_cell(model):
    """At D/d = 5 the packed cell's x line (uniform in the inner box and its mirror image, graded
    between) differs from fiber-cell's: two meshes of one problem. Their extrapolated A and
    alpha_perp (h, h/2, hex8 Q1/P0 second order) agree within the sum of the estimates."""
    fc = [FiberCell(FiberCell.Params(**CAPPED, D_over_d=5.0, element="hex8", refine=m)).build()
          for m in (1, 2)]
    pc = [PackedCell(Params(packing="square", **CAPPED, D_over_d=5.0, element="hex8", refine=m)).build()
          for m in (1, 2)]
    assert fc[0].n_cells != pc[0].n_cells
    a_fc = [_solve(model, m).steps[-1] for m in fc]
    a_pc = [_solve(model, m).steps[-1] for m in pc]
    for key in ("A", "alpha_perp", "alpha_par"):
        e_fc, err_fc = _two_mesh(*(r[key] for r in a_fc))
        e_pc, err_pc = _two_mesh(*(r[key] for r in a_pc))
        assert abs(e_fc - e_pc) < err_fc + err_pc, key
        assert abs(e_fc - e_pc) < 0.1 * (err_fc + err_pc), key    # far inside: the meshes agree well


def test_capped_hexagonal_array_contracts_equally_along_x_and_y(capped_hex_family):
    """Aligned capped fibers on the triangular lattice: alpha_x = alpha_y up to a mesh error that
    falls faster than first order, and below the two-mesh estimate of alpha_x itself."""
    gap = [abs(r["alpha_perp"] - r["alpha_perp_y"]) for r in capped_hex_family]
    assert math.log2(gap[0] / gap[1]) > 1.5
    _, err = _two_mesh(*(r["alpha_perp"] for r in capped_hex_family))
    assert gap[1] < err


@pytest.mark.slow
def test_capped_hexagonal_quarter_and_whole_cell_agree(model, capped_hex_family):
    whole = _solve(model, PackedCell(Params(**CAPPED, D_over_d=2.0, element="hex8", part="whole")).build())
    assert whole.stats["mesh"]["constraints"] == "periodic"
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert whole.steps[-1][key] == pytest.approx(capped_hex_family[0][key], abs=1e-9)


def test_staggered_hexagonal_mirror_cell_equals_the_whole_periodic_cell(model):
    """Stagger 1/2 (alternate rows shifted by L/2): the quarter with six mirror planes and the
    second fiber riding the faces x = D/2, y = sqrt(3) D/2, z = L/2, against the whole periodic
    cell (free gradient, the second fiber a rigid body in eight corner pieces). The same mesh
    mirrored, so equal on any mesh: the coarsest (n_arc = 1)."""
    kw = dict(**CAPPED, D_over_d=2.0, element="hex8", stagger=True, n_arc=1)
    quarter = _solve(model, PackedCell(Params(**kw)).build()).steps[-1]
    whole = _solve(model, PackedCell(Params(part="whole", **kw)).build()).steps[-1]
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert whole[key] == pytest.approx(quarter[key], abs=1e-9)


def test_through_fibers_ignore_the_stagger(model):
    """L = l: a through fiber is invariant along z, so shifting it changes nothing: alpha_par = 1
    and the same state as aligned, in both packings."""
    for packing in ("square", "hexagonal"):
        s = _packed(model, packing=packing, D_over_d=2.0, l=30.0, L=30.0, stagger=True)
        a = _packed(model, packing=packing, D_over_d=2.0)
        assert s["alpha_par"] == pytest.approx(1.0, abs=1e-12)
        assert s["alpha_perp"] == pytest.approx(a["alpha_perp"], abs=1e-12)


@pytest.mark.slow
def test_capped_arrangements_meet_at_low_fiber_fraction(model):
    """At a fiber fraction of 1 % the four arrangements (square, hexagonal, each aligned and
    staggered by L/2) give the same A within the mesh error (two-mesh estimate), while at 15 %
    they differ by more than it."""
    spread = {}
    for frac in (0.01, 0.15):
        vals, errs = [], []
        for kw in (dict(packing="square"), dict(packing="hexagonal"),
                   dict(packing="square", stagger=True), dict(packing="hexagonal", stagger=True)):
            e, err = _two_mesh(*(_capped(model, fiber_fraction=frac, refine=m, **kw)["A"] for m in (1, 2)))
            vals.append(e)
            errs.append(err)
        spread[frac] = (max(vals) - min(vals), max(errs))
    assert spread[0.01][0] < spread[0.01][1]
    assert spread[0.15][0] > spread[0.15][1]


@pytest.mark.slow
def test_capped_staggered_hexagonal_a_converges(model):
    """Mesh convergence of A, hex8 Q1/P0, h, h/2, h/3 (coarse; the slow test runs h/4): the
    observed order is about 2."""
    a = [_capped(model, packing="hexagonal", stagger=True, D_over_d=2.0, refine=m)["A"] for m in (1, 2, 3)]
    order = _order_123(*a)
    assert 1.5 < order < 2.6


def _order_123(a1, a2, a3):
    """Observed order p from h, h/2, h/3: (a1 - a2) / (a2 - a3) = (1 - 2^-p) / (2^-p - 3^-p)."""
    from scipy.optimize import brentq

    q = (a1 - a2) / (a2 - a3)
    return brentq(lambda p: (1 - 2 ** -p) / (2 ** -p - 3 ** -p) - q, 0.3, 8.0)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(packing="square"), dict(packing="hexagonal"),
                                dict(packing="square", stagger=True),
                                dict(packing="hexagonal", stagger=True)],
                         ids=["square", "hexagonal", "square-staggered", "hexagonal-staggered"])
def test_capped_arrangements_converge_at_second_order(model, kw):
    """A, alpha_x, alpha_y at h, h/2, h/4 (hex8 Q1/P0): observed order near 2, error estimate of A
    at h/4 below 1e-3; in the aligned hexagonal array alpha_x = alpha_y within the estimates."""
    fam = [_capped(model, D_over_d=2.0, refine=m, **kw) for m in (1, 2, 4)]
    order, _, err = _richardson(*(r["A"] for r in fam))
    assert 1.6 < order < 2.5 and err < 1e-3
    if kw == dict(packing="hexagonal"):
        _assert_x_equals_y(fam)


@pytest.mark.slow
def test_staggered_square_mirror_cell_equals_the_whole_periodic_cell(model):
    kw = dict(**CAPPED, D_over_d=2.0, element="hex8", packing="square", stagger=True)
    cell = _solve(model, PackedCell(Params(**kw)).build()).steps[-1]
    whole = _solve(model, PackedCell(Params(part="whole", **kw)).build()).steps[-1]
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert whole[key] == pytest.approx(cell[key], abs=1e-9)


ZP = dict(d=10.0, l=20.0, L_over_l=2.5, D_over_d=2.0)


@pytest.mark.parametrize("packing", ["square", "hexagonal"])
def test_z_periodic_cell_at_stagger_zero_equals_the_aligned_mirror_cell(model, packing):
    """The z-periodic cell (two fibers, periodic along z, free H_zz, the second fiber's free
    translation t_z) at stagger 0 gives the aligned quarter's state."""
    res = _solve(model, PackedCell(Params(**ZP, element="hex8", packing=packing, stagger=0.0,
                                          part="z-periodic")).build())
    assert res.stats["mesh"]["constraints"] == "z-periodic"
    aligned = _packed(model, **ZP, packing=packing)
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert res.steps[-1][key] == pytest.approx(aligned[key], abs=1e-9)


@pytest.mark.parametrize("kw, stepped", [
    pytest.param(dict(ZP), False, marks=pytest.mark.slow, id="box"),
    pytest.param(dict(ZP, L_over_l=1.5), True, marks=pytest.mark.slow, id="stepped"),
    pytest.param(dict(ZP, L_over_l=1.5, n_arc=1), True, id="stepped-coarse")])
def test_z_periodic_cell_at_stagger_one_half_reproduces_the_mirror_cell(model, kw, stepped):
    """Stagger 1/2 on two different cells and meshes: the mirror cell (six mirror planes) and the
    z-periodic cell (L/l = 2.5: one window, its inner boxes lower to keep the fibers' ends apart;
    L/l = 1.5: each column's window in its own gel gap, the periodic faces stepped): A, alpha_x,
    alpha_y and alpha_par agree within the sum of their two-mesh error estimates (h, h/2)."""
    kw = dict(**kw, packing="hexagonal", stagger=0.5)
    mirror = [_packed(model, refine=m, **kw) for m in (1, 2)]
    assert PackedCell(Params(**kw, part="z-periodic", element="hex8")).build().info["stepped"] is stepped
    zper = [_packed(model, refine=m, part="z-periodic", **kw) for m in (1, 2)]
    for key in ("A", "alpha_perp", "alpha_perp_y", "alpha_par"):
        e1, err1 = _two_mesh(*(r[key] for r in mirror))
        e2, err2 = _two_mesh(*(r[key] for r in zper))
        assert abs(e1 - e2) < err1 + err2, key


@pytest.mark.parametrize("packing, L_over_l, stagger", [
    ("square", 2.5, 0.3), ("hexagonal", 1.5, 0.45),
    pytest.param("hexagonal", 2.5, 0.3, marks=pytest.mark.slow),
    pytest.param("square", 1.5, 0.45, marks=pytest.mark.slow)],
    ids=["square-box", "hexagonal-stepped", "hexagonal-box", "square-stepped"])
def test_whole_periodic_cell_reproduces_the_z_periodic_cell(model, packing, L_over_l, stagger):
    """A stagger without mirror planes along z: the z-periodic cell (mirror planes x, y; free
    H_zz and the second fiber's t_z) against the whole periodic cell it mirrors into (no mirror
    plane: free gradient, shears included, the second fiber a rigid body in pieces): the same
    state, on one cell and on stepped windows. The same mesh mirrored: the coarsest (n_arc = 1)."""
    kw = dict(d=10.0, l=20.0, L_over_l=L_over_l, D_over_d=2.0, element="hex8", packing=packing,
              stagger=stagger, n_arc=1)
    cell = _solve(model, PackedCell(Params(**kw)).build())
    whole = _solve(model, PackedCell(Params(part="whole", **kw)).build())
    assert cell.stats["mesh"]["constraints"] == "z-periodic" and whole.stats["mesh"]["constraints"] == "periodic"
    assert whole.stats["mesh"]["n_macro"] == 12        # 9 H entries + 3 translations
    for key in ("alpha_perp", "alpha_perp_y", "alpha_par", "A", "mean_phi"):
        assert whole.steps[-1][key] == pytest.approx(cell.steps[-1][key], abs=1e-9)


def _run_case(tmp_path, name, parameters, drop_refine=False, geometry=None, scene=None, solver=None):
    import copy
    import tomllib
    from pathlib import Path

    from gelkit import sweep
    from gelkit.output import RunContext

    case = Path(__file__).resolve().parents[2] / "cases" / name
    data = copy.deepcopy(tomllib.loads(case.read_text()))
    data["sweep"]["parameters"].update(parameters)
    data["geometry"].update(geometry or {})
    data["scene"].update(scene or {})
    data["solver"].update(solver or {})
    data["sweep"]["executor"] = "serial"
    data["sweep"].pop("workers", None)
    if drop_refine:
        data["sweep"].pop("refine", None)
    out = tmp_path / "o"
    out.mkdir()
    res = sweep.run_sweep(data, str(case), out, RunContext(out, case={}, case_file=str(case), quiet=True))
    return data, res["rows"]


@pytest.mark.parametrize("geometry, solver", [
    ({"l": 20.0, "D_over_d": 2.0, "n_arc": 1}, {"linear": "direct"}),
    pytest.param({"l": 40.0}, {}, marks=pytest.mark.slow)], ids=["coarse", "l40"])
def test_stagger_case_coarse(tmp_path, geometry, solver):
    """The shipped stagger case (shorter fibers, l = 20 nm at D/d = 2 on the coarsest column,
    n_arc = 1, direct solves; the slow one l = 40 nm on the case's mesh and solver) at its
    refine 2, one L/l and packing, s = 0 (mirror cell) and 0.2 (z-periodic): the rows record
    their cell and symmetry and their own estimates, and the figure has its three panels with
    error bars."""
    data, rows = _run_case(tmp_path, "packing_stagger.toml", {
        "geometry.stagger": [0.0, 0.2], "geometry.L_over_l": [2.0], "geometry.packing": ["hexagonal"]},
        geometry=geometry, solver=solver)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    cells = {r["geometry.stagger"]: r["cell_symmetry"] for r in rows}
    assert cells[0.0].startswith("cell [0, D/2] x [0, sqrt(3) D/2] x [0, L/2]") and "periodic: none" in cells[0.0]
    assert cells[0.2].endswith("periodic: z")
    for r in rows:
        assert 1.0 < r["A"] and r["alpha_par"] < 1.0
        # the case's own estimate (refine 2 against refine 1), on the mirror and z-periodic cells
        assert r["refine"] == 2 and r["error_method"] == "refine 2 against refine 1"
        for q in ("A", "alpha_perp", "alpha_par", "alpha_y", "A_y"):
            assert 0.0 < r[f"err_{q}"] < 0.05, q
        # A is alpha_par / alpha_x; A_y the same along y
        assert r["A_x"] == r["A"] == pytest.approx(r["alpha_par"] / r["alpha_x"], rel=1e-12)
        assert r["A_y"] == pytest.approx(r["alpha_par"] / r["alpha_y"], rel=1e-12)
    from matplotlib.container import ErrorbarContainer

    from gelkit_builtins.scenes.cell_plots import plot_sweep

    fig = plot_sweep(rows, list(data["sweep"]["parameters"]), [])
    fig.savefig(tmp_path / "stagger.png")
    assert len(fig.axes) == 3 and fig.axes[0].get_ylabel() == "A"
    bars = [c for c in fig.axes[0].containers if isinstance(c, ErrorbarContainer)]
    assert bars and bars[0].has_yerr
    seg = bars[0].lines[2][0].get_segments()          # the error bars of A, one per point
    assert [abs(s[1][1] - s[0][1]) / 2 for s in seg] == pytest.approx([r["err_A"] for r in rows], rel=1e-9)


def test_capped_fraction_case_coarse(tmp_path):
    """The shipped fraction case at one fraction, square aligned and staggered by L/2: the fiber
    fraction asked for is the one reported, and the figure is written."""
    data, rows = _run_case(tmp_path, "packing_capped_fraction.toml", {
        "geometry.fiber_fraction": [0.045], "geometry.packing": ["square"]}, drop_refine=True,
        geometry={"refine": 1}, scene={"error_estimate": "none"})   # the case's refine 2 is slow here
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    for r in rows:
        assert r["fiber_fraction"] == pytest.approx(0.045, rel=1e-12)
    from gelkit_builtins.scenes.cell_plots import plot_sweep

    fig = plot_sweep(rows, list(data["sweep"]["parameters"]), [])
    fig.savefig(tmp_path / "fraction.png")
    assert (tmp_path / "fraction.png").stat().st_size > 10_000
    assert fig.axes[0].get_ylabel() == "A"


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(ZP, packing="square", stagger=0.3),
                                dict(ZP, L_over_l=1.5, packing="hexagonal", stagger=0.4)],
                         ids=["square-box", "hexagonal-stepped"])
def test_z_periodic_a_converges_at_second_order(model, kw):
    """Mesh convergence at a stagger with no mirror plane along z (the z-periodic cell, one window
    and stepped windows): A, alpha_x and alpha_y at h, h/2, h/3 (hex8 Q1/P0) have an observed
    order near 2, and A's error estimate at h/3 (extrapolated at that order) is below 1e-3."""
    assert PackedCell(Params(**kw, element="hex8")).build().info["part"] == "z-periodic"
    fam = [_packed(model, refine=m, **kw) for m in (1, 2, 3)]
    for key in ("A", "alpha_perp", "alpha_perp_y"):
        a1, a2, a3 = (r[key] for r in fam)
        order = _order_123(a1, a2, a3)
        assert 1.6 < order < 2.6, (key, order)
        err = abs(a3 - a2) / ((3 / 2) ** order - 1)
        assert key != "A" or err < 1e-3
