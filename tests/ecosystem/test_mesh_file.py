"""The ``mesh-file`` geometry: a gelkit mesh written by ``gelkit mesh`` (VTU, Gmsh) and read back
solves to the built-in geometry's alpha_perp; mismatched periodic faces are refused with exit 2."""

import json

import numpy as np
import pytest

from .conftest import cell_case, run_cli

meshio = pytest.importorskip("meshio")
pytest.importorskip("vtk")


def _mesh_file_case(tmp_path, file, extra="", part="eighth", name="case.toml"):
    """The small cell case with a ``mesh-file`` geometry reading ``file``."""
    return cell_case(tmp_path, part, name=name, geometry=f"""
        [geometry]
        kind = "mesh-file"
        file = "{file}"
        {extra}
        """)


def _alpha_perp(run):
    return json.loads((run / "run.json").read_text())["summary"]["alpha_perp"]


@pytest.mark.parametrize("part, suffix", [("whole", ".msh"), ("eighth", ".vtu")])
def test_mesh_file_round_trip_gives_the_built_in_alpha_perp(tmp_path, solved, part, suffix):
    built_in = cell_case(tmp_path, part, name="builtin.toml")       # the case ``solved`` ran
    mesh = tmp_path / f"cell{suffix}"
    res = run_cli("mesh", built_in, "--out", mesh)
    assert res.exit_code == 0, res.output
    from_file = _mesh_file_case(tmp_path, mesh, f'part = "{part}"', part, name="file.toml")
    res = run_cli("run", from_file, "--out", tmp_path / "file", "--quiet")
    assert res.exit_code == 0, res.output
    a, b = _alpha_perp(solved[part]), _alpha_perp(tmp_path / "file")
    assert a < 0.99                                  # the fiber holds the gel: a real contraction
    assert b == pytest.approx(a, abs=1e-10)


def test_gelkit_mesh_writes_xdmf_and_gmsh_with_the_sets(tmp_path):
    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params

    case = cell_case(tmp_path, "whole")
    ref = FiberCell(Params(d=10, l_over_d=2, L_over_l=1.5, D_over_d=2, element="hex8", part="whole")).build()
    for suffix in (".msh", ".xdmf"):
        res = run_cli("mesh", case, "--out", tmp_path / f"m{suffix}")
        assert res.exit_code == 0, res.output
    g = meshio.read(tmp_path / "m.msh")
    np.testing.assert_array_equal(g.points, ref.points)
    np.testing.assert_array_equal(g.cells[0].data, ref.cells)
    assert set(np.flatnonzero(g.point_data["set_fiber"])) == set(ref.point_sets["fiber"])
    with meshio.xdmf.TimeSeriesReader(tmp_path / "m.xdmf") as r:
        points, cells = r.read_points_cells()
        _t, pd, _cd = r.read_data(0)
    np.testing.assert_array_equal(cells[0].data, ref.cells)
    assert set(np.flatnonzero(pd["set_face_x+"])) == set(ref.point_sets["face_x+"])
    res = run_cli("mesh", case, "--out", tmp_path / "m.stl")
    assert res.exit_code == 2 and "unknown mesh format '.stl'" in res.output


def test_gelkit_mesh_help_shows_the_geometry_section_name():
    res = run_cli("mesh", "--help")
    assert "[geometry] section" in res.output


def _whole_mesh_file(tmp_path, shift=None):
    from gelkit.meshio_io import to_meshio
    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params

    mesh = FiberCell(Params(d=10, l_over_d=2, L_over_l=1.5, D_over_d=2, element="hex8", part="whole")).build()
    m = to_meshio(mesh)
    if shift is not None:
        node = mesh.point_sets["face_x+"][len(mesh.point_sets["face_x+"]) // 2]
        m.points[node] += shift
    path = tmp_path / "user.vtu"
    m.write(path)
    return path, mesh


def test_mismatched_periodic_faces_are_refused_with_the_mismatch(tmp_path):
    path, _ = _whole_mesh_file(tmp_path, shift=[0.0, 0.3, 0.0])
    res = run_cli("run", _mesh_file_case(tmp_path, path), "--out", tmp_path / "out")
    assert res.exit_code == 2, res.output
    assert "periodic faces along x do not match" in res.output
    assert "0.3 nm away" in res.output and "1 of" in res.output
    assert not (tmp_path / "out").exists()


def test_missing_node_set_names_what_the_file_has(tmp_path):
    path, _ = _whole_mesh_file(tmp_path)
    res = run_cli("validate", _mesh_file_case(tmp_path, path, 'faces = { "face_y-" = "bottom" }'))
    assert res.exit_code == 2
    assert "no node set 'bottom'" in res.output and "set_face_y-" in res.output


def test_periodic_pairs_match_the_generators_exact_pairs(tmp_path):
    from gelkit_builtins.geometry.mesh_file import MeshFile, Params

    path, ref = _whole_mesh_file(tmp_path)
    mesh = MeshFile(Params(file=str(path))).build()
    for a in "xyz":
        assert {tuple(p) for p in mesh.periodic_pairs[a]} == {tuple(p) for p in ref.periodic_pairs[a]}
    assert mesh.info["fiber"] == "capped" and mesh.info["D"] == pytest.approx(20.0)


def test_missing_file_and_non_hexahedral_mesh_are_refused(tmp_path):
    res = run_cli("validate", _mesh_file_case(tmp_path, tmp_path / "nowhere.msh"))
    assert res.exit_code == 2 and "geometry" in res.output and "no such mesh file" in res.output
    tets = tmp_path / "tets.vtu"
    meshio.Mesh(np.eye(4, 3), [("tetra", np.array([[0, 1, 2, 3]]))]).write(tets)
    res = run_cli("validate", _mesh_file_case(tmp_path, tets))
    assert res.exit_code == 2 and "needs one block of hexahedra" in res.output and "tetra (1)" in res.output


def test_xdmf_lands_beside_its_name_not_in_the_working_folder(tmp_path, monkeypatch):
    """meshio 5.3 opens NAME.h5 in the working folder; gelkit writes it beside NAME.xdmf."""
    from gelkit.meshio_io import write_mesh
    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params

    mesh = FiberCell(Params(d=10, l_over_d=2, L_over_l=1.5, D_over_d=2, element="hex8")).build()
    (tmp_path / "cwd").mkdir()
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    write_mesh(mesh, tmp_path / "out" / "m.xdmf")
    assert list((tmp_path / "cwd").iterdir()) == []
    assert {p.name for p in (tmp_path / "out").iterdir()} <= {"m.xdmf", "m.h5"}
    with meshio.xdmf.TimeSeriesReader(tmp_path / "out" / "m.xdmf") as r:
        points, _ = r.read_points_cells()
    np.testing.assert_array_equal(points, mesh.points)
