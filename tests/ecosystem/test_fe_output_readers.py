"""FE output that other tools read: meshio reads every VTU, the time axis is the stimulus, stresses
carry units and the scaled stress, the displacement and stress are ParaView's active vector and
tensor, and the whole cell written from an eighth is its exact mirror image."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

meshio = pytest.importorskip("meshio")
vtk = pytest.importorskip("vtk")

from gelkit.vtkio import read_vtu, read_vtu_field_data  # noqa: E402


def _steps(run):
    root = ET.parse(run / "c.pvd").getroot()
    return [(float(d.get("timestep")), run / d.get("file")) for d in root.iter("DataSet")]


@pytest.mark.parametrize("key", ["eighth_as_whole", "eighth", "whole"])
def test_meshio_reads_every_vtu_with_its_fields(solved, key):
    steps = _steps(solved[key])
    assert len(steps) >= 2
    for t, vtu in steps:
        m = meshio.read(vtu)
        assert m.cells[0].type == "hexahedron"
        assert m.point_data["displacement"].shape == (len(m.points), 3)
        assert m.cell_data["cauchy_stress"][0].shape[1] == 9
        assert m.field_data["TimeValue"][0] == t            # the PVD time is the step's stimulus
        assert m.field_data["stimulus_chi"][0] == t
        meta = json.loads(bytes(m.field_data["gelkit_metadata"].astype(np.uint8)))
        assert meta["time_axis"] == "stimulus chi (dimensionless)" and meta["stimulus"] == "chi"
        assert meta["units"]["cauchy_stress"] == "kT/v"
        assert meta["part"] == ("whole" if key != "eighth" else "eighth")
        assert m.field_data["part_code"][0] == (1 if key != "eighth" else 0)
    assert "timestep = stimulus chi" in (solved[key] / "c.pvd").read_text()


def test_scaled_stress_is_sigma_over_nv_vm(solved):
    fd = read_vtu_field_data(_steps(solved["eighth"])[-1][1])
    back = read_vtu(_steps(solved["eighth"])[-1][1])
    nv_vm = fd["nv_vm"][0]
    assert nv_vm == 1e-4                                   # the cell scene's default Nv/V_m
    np.testing.assert_allclose(back.cell_data["cauchy_stress_over_nv_vm"],
                               back.cell_data["cauchy_stress"] / nv_vm, rtol=1e-14)
    np.testing.assert_allclose(back.cell_data["sigma_zz"], back.cell_data["cauchy_stress"][:, 8], rtol=0)


def test_displacement_and_stress_are_the_active_vector_and_tensor(solved):
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(_steps(solved["eighth"])[-1][1]))
    reader.Update()
    grid = reader.GetOutput()
    assert grid.GetPointData().GetVectors().GetName() == "displacement"
    tensors = grid.GetCellData().GetTensors()
    assert tensors.GetName() == "cauchy_stress"
    assert [tensors.GetComponentName(i) for i in range(9)] == ["XX", "XY", "XZ", "YX", "YY", "YZ",
                                                                "ZX", "ZY", "ZZ"]


def test_vtk_reflect_of_the_eighth_flips_the_active_fields_like_gelkit(solved):
    """ParaView's Reflect (vtkReflectionFilter, default settings) applied to the eighth gives
    the fields gelkit writes on its mirror image: u_x -> -u_x, sigma_xy -> -sigma_xy."""
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(_steps(solved["eighth"])[-1][1]))
    refl = vtk.vtkReflectionFilter()
    refl.SetInputConnection(reader.GetOutputPort())
    refl.SetPlaneToXMin()
    refl.CopyInputOff()
    refl.Update()
    out = refl.GetOutput()
    eighth = read_vtu(_steps(solved["eighth"])[-1][1])
    S = np.array([-1.0, 1, 1])
    X = vtk_to_numpy(out.GetPoints().GetData())            # the filter keeps point and cell order
    np.testing.assert_allclose(X * S, eighth.points, atol=1e-5)
    u = vtk_to_numpy(out.GetPointData().GetArray("displacement"))
    np.testing.assert_array_equal(u, eighth.point_data["displacement"] * S)
    sig = vtk_to_numpy(out.GetCellData().GetArray("cauchy_stress"))
    flip = (S[:, None] * S[None, :]).ravel()               # sigma_xy, sigma_xz change sign
    np.testing.assert_array_equal(sig, eighth.cell_data["cauchy_stress"] * flip)
    assert np.abs(eighth.cell_data["cauchy_stress"][:, 2]).max() > 1e-8   # sigma_xz is not zero
    assert np.abs(eighth.point_data["displacement"][:, 0]).max() > 1e-3


def _cell_volumes(vtu):
    """Cell volumes by vtk's own vtkCellSizeFilter (independent of gelkit's quadrature)."""
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(vtu))
    size = vtk.vtkCellSizeFilter()
    size.SetInputConnection(reader.GetOutputPort())
    size.Update()
    return vtk_to_numpy(size.GetOutput().GetCellData().GetArray("Volume"))


def test_mirrored_whole_cell_displacement_is_odd_under_each_mirror(solved):
    whole = read_vtu(_steps(solved["eighth_as_whole"])[-1][1])
    X, u = whole.points, whole.point_data["displacement"]
    key = {tuple(x): i for i, x in enumerate(np.round(X, 9))}
    for axis in range(3):
        S = np.ones(3)
        S[axis] = -1
        partner = np.array([key[tuple(x)] for x in np.round(X * S, 9)])
        np.testing.assert_array_equal(u[partner], u * S)          # u(S X) = S u(X)
        assert np.abs(u[:, axis]).max() > 1e-3                   # and the field is not zero


def test_integral_of_J_over_the_whole_cell_is_8_times_the_eighths(solved):
    e_vtu, w_vtu = _steps(solved["eighth"])[-1][1], _steps(solved["eighth_as_whole"])[-1][1]
    J_e, J_w = read_vtu(e_vtu).cell_data["J"], read_vtu(w_vtu).cell_data["J"]
    V_e, V_w = _cell_volumes(e_vtu), _cell_volumes(w_vtu)
    assert (J_w * V_w).sum() == pytest.approx(8 * (J_e * V_e).sum(), rel=1e-12)
    fd = read_vtu_field_data(w_vtu)
    assert fd["gel_volume"][0] == pytest.approx(V_w.sum(), rel=1e-12)


def test_mirrored_eighth_matches_a_solve_of_the_whole_periodic_cell(solved):
    """The same cell solved whole with periodic conditions (Eq. 15-16) gives the mirrored eighth's
    fields: J and the stress cell by cell, the displacement up to a rigid translation."""
    a = read_vtu(_steps(solved["eighth_as_whole"])[-1][1])
    b = read_vtu(_steps(solved["whole"])[-1][1])
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_allclose(a.cell_data["J"], b.cell_data["J"], rtol=1e-10)   # Newton tol 1e-11
    scale = np.abs(b.cell_data["cauchy_stress"]).max()
    np.testing.assert_allclose(a.cell_data["cauchy_stress"], b.cell_data["cauchy_stress"], atol=1e-9 * scale)
    du = a.point_data["displacement"] - b.point_data["displacement"]
    np.testing.assert_allclose(du, du.mean(axis=0) + 0 * du, atol=1e-10 * np.abs(b.point_data["displacement"]).max())


def test_series_again_as_xdmf_and_gmsh(solved):
    run = solved["eighth_as_whole"]
    steps = _steps(run)
    with meshio.xdmf.TimeSeriesReader(run / "c.xdmf") as r:
        points, _cells = r.read_points_cells()
        assert r.num_steps == len(steps)
        t, pd, cd = r.read_data(r.num_steps - 1)
    last = read_vtu(steps[-1][1])
    assert t == pytest.approx(steps[-1][0], rel=1e-14)
    np.testing.assert_allclose(pd["displacement"], last.point_data["displacement"])
    assert not [p.name for p in run.iterdir() if p.name.endswith(".part")]   # no temporary left
    g = meshio.read(run / "c.msh")
    np.testing.assert_allclose(g.point_data["displacement"], last.point_data["displacement"])
    np.testing.assert_allclose(g.cell_data["J"][0], last.cell_data["J"])


def test_eighth_of_a_whole_cell_solve_matches_the_eighth_cell_solve(solved):
    """output_part = "eighth" cuts the whole periodic solve to x, y, z >= 0; it agrees with the
    eighth solved with symmetry conditions, cell by cell (matched by their centres)."""
    a = read_vtu(_steps(solved["whole_as_eighth"])[-1][1])
    b = read_vtu(_steps(solved["eighth"])[-1][1])
    assert len(a.cells) == len(b.cells) and (a.points >= 0).all()
    centre = lambda v: np.lexsort(np.round(v.points[v.cells].mean(axis=1), 9).T)  # noqa: E731
    ia, ib = centre(a), centre(b)
    np.testing.assert_allclose(a.cell_data["J"][ia], b.cell_data["J"][ib], rtol=1e-10)
    for name in ("sym_x", "face_z", "fiber"):
        assert a.point_data[f"set_{name}"].sum() == b.point_data[f"set_{name}"].sum()
    fd = read_vtu_field_data(_steps(solved["whole_as_eighth"])[-1][1])
    assert fd["part"] == "eighth" and fd["part_code"][0] == 0


def _xdmf_steps(path):
    with meshio.xdmf.TimeSeriesReader(path) as r:
        points, cells = r.read_points_cells()
        return points, cells, [r.read_data(k) for k in range(r.num_steps)]


def _assert_series_equals_the_vtus(points, cells, series, steps):
    """Every time value, every point and cell field of every step equal the step's VTU."""
    assert [t for t, _pd, _cd in series] == [t for t, _f in steps]       # the PVD times, exactly
    first = read_vtu(steps[0][1])
    np.testing.assert_array_equal(points, first.points)
    np.testing.assert_array_equal(cells[0].data, first.cells)
    for (t, pd, cd), (_t, vtu) in zip(series, steps):
        back = read_vtu(vtu)
        assert set(pd) == set(back.point_data) and set(cd) == set(back.cell_data)
        for k, v in back.point_data.items():
            np.testing.assert_array_equal(pd[k], v.astype(float), err_msg=k)
        for k, v in back.cell_data.items():
            np.testing.assert_array_equal(cd[k][0], v.astype(float), err_msg=k)


