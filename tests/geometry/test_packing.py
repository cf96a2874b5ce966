"""packed-cell geometry: lattice spacing and fiber fraction, exact fiber surface, conformity of the
two halves of the hexagonal quarter, quality, gel volume convergence, whole-cell mirroring."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from gelkit_builtins.geometry import blocks as bk
from gelkit_builtins.geometry.packing import (PackedCell, Params, fiber_fraction,
                                              spacing_for_fraction)

SQ3 = math.sqrt(3.0)


def build(**kw):
    return PackedCell(Params(**kw)).build()


def test_fiber_fraction_is_the_lattice_area_per_fiber():
    # close packing of the triangular lattice pi / (2 sqrt 3); square pi / 4
    assert fiber_fraction("hexagonal", 10.0, 10.0) == pytest.approx(math.pi / (2 * SQ3))
    assert fiber_fraction("square", 10.0, 10.0) == pytest.approx(math.pi / 4)
    for packing in ("square", "hexagonal"):
        D = spacing_for_fraction(packing, 0.2, 10.0)
        assert fiber_fraction(packing, D, 10.0) == pytest.approx(0.2, rel=1e-14)
        mesh = build(packing=packing, fiber_fraction=0.2, element="hex8")
        assert mesh.info["D"] == pytest.approx(D) and mesh.info["fiber_fraction"] == pytest.approx(0.2)


@pytest.mark.parametrize("kw, message", [
    (dict(D_over_d=1.1), "the hexagonal packing needs D/d > 1.2"),
    (dict(fiber_fraction=0.7), "the hexagonal packing needs D/d > 1.2"),
    (dict(packing="square", D_over_d=0.9), "the square packing needs D/d > 1"),
    (dict(D=30.0, D_over_d=3.0), "give exactly one of D (nm), D_over_d or fiber_fraction (got D, D_over_d)"),
    (dict(), "(got none)"),
])
def test_bad_spacing_is_refused_with_a_clear_message(kw, message):
    with pytest.raises(ValidationError) as err:
        Params(**kw)
    assert message in str(err.value), str(err.value)


@pytest.mark.parametrize("element", ["hex8", "hex27"])
@pytest.mark.parametrize("Dd", [1.25, 3.0, 8.0])
def test_hexagonal_quarter_is_body_fitted_and_conforming(element, Dd):
    """Every fiber node (hex27 mid-nodes too) lies on its exact cylinder, and the only faces that
    belong to one element are on the six planes of the quarter or on a fiber: the two halves
    meet node to node along the cut y = sqrt(3) D / 4."""
    mesh = build(D_over_d=Dd, element=element, refine=2)
    D, r = mesh.info["D"], 5.0
    a, b = D / 2, SQ3 * D / 2
    x, y, z = mesh.points.T
    fib, free = mesh.point_sets["fiber"], mesh.point_sets["fiber_free"]
    assert np.abs(np.hypot(x[fib], y[fib]) - r).max() < 1e-12 * D
    assert np.abs(np.hypot(x[free] - a, y[free] - b) - r).max() < 1e-12 * D
    on_cyl = (np.abs(np.hypot(x, y) - r) < 1e-9 * D) | (np.abs(np.hypot(x - a, y - b) - r) < 1e-9 * D)
    assert set(np.flatnonzero(on_cyl)) == set(fib) | set(free)
    assert len(fib) == len(free)                       # point reflection of one another
    faces = np.sort(mesh.cells[:, bk.HEX_FACES].reshape(-1, 4), axis=1)
    _, count = np.unique(faces, axis=0, return_counts=True)
    outer = np.unique(faces, axis=0)[count == 1]
    planes = np.zeros(mesh.n_points, dtype=bool)
    for name in ("sym_x", "sym_y", "sym_z", "face_x", "face_y", "face_z", "fiber", "fiber_free"):
        planes[mesh.point_sets[name]] = True
    assert planes[outer].all(axis=1).all()
    assert np.all(count <= 2)
    for name, (axis, value) in {"sym_x": (0, 0.0), "face_x": (0, a), "sym_y": (1, 0.0),
                                "face_y": (1, b), "face_z": (2, 15.0)}.items():
        assert np.all(mesh.points[mesh.point_sets[name], axis] == value)


@pytest.mark.parametrize("packing", ["square", "hexagonal"])
@pytest.mark.parametrize("element", ["hex8", "hex27"])
def test_elements_keep_their_quality_over_the_spacings(packing, element):
    """No inverted element, scaled Jacobian at least 0.5 from near-touching fibers to D/d = 12."""
    for Dd in (1.25, 1.5, 3.0, 12.0):
        info = build(packing=packing, D_over_d=Dd, element=element).info
        assert info["min_jacobian"] > 0
        assert info["min_scaled_jacobian"] > 0.5, (Dd, info["min_scaled_jacobian"])


def test_gel_volume_converges_to_the_exact_one():
    """Gel volume = cell minus the fibers: hex8 at second order (chords), hex27 far more accurate
    (exact nodes on the cylinder, quadratic arcs in between)."""
    err8 = [abs(build(D_over_d=2.0, element="hex8", refine=m).info["gel_volume"] /
                build(D_over_d=2.0, element="hex8", refine=m).info["gel_volume_exact"] - 1)
            for m in (1, 2, 4)]
    order = math.log2(err8[1] / err8[2])
    assert 1.9 < order < 2.1
    info = build(D_over_d=2.0, element="hex27", refine=2).info
    assert abs(info["gel_volume"] / info["gel_volume_exact"] - 1) < err8[2] / 100


def test_whole_cell_is_the_mirrored_quarter_with_two_fibers():
    quarter = build(D_over_d=2.5, element="hex8")
    whole = build(D_over_d=2.5, element="hex8", part="whole")
    D = whole.info["D"]
    assert whole.info["part"] == "whole" and quarter.info["part"] == "eighth"
    assert whole.n_cells == 8 * quarter.n_cells
    assert whole.info["gel_volume"] == pytest.approx(8 * quarter.info["gel_volume"], rel=1e-12)
    assert whole.info["cell_area"] == pytest.approx(SQ3 * D * D)
    lo, hi = whole.points.min(axis=0), whole.points.max(axis=0)
    assert hi - lo == pytest.approx([D, SQ3 * D, 30.0])
    for axis, c in enumerate("xyz"):
        pairs = whole.periodic_pairs[c]
        shift = whole.points[pairs[:, 1]] - whole.points[pairs[:, 0]]
        assert np.all(shift[:, axis] == (hi - lo)[axis])
        assert np.all(np.delete(shift, axis, axis=1) == 0)
    # the corner fiber: four quarters, one at each corner of the cell
    free = whole.points[whole.point_sets["fiber_free"]]
    assert sorted(set(map(tuple, np.sign(free[:, :2]).astype(int)))) == [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    q_free = quarter.point_sets["fiber_free"]
    per_corner = 2 * len(q_free) - np.sum(quarter.points[q_free, 2] == 0)   # mirrored in z
    assert len(whole.point_sets["fiber_free"]) == 4 * per_corner


def test_packed_cell_describes_itself():
    cell = PackedCell(Params(D_over_d=3.0))
    assert repr(cell) == "PackedCell(hexagonal, D = 30 nm, d = 10 nm, part = quarter, hex27, refine 1)"


@pytest.mark.parametrize("kw", [dict(l=30, L=30), dict(l_over_d=4, L_over_l=1.5)], ids=["through", "capped"])
def test_fiber_cell_takes_the_fiber_fraction_instead_of_D(kw):
    """fiber-cell with ``fiber_fraction``: the fiber (cylinder, or cylinder l - d with two
    hemispherical caps) fills that fraction of D^2 L, and the cell scene reports it back."""
    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params as FiberParams
    from gelkit_builtins.scenes.cell import fiber_fraction_of

    p = FiberParams(d=10, fiber_fraction=0.15, element="hex8", **kw)
    D, L, d, l = p.lengths()
    mesh = FiberCell(p).build()
    assert fiber_fraction_of(mesh) == pytest.approx(0.15, rel=1e-12)
    v_fiber = math.pi * d * d / 4 * (l - d) + math.pi * d ** 3 / 6 if L > l else math.pi * d * d / 4 * L
    assert v_fiber / (D * D * L) == pytest.approx(0.15, rel=1e-12)
    with pytest.raises(ValidationError, match="got fiber_fraction and D_over_d"):
        FiberParams(d=10, fiber_fraction=0.15, D_over_d=3, **kw)


def test_level_k_is_refine_two_to_the_k():
    a, b = build(D_over_d=2.0, element="hex8", level=2), build(D_over_d=2.0, element="hex8", refine=4)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.cells, b.cells)
    with pytest.raises(ValidationError, match="give level or refine, not both"):
        Params(D_over_d=2.0, level=1, refine=2)


def test_a_huge_packed_cell_is_refused_before_it_is_built():
    """n_arc beyond its range, and a mesh inside the ranges too large for the memory: refused by
    validation (a CaseError naming the field or the memory), before any mesh is built."""
    from gelkit.errors import CaseError
    from gelkit.runner import case_of

    base = {"scene": {"kind": "cell"}, "model": {"kind": "constant-chi"}, "solver": {"kind": "hex-fe"},
            "geometry": {"kind": "packed-cell", "D_over_d": 2.0, "element": "hex8"}}
    with pytest.raises(CaseError, match=r"geometry\.n_arc"):
        case_of({**base, "geometry": {**base["geometry"], "n_arc": 10**9}}, "c.toml")
    with pytest.raises(CaseError, match="memory"):
        case_of({**base, "geometry": {**base["geometry"], "n_arc": 50_000, "refine": 64}}, "c.toml")


# ---------------------------------------------------------------- capped fibers

CAPPED = {"square": dict(packing="square"), "hexagonal": dict(packing="hexagonal"),
          "square-staggered": dict(packing="square", stagger=True),
          "hexagonal-staggered": dict(packing="hexagonal", stagger=0.5)}


def _capsule_distance(points, centre, z_c):
    """Distance of points to the axis segment of a capped fiber (cylinder part |z - zc| <= z_c)."""
    rel = points - centre
    dz = np.maximum(np.abs(rel[:, 2]) - z_c, 0.0)
    return np.sqrt(rel[:, 0] ** 2 + rel[:, 1] ** 2 + dz ** 2)


def _second_centre(info):
    D, L = info["D"], info["L"]
    if info["packing"] == "square":
        return np.array([D, 0.0, L / 2]) if info["stagger"] else None
    return np.array([D / 2, SQ3 * D / 2, L / 2 if info["stagger"] else 0.0])


@pytest.mark.parametrize("element", ["hex8", "hex27"])
@pytest.mark.parametrize("Dd", [1.3, 3.0, 8.0])
@pytest.mark.parametrize("arrangement", list(CAPPED))
def test_capped_cells_are_body_fitted_and_conforming(arrangement, Dd, element):
    """Every fiber node (hex27 mid-nodes too) lies on its exact capsule (cylinder and sphere), the
    nodes on a capsule are exactly the fiber sets, and the only faces of one element lie on the
    cell's six planes or a fiber: the blocks, and the two fibers' columns, meet node to node."""
    mesh = build(d=10, l=30, L_over_l=1.5, D_over_d=Dd, element=element, refine=2, **CAPPED[arrangement])
    info = mesh.info
    z_c = (info["l"] - info["d"]) / 2
    r = info["d"] / 2
    dist_a = _capsule_distance(mesh.points, np.zeros(3), z_c)
    fib = mesh.point_sets["fiber"]
    assert np.abs(dist_a[fib] - r).max() < 1e-12 * info["D"]
    on = np.abs(dist_a - r) < 1e-9 * info["D"]
    second = _second_centre(info)
    if second is not None:
        free = mesh.point_sets["fiber_free"]
        dist_b = _capsule_distance(mesh.points, second, z_c)
        assert np.abs(dist_b[free] - r).max() < 1e-12 * info["D"]
        assert len(free) == len(fib)
        on |= np.abs(dist_b - r) < 1e-9 * info["D"]
        assert set(np.flatnonzero(on)) == set(fib) | set(free)
    else:
        assert "fiber_free" not in mesh.point_sets
        assert set(np.flatnonzero(on)) == set(fib)
    faces = np.sort(mesh.cells[:, bk.HEX_FACES].reshape(-1, 4), axis=1)
    uniq, count = np.unique(faces, axis=0, return_counts=True)
    assert np.all(count <= 2)
    planes = np.zeros(mesh.n_points, dtype=bool)
    for name in ("sym_x", "sym_y", "sym_z", "face_x", "face_y", "face_z", "fiber", "fiber_free"):
        planes[mesh.point_sets.get(name, [])] = True
    assert planes[uniq[count == 1]].all(axis=1).all()
    assert info["min_jacobian"] > 0 and info["min_scaled_jacobian"] > 0.5
    assert info["fiber"] == "capped"


@pytest.mark.parametrize("arrangement", list(CAPPED))
def test_capped_gel_volume_converges_to_the_exact_one(arrangement):
    """Cell minus its fiber octants: hex8 at second order, hex27 far more accurate."""
    kw = dict(d=10, l=30, L_over_l=1.5, D_over_d=2.0, **CAPPED[arrangement])
    err = [abs((i := build(element="hex8", refine=m, **kw).info)["gel_volume"] / i["gel_volume_exact"] - 1)
           for m in (1, 2, 4)]
    assert 1.8 < math.log2(err[1] / err[2]) < 2.2
    info = build(element="hex27", refine=2, **kw).info
    assert abs(info["gel_volume"] / info["gel_volume_exact"] - 1) < err[2] / 100


def test_capped_fiber_fraction_and_spacing():
    """The capped fiber's volume pi d^2/4 (l - d) + pi d^3/6 per cell length L over the area per
    fiber; the fraction can be given instead of D and is reported back."""
    v = math.pi * 100 / 4 * 20 + math.pi * 1000 / 6
    for packing, area in (("square", lambda D: D * D), ("hexagonal", lambda D: SQ3 * D * D / 2)):
        D = spacing_for_fraction(packing, 0.1, 10.0, 30.0, 45.0)
        assert v / 45.0 / area(D) == pytest.approx(0.1, rel=1e-14)
        assert fiber_fraction(packing, D, 10.0, 30.0, 45.0) == pytest.approx(0.1, rel=1e-14)
        mesh = build(packing=packing, d=10, l=30, L=45, fiber_fraction=0.1, element="hex8")
        assert mesh.info["D"] == pytest.approx(D) and mesh.info["fiber_fraction"] == pytest.approx(0.1)


def test_staggered_cells_record_their_symmetry():
    """The cell, its mirror planes and periodic directions are in info (run.json gets them): the
    staggered square array needs x in [0, D] (x = D/2 is no mirror plane); the whole cell has
    none and is periodic along x, y and z."""
    sq = build(d=10, l=30, L_over_l=1.5, D_over_d=3.0, element="hex8", packing="square", stagger=True)
    assert sq.info["symmetry"] == {"cell": "[0, D] x [0, D/2] x [0, L/2]", "periodic": [],
                                   "mirror_planes": ["x = 0", "x = D", "y = 0", "y = D/2", "z = 0", "z = L/2"]}
    assert np.allclose(sq.points.max(axis=0), [30.0, 15.0, 22.5])
    hx = build(d=10, l=30, L_over_l=1.5, D_over_d=3.0, element="hex8", stagger=True)
    assert hx.info["symmetry"]["mirror_planes"] == ["x = 0", "x = D/2", "y = 0", "y = sqrt(3) D/2",
                                                   "z = 0", "z = L/2"]
    whole = build(d=10, l=30, L_over_l=1.5, D_over_d=3.0, element="hex8", packing="square",
                  stagger=True, part="whole")
    assert whole.info["symmetry"] == {"cell": "[-D, D] x [-D/2, D/2] x [-L/2, L/2]",
                                      "mirror_planes": [], "periodic": ["x", "y", "z"]}
    assert "periodic: x, y, z" in whole.info["symmetry_text"]
    # the second fiber's pieces sit at x = +-D, z = +-L/2
    free = whole.points[whole.point_sets["fiber_free"]]
    assert sorted(set(map(tuple, np.sign(free[:, [0, 2]]).astype(int)))) == [(-1, -1), (-1, 1), (1, -1), (1, 1)]


@pytest.mark.parametrize("kw, message", [
    (dict(l=30, L=45, stagger=0.3, part="quarter"), "stagger = 0.3 keeps no mirror plane across the fibers"),
    (dict(l=30, L=45, stagger=0.3, part="quarter"), 'use part = "z-periodic" (or auto), or "whole"'),
    (dict(l=30, L=45, stagger=1.5), "stagger must lie in [0, 1]"),
    (dict(l=30), "with l give exactly one of L (nm) or L_over_l (got neither)"),
    (dict(l=30, L=20), "L must be at least l"),
    (dict(L_over_l=1.5), "L_over_l = 1.5 needs the fiber length l"),
])
def test_bad_capped_input_is_refused_with_a_clear_message(kw, message):
    with pytest.raises(ValidationError) as err:
        Params(D_over_d=3.0, **kw)
    assert message in str(err.value), str(err.value)


def test_a_stagger_of_one_is_aligned_and_true_is_one_half():
    assert Params(D_over_d=3, l=30, L=45, stagger=1.0).offset() == 0.0
    assert Params(D_over_d=3, l=30, L=45, stagger=True).offset() == 0.5
    assert Params(D_over_d=3, l=30, L=45, stagger=0.5).offset() == 0.5


def test_a_cell_too_short_for_the_z_periodic_mesh_is_refused_before_building():
    """L - l below the inner box a cap needs (here 0.2 d): refused when validated, naming L and
    the bound; every
    stagger works once L is long enough, past s = 0.25 at L/l = 1.5 (l/d = 3) on stepped windows."""
    with pytest.raises(ValidationError, match=r"L must exceed l by at least 3\.75 nm for the z-periodic "
                                              r"cell \(got L = 32 nm, l = 30 nm, d = 10 nm, n_arc = 2\)"):
        Params(d=10, l=30, L=32, D_over_d=3.0, element="hex8", stagger=0.3)
    for s, stepped in ((0.2, False), (0.3, True), (0.45, True)):
        mesh = build(d=10, l=30, L_over_l=1.5, D_over_d=3.0, element="hex8", stagger=s)
        assert mesh.info["stepped"] is stepped


@pytest.mark.parametrize("element", ["hex8", "hex27"])
@pytest.mark.parametrize("packing", ["square", "hexagonal"])
@pytest.mark.parametrize("L_over_l, stagger, stepped", [(2.5, 0.3, False), (1.5, 0.45, True)],
                         ids=["box", "stepped"])
def test_z_periodic_cell_is_body_fitted_conforming_and_periodic(packing, element, L_over_l, stagger,
                                                                stepped):
    """Any stagger (0.3 of L at L/l = 2.5: one window [0, L]; 0.45 at L/l = 1.5: each column's
    window in its own gel gap): both fibers whole inside their columns, their nodes on the exact
    capsules, faces of one element only on the four mirror planes, the periodic faces or a fiber;
    every periodic face node has its image at +L e_z, and the cell is one period long over every
    (x, y) (its gel volume)."""
    mesh = build(d=10, l=20, L_over_l=L_over_l, D_over_d=2.5, element=element, refine=2,
                 packing=packing, stagger=stagger)
    info = mesh.info
    assert info["part"] == "z-periodic" and info["symmetry"]["periodic"] == ["z"]
    assert info["stepped"] is stepped
    starts = info["window_starts_z"]
    assert (starts[0] != starts[1]) is stepped
    D, L, r, z_c = info["D"], info["L"], 5.0, 5.0
    za, zb = info["fiber_centres_z"]
    assert zb - za == pytest.approx(stagger * L)
    second = np.array([D, 0.0, zb]) if packing == "square" else np.array([D / 2, SQ3 * D / 2, zb])
    dist_a = _capsule_distance(mesh.points, np.array([0.0, 0.0, za]), z_c)
    dist_b = _capsule_distance(mesh.points, second, z_c)
    fib, free = mesh.point_sets["fiber"], mesh.point_sets["fiber_free"]
    assert np.abs(dist_a[fib] - r).max() < 1e-12 * D and np.abs(dist_b[free] - r).max() < 1e-12 * D
    on = (np.abs(dist_a - r) < 1e-9 * D) | (np.abs(dist_b - r) < 1e-9 * D)
    assert set(np.flatnonzero(on)) == set(fib) | set(free)
    faces = np.sort(mesh.cells[:, bk.HEX_FACES].reshape(-1, 4), axis=1)
    uniq, count = np.unique(faces, axis=0, return_counts=True)
    assert np.all(count <= 2)
    planes = np.zeros(mesh.n_points, dtype=bool)
    for name in ("sym_x", "sym_y", "face_x", "face_y", "face_z-", "face_z+", "fiber", "fiber_free"):
        planes[mesh.point_sets[name]] = True
    assert planes[uniq[count == 1]].all(axis=1).all()
    pairs = mesh.periodic_pairs["z"]
    assert np.allclose(mesh.points[pairs[:, 1]] - mesh.points[pairs[:, 0]], [0, 0, L], atol=1e-12 * L)
    # the inner box is lower than wide (h < w) to keep the fibers apart along z: fiber-cell's bound
    assert info["min_jacobian"] > 0 and info["min_scaled_jacobian"] > 0.2
    assert abs(info["gel_volume"] / info["gel_volume_exact"] - 1) < (2e-3 if element == "hex8" else 1e-5)


@pytest.mark.parametrize("packing", ["square", "hexagonal"])
@pytest.mark.parametrize("L_over_l", [1.5, 2.0])
def test_z_periodic_cells_are_no_more_stretched_than_the_aligned_cell(packing, L_over_l):
    """At any stagger the z-periodic cell's elements are no more elongated (longest over shortest
    edge) than those of the aligned mirror cell of the same fiber: the other fiber's breaks must
    not leave one long element between two unrefined break points (the centres, the window's
    ends) along the fiber (the Fig. 6 fiber at D/d = 3.5)."""
    kw = dict(d=10.0, l=200.0, L_over_l=L_over_l, D_over_d=3.5, element="hex8", refine=1,
              packing=packing)
    aligned = build(stagger=0.0, **kw).info["max_aspect_ratio"]
    for s in (0.1, 0.2, 0.3, 0.4):
        info = build(stagger=s, **kw).info
        assert info["part"] == "z-periodic"
        assert info["max_aspect_ratio"] <= aligned * (1 + 1e-9), (s, info["max_aspect_ratio"], aligned)


@pytest.mark.parametrize("element", ["hex8", "hex27"])
@pytest.mark.parametrize("packing", ["square", "hexagonal"])
def test_the_capped_estimate_counts_what_the_mesher_builds(packing, element):
    """The size check's estimate reads the columns' node lines only: it gives the built mesh's
    cells exactly and bounds its nodes, on the mirror cells (s = 0, 1/2, and the whole cell) and
    the z-periodic cell (other s, four half columns; one window or stepped ones)."""
    for s, part, refine in ((0.0, "auto", 2), (0.5, "auto", 1), (0.5, "whole", 1), (0.1, "auto", 1),
                            (0.2, "auto", 2), (0.0, "z-periodic", 1), (0.35, "auto", 2),
                            (0.5, "z-periodic", 1), (0.2, "whole", 1), (0.35, "whole", 1)):
        cell = PackedCell(Params(d=10, l=30, L_over_l=1.5, D_over_d=3.0, element=element, packing=packing,
                                 stagger=s, part=part, refine=refine))
        est, mesh = cell.estimate(), cell.build()
        assert est["cells"] == mesh.n_cells, (s, part)
        assert mesh.n_points <= est["points"] <= 3 * mesh.n_points, (s, part)
        assert est["nodes_per_cell"] == mesh.nodes_per_cell


@pytest.mark.parametrize("packing", ["square", "hexagonal"])
@pytest.mark.parametrize("L_over_l, stagger", [(2.5, 0.3), (1.5, 0.45)], ids=["box", "stepped"])
def test_whole_cell_at_any_stagger_is_the_mirrored_z_periodic_cell(packing, L_over_l, stagger):
    """part = "whole" at a stagger other than 0 and 1/2: the z-periodic cell mirrored across
    x = 0 and y = 0, no mirror plane left; periodic pairs along x and y are the cell's widths
    apart, along z one period L (stepped faces too); the first fiber whole at the axis, the
    second in pieces at the cell's edges (square: x = +-D; hexagonal: the four corners)."""
    kw = dict(d=10, l=20, L_over_l=L_over_l, D_over_d=2.5, element="hex8", packing=packing,
              stagger=stagger)
    cell, whole = build(**kw), build(part="whole", **kw)
    D, L = cell.info["D"], cell.info["L"]
    width = [2 * D, D] if packing == "square" else [D, SQ3 * D]
    assert whole.n_cells == 4 * cell.n_cells
    assert whole.info["gel_volume"] == pytest.approx(4 * cell.info["gel_volume"], rel=1e-12)
    assert whole.info["symmetry"]["mirror_planes"] == [] and whole.info["symmetry"]["periodic"] == ["x", "y", "z"]
    assert whole.info["part"] == "whole" and whole.info["stepped"] is cell.info["stepped"]
    for axis, c, period in ((0, "x", width[0]), (1, "y", width[1]), (2, "z", L)):
        pairs = whole.periodic_pairs[c]
        shift = whole.points[pairs[:, 1]] - whole.points[pairs[:, 0]]
        assert np.allclose(shift[:, axis], period, rtol=0, atol=1e-12 * L)
        assert np.allclose(np.delete(shift, axis, axis=1), 0, rtol=0, atol=1e-12 * L)
    first = whole.points[whole.point_sets["fiber"]]
    assert np.all(np.hypot(first[:, 0], first[:, 1]) <= 5.0 * (1 + 1e-9))
    free = whole.points[whole.point_sets["fiber_free"]]
    centres = [(-D, 0.0), (D, 0.0)] if packing == "square" else \
        [(i * D / 2, j * SQ3 * D / 2) for i in (-1, 1) for j in (-1, 1)]
    near = np.array([np.hypot(free[:, 0] - x, free[:, 1] - y) <= 5.0 * (1 + 1e-9) for x, y in centres])
    assert near.any(axis=0).all() and near.any(axis=1).all()     # every piece at one edge, each edge one
