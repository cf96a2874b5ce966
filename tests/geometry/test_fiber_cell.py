"""fiber-cell geometry: parameters, body fitting, sets, quality, volume convergence, mirroring."""

import itertools
import math

import numpy as np
import pytest
from pydantic import ValidationError

from gelkit_builtins.geometry import blocks as bk
from gelkit_builtins.geometry.fiber_cell import FiberCell, Params, gel_volume_exact
from gelkit_builtins.geometry.quality import cell_volumes, quality

THROUGH = dict(d=10, l=30, L=30, D=40)                   # paper Fig. 5
CAPPED = dict(d=10, l_over_d=4, L_over_l=1.5, D_over_d=3)


def build(**kw):
    return FiberCell(Params(**kw)).build()


# ---------------------------------------------------------------- parameters

@pytest.mark.parametrize("kw, message", [
    (dict(l=30, L=30, D=8), "D must be larger than d (got D = 8, d = 10)"),
    (dict(l=30, L=20, D=40), "L must be at least l (got L = 20, l = 30)"),
    (dict(l=5, L=20, D=40), "l must be at least d (got l = 5, d = 10)"),
    (dict(l=30, l_over_d=3, L=30, D=40), "exactly one of l (nm) or l_over_d (got both)"),
    (dict(L=30, D=40), "exactly one of l (nm) or l_over_d (got neither)"),
    (dict(l=30, L_over_l=1, D_over_d=0.5), "D must be larger than d"),
])
def test_invalid_geometry_is_refused_with_a_clear_message(kw, message):
    with pytest.raises(ValidationError) as err:
        Params(**kw)
    assert message in str(err.value), str(err.value)


def test_unknown_keys_and_bad_choices_are_refused():
    with pytest.raises(ValidationError):
        Params(**THROUGH, nope=1)
    with pytest.raises(ValidationError):
        Params(**THROUGH, element="tet4")
    with pytest.raises(ValidationError):
        Params(**THROUGH, level=-1)


def test_lengths_and_ratios_describe_the_same_cell():
    a = Params(d=10, l=200, L=300, D=40).lengths()
    b = Params(d=10, l_over_d=20, L_over_l=1.5, D_over_d=4).lengths()
    assert a == pytest.approx(b)


def test_fiber_shape_is_chosen_from_the_geometry():
    through, capped = build(**THROUGH, element="hex8"), build(**CAPPED, element="hex8")
    assert through.info["fiber"] == "through" and capped.info["fiber"] == "capped"
    z = through.points[:, 2]
    assert np.unique(np.round(z, 9)).tolist() == [0.0, 15.0]          # one layer along z
    assert len(np.unique(np.round(build(**THROUGH, element="hex8", n_fiber=3).points[:, 2],
                                  9))) == 4
    for key in ("D", "L", "d", "l", "part", "fiber", "element", "level",
                "min_scaled_jacobian", "max_aspect_ratio", "gel_volume_exact"):
        assert key in capped.info
    assert capped.info["part"] == "eighth"


def test_vtk_node_order_matches_vtk():
    vtk = pytest.importorskip("vtk")
    for cell, abc in ((vtk.vtkHexahedron(), bk.HEX8_ABC),
                      (vtk.vtkTriQuadraticHexahedron(), bk.HEX27_ABC)):
        pc = np.array(cell.GetParametricCoords()).reshape(-1, 3)[:len(abc)]
        np.testing.assert_array_equal(pc * abc.max(), abc)
    hexa = vtk.vtkHexahedron()
    faces = [[hexa.GetFaceArray(f)[i] for i in range(4)] for f in range(6)]
    assert faces == bk.HEX_FACES.tolist()


# ---------------------------------------------------------------- body fitting and sets

def fiber_distance(points, d, l, L):
    """Distance of points from the fiber surface (cylinder, or cylinder with caps)."""
    r = d / 2
    rad = np.hypot(points[:, 0], points[:, 1])
    if math.isclose(L, l):
        return np.abs(rad - r)
    zc = (l - d) / 2
    dz = np.maximum(np.abs(points[:, 2]) - zc, 0)
    return np.abs(np.hypot(rad, dz) - r)


@pytest.mark.parametrize("element, part, geometry", list(itertools.product(
    ["hex8", "hex27"], ["eighth", "whole"],
    [THROUGH, CAPPED, dict(d=10, l=10, L=25, D=16)])))         # the last one: a sphere, l = d