def test_xdmf_series_keeps_every_step_and_field_in_hdf5(solved):
    """With h5py installed (the xdmf extra, in the test extra) the heavy data are in NAME.h5
    beside NAME.xdmf, and meshio reads back every time value and field of every VTU."""
    pytest.importorskip("h5py")
    run = solved["eighth_as_whole"]
    text = (run / "c.xdmf").read_text()
    assert 'Format="HDF"' in text and "c.h5:/" in text and 'Format="XML"' not in text
    assert (run / "c.h5").is_file()
    listed = json.loads((run / "run.json").read_text())["files"]
    assert "c.h5" in listed and "c.xdmf" in listed
    _assert_series_equals_the_vtus(*_xdmf_steps(run / "c.xdmf"), _steps(run))


@pytest.mark.parametrize("data_format", ["XML", "HDF"])
def test_xdmf_series_round_trip_in_either_form(solved, tmp_path, data_format):
    """The same series written inline (XML) or with HDF5, then read from another folder."""
    if data_format == "HDF":
        pytest.importorskip("h5py")
    from gelkit.meshio_io import write_xdmf_series

    steps = _steps(solved["eighth"])
    meshes = [(t, meshio.read(f)) for t, f in steps]
    files = write_xdmf_series(tmp_path / "s.xdmf", meshes[0][1].points, meshes[0][1].cells,
                              [(t, m.point_data, m.cell_data) for t, m in meshes], data_format=data_format)
    assert [f.name for f in files] == ["s.xdmf"] + (["s.h5"] if data_format == "HDF" else [])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f.name for f in files)   # no temporary
    _assert_series_equals_the_vtus(*_xdmf_steps(tmp_path / "s.xdmf"), steps)