def test_fiber_nodes_lie_on_the_exact_surface(element, part, geometry):
    m = build(**geometry, element=element, part=part, level=1)
    D, L, d, l = (m.info[k] for k in "DLdl")
    fiber = m.point_sets["fiber"]
    assert np.abs(fiber_distance(m.points[fiber], d, l, L)).max() < 1e-12 * D
    others = np.setdiff1d(np.arange(m.n_points), fiber)
    assert fiber_distance(m.points[others], d, l, L).min() > 1e-3 * d
    # every node of a face on the fiber (hex27: mid-edge and mid-face too) is a fiber node
    faces = m.cell_sets["fiber"]
    assert len(faces) > 0
    abc = bk.HEX27_ABC if element == "hex27" else bk.HEX8_ABC
    p = abc.max()
    axis, side = faces[:, 1] // 2, (faces[:, 1] % 2) * p
    on_face = abc.T[axis] == side[:, None]                       # (n_faces, nodes per cell)
    nodes = m.cells[faces[:, 0]][on_face]
    assert np.isin(nodes, fiber).all()


@pytest.mark.parametrize("part", ["eighth", "whole"])
def test_planar_sets_and_watertight_boundary(part):
    m = build(**CAPPED, element="hex8", part=part, level=1)
    D, L = m.info["D"], m.info["L"]
    lo = 0.0 if part == "eighth" else -D / 2
    names = ({"sym_x": (0, 0), "sym_y": (1, 0), "sym_z": (2, 0), "face_x": (0, D / 2),
              "face_y": (1, D / 2), "face_z": (2, L / 2)} if part == "eighth" else
             {f"face_{a}{s}": (i, v * (D / 2 if a != "z" else L / 2))
              for i, a in enumerate("xyz") for s, v in (("-", -1), ("+", 1))})
    for name, (axis, value) in names.items():
        pts = m.points[m.point_sets[name]]
        assert np.all(pts[:, axis] == value), name
        n_on = np.sum(m.points[:, axis] == value)
        assert n_on == len(pts), name
    assert m.points[:, :2].min() == lo
    # faces seen once are exactly the faces of the named face sets (no cracks between blocks)
    corners = np.sort(m.cells[:, bk.HEX_FACES].reshape(-1, 4), axis=1)
    _, counts = np.unique(corners, axis=0, return_counts=True)
    assert counts.max() == 2
    n_boundary = sum(len(f) for f in m.cell_sets.values())
    assert np.sum(counts == 1) == n_boundary


def test_symmetric_eighth_mirrored_gives_the_whole_cell():
    eighth = build(**CAPPED, element="hex27", part="eighth")
    whole = build(**CAPPED, element="hex27", part="whole")
    mirrored = np.concatenate([eighth.points * s for s in itertools.product((1, -1), repeat=3)])
    key = lambda p: np.unique(np.round(p, 9) + 0.0, axis=0)  # noqa: E731
    np.testing.assert_array_equal(key(mirrored), key(whole.points))
    assert whole.n_cells == 8 * eighth.n_cells
    assert len(whole.point_sets["face_x+"]) == len(whole.point_sets["face_x-"])


@pytest.mark.parametrize("geometry", [THROUGH, CAPPED])
def test_periodic_pairs_coincide_after_a_lattice_shift(geometry):
    m = build(**geometry, element="hex27", part="whole")
    D, L = m.info["D"], m.info["L"]
    for axis, a in enumerate("xyz"):
        pairs = m.periodic_pairs[a]
        shift = np.zeros(3)
        shift[axis] = L if a == "z" else D
        np.testing.assert_allclose(m.points[pairs[:, 0]] + shift, m.points[pairs[:, 1]],
                                   atol=1e-12 * D, rtol=0)
        assert set(pairs[:, 0]) == set(m.point_sets[f"face_{a}-"])
        assert set(pairs[:, 1]) == set(m.point_sets[f"face_{a}+"])


# ---------------------------------------------------------------- quality and volume

GRID = list(itertools.product([1.2, 2, 5, 20], [1, 1.05, 2, 3], [2, 10, 100]))


@pytest.mark.parametrize("element", ["hex8", "hex27"])
def test_positive_jacobians_and_scaled_jacobian_over_the_paper_range(element):
    worst = 1.0
    for D_over_d, L_over_l, l_over_d in GRID:
        m = build(d=10, D_over_d=D_over_d, L_over_l=L_over_l, l_over_d=l_over_d,
                  element=element)
        assert m.info["min_jacobian"] > 0
        worst = min(worst, m.info["min_scaled_jacobian"])
        assert m.info["min_scaled_jacobian"] > 0.2, (D_over_d, L_over_l, l_over_d)
        assert np.isfinite(m.info["max_aspect_ratio"])
    assert worst < 0.6                     # the grid does reach the harder cells


def test_quality_of_a_unit_cube_and_a_sheared_one():
    cube = np.array(bk.HEX8_ABC, dtype=float)
    q = quality(cube, np.arange(8)[None])
    assert q["min_scaled_jacobian"] == pytest.approx(1) and q["volume"] == pytest.approx(1)
    sheared = cube.copy()
    sheared[:, 0] += sheared[:, 2]                                # 45 degree shear
    q = quality(sheared, np.arange(8)[None])
    assert q["min_scaled_jacobian"] == pytest.approx(math.sqrt(0.5))
    assert q["max_aspect_ratio"] == pytest.approx(math.sqrt(2))


def observed_orders(geometry, element, levels):
    errors, sizes = [], []
    for level in levels:
        m = build(**geometry, element=element, level=level)
        exact = m.info["gel_volume_exact"]
        assert exact == pytest.approx(gel_volume_exact(*(m.info[k] for k in "DLdl")) / 8)
        errors.append(abs(cell_volumes(m.points, m.cells).sum() / exact - 1))
        sizes.append(0.5 ** level)
    return np.diff(np.log(errors)) / np.diff(np.log(sizes)), errors


@pytest.mark.parametrize("geometry", [THROUGH, CAPPED])
def test_gel_volume_converges_at_second_order_with_hex8(geometry):
    orders, _ = observed_orders(geometry, "hex8", [0, 1, 2])
    assert orders == pytest.approx(2, abs=0.1)


@pytest.mark.parametrize("geometry", [THROUGH, CAPPED])
def test_gel_volume_converges_much_faster_with_curved_hex27(geometry):
    orders, errors = observed_orders(geometry, "hex27", [0, 1, 2])
    assert orders.min() > 3.7
    assert errors[-1] < 1e-7


def test_each_level_halves_the_elements():
    m0, m1 = (build(**CAPPED, element="hex8", level=k) for k in (0, 1))
    assert m1.n_cells == 8 * m0.n_cells
    t0, t1 = (build(**THROUGH, element="hex8", level=k) for k in (0, 1))
    assert t1.n_cells == 4 * t0.n_cells                  # still one layer along z
    assert np.isin(np.round(m0.points, 9), np.round(m1.points, 9)).all()


def _contains_rows(fine, coarse, tol=1e-9):
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(fine).query(coarse)
    return bool(dist.max() < tol)


def test_refine_splits_every_level_0_element_m_ways():
    """refine = 2**k is level k exactly; refine = 3 has 27x the cells and its nodes contain the
    level-0 nodes (geometric gradings refined by their m-th root nest), but not level 1's."""
    m0, m1, m3 = (build(**CAPPED, element="hex8", **kw)
                  for kw in ({}, dict(level=1), dict(refine=3)))
    r2 = build(**CAPPED, element="hex8", refine=2)
    np.testing.assert_array_equal(r2.points, m1.points)
    np.testing.assert_array_equal(r2.cells, m1.cells)
    assert m3.n_cells == 27 * m0.n_cells and m3.info["refine"] == 3 and m1.info["refine"] == 2
    assert _contains_rows(m3.points, m0.points) and _contains_rows(m1.points, m0.points)
    assert not _contains_rows(m3.points, m1.points)
    t0, t3 = (build(**THROUGH, element="hex8", **kw) for kw in ({}, dict(refine=3)))
    assert t3.n_cells == 9 * t0.n_cells                  # one layer along z at every refinement


def test_refine_factors_converge_the_volume_at_the_element_order():
    errors = []
    for m in (1, 2, 3):
        mesh = build(**CAPPED, element="hex8", refine=m)
        errors.append(abs(cell_volumes(mesh.points, mesh.cells).sum() / mesh.info["gel_volume_exact"] - 1))
    orders = np.diff(np.log(errors)) / np.diff(np.log([1, 1 / 2, 1 / 3]))
    assert orders == pytest.approx(2, abs=0.15)


def test_a_fixed_n_out_keeps_one_layout_across_a_D_sweep():
    """By default the outer layer gains an element where it passes 1.5 inner-box spacings
    (D/d = 3.5 for d = 10 nm): A(D) jumps there by the discretisation error. n_out fixes the
    count, and the mesh then moves continuously with D."""
    def mesh(D_over_d, **kw):
        return build(d=10, l=200, L_over_l=1.5, D_over_d=D_over_d, element="hex8", **kw)

    assert [mesh(x).info["counts"]["n_out"] for x in (3.49, 3.51)] == [1, 2]
    a, b = (mesh(x, n_out=2) for x in (3.5, 3.5 + 1e-6))
    assert a.info["counts"]["n_out"] == b.info["counts"]["n_out"] == 2
    assert a.points.shape == b.points.shape and np.abs(a.points - b.points).max() < 1e-4
    assert mesh(2.0, n_out=2).info["counts"]["n_out"] == 0     # no outer layer at D <= 2.5 d
    with pytest.raises(ValidationError):
        Params(**THROUGH, n_out=0)