def test_a_run_with_xdmf_output_can_run_again_into_its_folder(tmp_path):
    """The .xdmf (and .h5) are the run's own files: the next run into the folder replaces them."""
    from .conftest import cell_case, run_cli

    case = cell_case(tmp_path, solver='formats = ["xdmf"]')
    for _ in range(2):
        res = run_cli("run", case, "--out", tmp_path / "run", "--quiet")
        assert res.exit_code == 0, res.output
    assert (tmp_path / "run" / "c.xdmf").is_file()


def test_meshio_and_vtk_read_a_hex27_result_alike(tmp_path):
    """A hex27 run's step files (VTK_TRIQUADRATIC_HEXAHEDRON): meshio reads 27-node cells, and its
    points, connectivity, displacement and stress are vtk's own reading of the same file."""
    from .conftest import cell_case, run_cli

    case = cell_case(tmp_path, element="hex27")
    res = run_cli("run", case, "--out", tmp_path / "run", "--quiet")
    assert res.exit_code == 0, res.output
    steps = _steps(tmp_path / "run")
    assert len(steps) >= 2
    for t, vtu in steps:
        m, v = meshio.read(vtu), read_vtu(vtu)
        assert [c.type for c in m.cells] == ["hexahedron27"] and m.cells[0].data.shape[1] == 27
        assert np.array_equal(m.cells[0].data, v.cells) and np.allclose(m.points, v.points, rtol=0, atol=0)
        assert np.array_equal(m.point_data["displacement"], v.point_data["displacement"])
        assert np.array_equal(m.cell_data["cauchy_stress"][0], v.cell_data["cauchy_stress"])
        assert m.field_data["nodes_per_cell"][0] == 27 and m.field_data["TimeValue"][0] == t
        assert np.isfinite(m.point_data["displacement"]).all()
    assert np.abs(m.point_data["displacement"]).max() > 0  # the last step has contracted