def test_level_and_refine_together_are_refused():
    with pytest.raises(ValidationError, match="give level or refine, not both"):
        Params(**THROUGH, level=1, refine=3)
    with pytest.raises(ValidationError):
        Params(**THROUGH, refine=0)


def test_overrides_change_the_counts():
    base = build(**CAPPED, element="hex8")
    more = build(**CAPPED, element="hex8", n_gap=4, n_fiber=5, n_arc=3, grading=3.0)
    c = more.info["counts"]
    assert (c["n_gap"], c["n_cyl"], c["n_arc"]) == (4, 5, 3)
    assert c["grading_ratio"] == pytest.approx(3.0 ** (1 / 3))
    assert more.n_cells > base.n_cells and more.info["min_jacobian"] > 0



@pytest.mark.parametrize("L_over_l, D_over_d, layers", [(1.1, 10.0, (2, 2)), (1.02, 6.0, (2, 0))])
def test_the_end_gap_column_is_the_top_cap_block_rays_then_the_top_layer(L_over_l, D_over_d, layers):
    """The axis from the cap's pole (z = l/2) to the end plane (z = L/2) of the Fig. 6 cases' mesh
    (hex27 refine 2 of n_arc = 1, n_fiber = 3): the top cap block's n_gap graded rays up to the
    inner box's top z_c + h, then the Cartesian top layer's n_top elements (none when the box's top
    is the end plane). Counted from the built mesh's corner nodes on the axis (the README's end-gap
    paragraphs quote these layers); refine 1's axis nodes are refine 2's every other one."""
    def axis_z(refine):
        mesh = build(d=10, l=200, L_over_l=L_over_l, D_over_d=D_over_d, element="hex27", n_arc=1,
                     n_fiber=3, refine=refine)
        corners = np.unique(mesh.cells[:, :8])
        on_axis = corners[np.hypot(*mesh.points[corners, :2].T) < 1e-9]
        z = np.unique(np.round(mesh.points[on_axis, 2], 9))
        return mesh, z[z >= 100.0 - 1e-9]

    mesh, z = axis_z(2)
    c = mesh.info["counts"]
    assert (c["n_gap"], c["n_top"]) == layers
    assert len(z) - 1 == c["n_gap"] + c["n_top"]
    assert z[0] == pytest.approx(100.0) and z[-1] == pytest.approx(100.0 * L_over_l)
    zc, h = 95.0, min(10.0, 100.0 * L_over_l - 95.0)       # z_c = (l - d)/2, h = min(w, L/2 - z_c)
    np.testing.assert_allclose(z[c["n_gap"]], zc + h)          # the rays end on the box's top
    rays = np.diff(z[: c["n_gap"] + 1])
    np.testing.assert_allclose(rays[1:] / rays[:-1], c["grading_ratio"])
    _, z1 = axis_z(1)
    np.testing.assert_allclose(z[::2], z1)


# ---------------------------------------------------------------- meshed (elastic) fiber

ELASTIC = {"kind": "neo-hookean", "contrast": 1e3}
SPHERE = dict(d=10, l=10, L=25, D=16)


def test_rigid_fiber_is_the_default_and_leaves_the_interior_empty():
    rigid = build(**CAPPED, element="hex8")
    assert rigid.info["fiber_material"] == "rigid" and "fiber_body" not in rigid.cell_sets
    elastic = build(**CAPPED, element="hex8", fiber=ELASTIC)
    assert elastic.info["fiber_material"] == {"kind": "neo-hookean", "contrast": 1e3, "nu": 0.3}
    gel = np.setdiff1d(np.arange(elastic.n_cells), elastic.cell_sets["fiber_body"])
    # the gel mesh is unchanged, cell for cell and node for node
    np.testing.assert_array_equal(elastic.points[elastic.cells[gel]], rigid.points[rigid.cells])
    assert elastic.info["counts"]["n_core"] == 1 and rigid.info["counts"]["n_core"] == 0
    more = build(**CAPPED, element="hex8", fiber=ELASTIC, n_core=3)
    assert more.info["counts"]["n_core"] == 3
    assert len(more.cell_sets["fiber_body"]) > len(elastic.cell_sets["fiber_body"])
    assert more.n_cells - len(more.cell_sets["fiber_body"]) == rigid.n_cells


@pytest.mark.parametrize("fiber, message", [
    ("elastic", 'must be "rigid" or a table naming a solid-material plugin'),
    ({"kind": "steel"}, "unknown material 'steel'"),
    ({"kind": "neo-hookean"}, "neo-hookean.contrast: required"),
    ({"kind": "neo-hookean", "contrast": -1}, "neo-hookean.contrast: must satisfy 0 < contrast"),
    ({"kind": "neo-hookean", "contrast": 10, "nu": 0.5}, "neo-hookean.nu: must satisfy -1 < nu < 0.5 (got 0.5)"),
])
def test_a_bad_fiber_material_is_refused_naming_the_field(fiber, message):
    with pytest.raises(ValidationError) as err:
        Params(**THROUGH, fiber=fiber)
    assert message in str(err.value), str(err.value)


@pytest.mark.parametrize("element, part, geometry", list(itertools.product(
    ["hex8", "hex27"], ["eighth", "whole"], [THROUGH, CAPPED, SPHERE])))
def test_meshed_fiber_conforms_to_the_gel_and_fills_its_exact_surface(element, part, geometry):
    m = build(**geometry, element=element, part=part, level=1, fiber=ELASTIC)
    D, L, d, l = (m.info[k] for k in "DLdl")
    body = m.cell_sets["fiber_body"]
    inside = np.zeros(m.n_cells, dtype=bool)
    inside[body] = True
    # every node of a fiber cell is inside the fiber or on its exact surface
    r, zc = d / 2, (l - d) / 2
    pts = m.points[np.unique(m.cells[body])]
    rad, dz = np.hypot(pts[:, 0], pts[:, 1]), np.maximum(np.abs(pts[:, 2]) - zc, 0)
    assert (np.hypot(rad, dz) if geometry is not THROUGH else rad).max() < r * (1 + 1e-12)
    # the gel's fiber faces are shared with fiber cells, node for node (hex27: mid-nodes too)
    key = lambda cells: np.sort(cells[:, bk.HEX_FACES].reshape(-1, 4), axis=1)  # noqa: E731
    gel_faces = key(m.cells[m.cell_sets["fiber"][:, 0]])
    gel_faces = gel_faces.reshape(len(m.cell_sets["fiber"]), 6, 4)[
        np.arange(len(m.cell_sets["fiber"])), m.cell_sets["fiber"][:, 1]]
    fiber_faces = key(m.cells[body])
    assert np.isin(gel_faces.view([("", gel_faces.dtype)] * 4),
                   fiber_faces.view([("", fiber_faces.dtype)] * 4)).all()
    assert np.isin(np.unique(gel_faces), m.point_sets["fiber"]).all()
    # no crack anywhere: faces seen once are exactly the outer planes' faces
    _, counts = np.unique(key(m.cells), axis=0, return_counts=True)
    assert counts.max() == 2
    outer = sum(len(f) for name, f in m.cell_sets.items() if name.startswith(("face_", "sym_")))
    assert np.sum(counts == 1) == outer
    # gel and fiber tile the box: their volumes add up to D^2 L exactly (planar outer faces)
    vol = cell_volumes(m.points, m.cells)
    box = D * D * L / (1 if part == "whole" else 8)
    assert vol.sum() == pytest.approx(box, rel=1e-12)
    assert vol[~inside].sum() == pytest.approx(m.info["gel_volume"], rel=1e-14)
    assert m.info["min_jacobian"] > 0 and m.info["min_scaled_jacobian"] > 0.2


@pytest.mark.parametrize("element", ["hex8", "hex27"])
def test_meshed_fiber_keeps_the_quality_bound_over_the_paper_range(element):
    for D_over_d, L_over_l, l_over_d in GRID[::2]:
        m = build(d=10, D_over_d=D_over_d, L_over_l=L_over_l, l_over_d=l_over_d,
                  element=element, fiber=ELASTIC)
        q = quality(m.points, m.cells[m.cell_sets["fiber_body"]])
        assert q["min_jacobian"] > 0
        assert q["min_scaled_jacobian"] > 0.3, (D_over_d, L_over_l, l_over_d)


@pytest.mark.parametrize("geometry", [THROUGH, CAPPED])
def test_fiber_volume_converges_at_the_element_order(geometry):
    for element, order in (("hex8", 2.0), ("hex27", 4.0)):
        errors = []
        for level in (0, 1, 2):
            m = build(**geometry, element=element, level=level, fiber=ELASTIC)
            errors.append(abs(m.info["fiber_volume"] / m.info["fiber_volume_exact"] - 1))
        orders = -np.diff(np.log2(errors))
        assert orders.min() > order - 0.3, (element, orders)
