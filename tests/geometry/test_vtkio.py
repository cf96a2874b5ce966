"""VTU/PVD output: round trip through vtk's reader, atomic writes, lazy vtk import."""

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from gelkit.mesh import Mesh
from gelkit.vtkio import PVDWriter, read_vtu, read_vtu_field_data, write_mesh_vtu, write_vtu
from gelkit_builtins.geometry.fiber_cell import FiberCell, Params

pytest.importorskip("vtk")


@pytest.fixture(scope="module", params=["hex8", "hex27"])
def mesh(request):
    return FiberCell(Params(d=10, l_over_d=3, L_over_l=1.5, D_over_d=3, part="whole",
                            element=request.param)).build()


def test_round_trip_with_sets_and_data(tmp_path, mesh):
    n, m = mesh.n_points, mesh.n_cells
    rng = np.random.default_rng(0)
    stress = rng.normal(size=(m, 3, 3))
    stress = stress + stress.transpose(0, 2, 1)
    path = write_vtu(tmp_path / "cell.vtu", mesh,
                     point_data={"displacement": rng.normal(size=(n, 3)),
                                 "polymer_fraction": rng.random(n)},
                     cell_data={"cauchy_stress": stress}, field_data={"chi": 0.7})
    assert [p.name for p in tmp_path.iterdir()] == ["cell.vtu"]      # no temporary left over
    back = read_vtu(path)
    np.testing.assert_array_equal(back.points, mesh.points)
    np.testing.assert_array_equal(back.cells, mesh.cells)
    assert back.point_data["displacement"].shape == (n, 3)
    np.testing.assert_array_equal(back.cell_data["cauchy_stress"], stress.reshape(m, 9))
    for name, idx in mesh.point_sets.items():
        flag = back.point_data[f"set_{name}"]
        assert flag.dtype == np.uint8 and set(np.flatnonzero(flag)) == set(idx)
    faces = mesh.cell_sets["fiber"]
    assert set(np.flatnonzero(back.cell_data["set_fiber"])) == set(faces[:, 0])
    fd = read_vtu_field_data(path)
    assert fd["chi"][0] == 0.7 and fd["fiber"] == "capped" and fd["D"][0] == 30
    head = path.read_bytes()[:2000].decode("latin1")
    assert 'compressor="vtkZLibDataCompressor"' in head and 'format="appended"' in head


def test_meshio_reads_the_mesh_vtu_with_sets_and_provenance(tmp_path, mesh):
    meshio = pytest.importorskip("meshio")
    import json

    path = write_mesh_vtu(mesh, tmp_path / "m.vtu")
    m = meshio.read(path)                          # a string field array made this an AssertionError
    assert m.cells[0].type == ("hexahedron" if mesh.nodes_per_cell == 8 else "hexahedron27")
    np.testing.assert_array_equal(m.cells[0].data, mesh.cells)
    np.testing.assert_array_equal(m.points, mesh.points)
    assert set(np.flatnonzero(m.point_data["set_fiber"])) == set(mesh.point_sets["fiber"])
    assert m.field_data["part_code"][0] == 1 and m.field_data["fiber_code"][0] == 1
    assert m.field_data["nodes_per_cell"][0] == mesh.nodes_per_cell
    meta = json.loads(bytes(m.field_data["gelkit_metadata"].astype(np.uint8)))
    assert meta["part"] == "whole" and meta["element"] == ("hex8" if mesh.nodes_per_cell == 8 else "hex27")
    assert meta["params"]["D_over_d"] == 3 and meta["counts"] == mesh.info["counts"]


def test_tensors_carry_component_names_and_the_active_vector_and_tensor(tmp_path, mesh):
    import vtk

    n, m = mesh.n_points, mesh.n_cells
    path = write_vtu(tmp_path / "t.vtu", mesh, point_data={"displacement": np.zeros((n, 3))},
                     cell_data={"cauchy_stress": np.zeros((m, 3, 3))},
                     active={"vectors": "displacement", "tensors": "cauchy_stress"})
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    assert grid.GetPointData().GetVectors().GetName() == "displacement"
    t = grid.GetCellData().GetTensors()
    assert [t.GetComponentName(i) for i in range(9)] == ["XX", "XY", "XZ", "YX", "YY", "YZ", "ZX", "ZY", "ZZ"]


def test_cell_type_is_vtk_hexahedron(tmp_path, mesh):
    import vtk

    write_mesh_vtu(mesh, tmp_path / "m.vtu")
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(tmp_path / "m.vtu"))
    reader.Update()
    grid = reader.GetOutput()
    assert grid.GetCellType(0) == mesh.vtk_cell_type
    corners = Mesh(mesh.points, mesh.cells[:, :8])        # Verdict rates hex8 only
    write_mesh_vtu(corners, tmp_path / "c.vtu")
    reader.SetFileName(str(tmp_path / "c.vtu"))
    reader.Update()
    quality = vtk.vtkMeshQuality()
    quality.SetInputData(reader.GetOutput())
    quality.SetHexQualityMeasureToScaledJacobian()
    quality.Update()
    from vtk.util.numpy_support import vtk_to_numpy

    sj = vtk_to_numpy(quality.GetOutput().GetCellData().GetArray("Quality"))
    assert sj.min() > 0.2                     # Verdict agrees: no inverted or poor element


def test_bad_shapes_are_refused(tmp_path, mesh):
    with pytest.raises(ValueError, match="expected"):
        write_vtu(tmp_path / "x.vtu", mesh, point_data={"u": np.zeros((3, 3))})


def test_pvd_is_rewritten_after_every_step_with_relative_paths(tmp_path, mesh):
    pvd = PVDWriter(tmp_path / "run.pvd")
    for k, t in enumerate([0.0, 0.25, 1.0]):
        vtu = pvd.write_step(t, mesh, point_data={"displacement": np.zeros((mesh.n_points, 3))})
        assert vtu == tmp_path / "run" / f"run_{k:04d}.vtu"
        sets = ET.parse(tmp_path / "run.pvd").getroot().findall("./Collection/DataSet")
        assert [float(s.get("timestep")) for s in sets] == [0.0, 0.25, 1.0][:k + 1]
        assert sets[-1].get("file") == f"run/run_{k:04d}.vtu"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "run.pvd"]
    assert read_vtu_field_data(vtu)["TimeValue"][0] == 1.0
    assert "timestep = step" in (tmp_path / "run.pvd").read_text()
    with pytest.raises(ValueError, match=".pvd"):
        PVDWriter(tmp_path / "run.xml")


def test_importing_the_core_does_not_import_vtk():
    code = "import sys, gelkit.vtkio, gelkit.mesh; assert 'vtk' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def _write_with_vtk(path, mesh, point_data, cell_data, field_data, metadata, active):
    """The same file written by vtk's own vtkXMLUnstructuredGridWriter (gelkit's writer before
    it was numpy alone): the reference the numpy writer is held to."""
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    from gelkit.vtkio import TENSOR_COMPONENTS, field_arrays

    def arr(name, values, n):
        a = np.asarray(values)
        a = a.astype(np.uint8) if a.dtype == bool else a
        a = np.ascontiguousarray(a.reshape(n, -1) if a.ndim > 1 else a)
        v = numpy_to_vtk(a, deep=True)
        v.SetName(name)
        names = TENSOR_COMPONENTS if a.ndim == 2 and a.shape[1] == 9 else \
            "XYZ" if a.ndim == 2 and a.shape[1] == 3 else ()
        for i, c in enumerate(names):
            v.SetComponentName(i, c)
        return v

    def mask(n, idx):
        idx = np.asarray(idx)
        out = np.zeros(n, dtype=np.uint8)
        out[idx[:, 0] if idx.ndim == 2 else idx] = 1
        return out

    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(mesh.points, deep=True))
    grid.SetPoints(pts)
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(mesh.n_cells + 1, dtype=np.int64) * mesh.nodes_per_cell,
                                          deep=True),
                  numpy_to_vtkIdTypeArray(mesh.cells.ravel().astype(np.int64), deep=True))
    grid.SetCells(mesh.vtk_cell_type, cells)
    pd, cd, fd = grid.GetPointData(), grid.GetCellData(), grid.GetFieldData()
    for k, v in mesh.point_sets.items():
        pd.AddArray(arr(f"set_{k}", mask(mesh.n_points, v), mesh.n_points))
    for k, v in mesh.cell_sets.items():
        cd.AddArray(arr(f"set_{k}", mask(mesh.n_cells, v), mesh.n_cells))
    for k, v in point_data.items():
        pd.AddArray(arr(k, v, mesh.n_points))
    for k, v in cell_data.items():
        cd.AddArray(arr(k, v, mesh.n_cells))
    pd.SetActiveVectors(active["vectors"])
    cd.SetActiveTensors(active["tensors"])
    for k, a in field_arrays({**mesh.info, **field_data}, metadata).items():
        fd.AddArray(arr(k, a, len(a)))
    w = vtk.vtkXMLUnstructuredGridWriter()
    w.SetInputData(grid)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOn()
    w.SetCompressorTypeToZLib()
    w.SetHeaderTypeToUInt64()
    w.SetFileName(str(path))
    assert w.Write() == 1


def _everything(path):
    """All that vtk's reader finds in a VTU: per data set and array its type, components,
    component names and values, the active vector and tensor, the points and cells."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(path))
    r.Update()
    g = r.GetOutput()

    def arrays(data):
        out = []
        for i in range(data.GetNumberOfArrays()):
            a = data.GetAbstractArray(i)
            out.append((a.GetName(), a.GetDataTypeAsString(), a.GetNumberOfComponents(),
                        [a.GetComponentName(c) for c in range(a.GetNumberOfComponents())]
                        if a.GetNumberOfComponents() > 1 else [], vtk_to_numpy(a).tolist()))
        return out

    vec, ten = g.GetPointData().GetVectors(), g.GetCellData().GetTensors()
    return {"points": vtk_to_numpy(g.GetPoints().GetData()).tolist(),
            "points_type": g.GetPoints().GetData().GetDataTypeAsString(),
            "types": [g.GetCellType(i) for i in range(g.GetNumberOfCells())],
            "connectivity": vtk_to_numpy(g.GetCells().GetConnectivityArray()).tolist(),
            "offsets": vtk_to_numpy(g.GetCells().GetOffsetsArray()).tolist(),
            "point": arrays(g.GetPointData()), "cell": arrays(g.GetCellData()),
            "field": arrays(g.GetFieldData()),
            "active": (vec.GetName() if vec else None, ten.GetName() if ten else None)}


def test_the_numpy_writer_writes_what_vtks_writer_writes(tmp_path, mesh):
    """Every array (name, order, type, components, names, values), the field data, the active
    vector and tensor, points and cells: read back by vtk, the numpy writer's file and vtk's
    own writer's file are the same; meshio reads the same from both."""
    n, m = mesh.n_points, mesh.n_cells
    rng = np.random.default_rng(1)
    big = 5000                                           # several zlib blocks in one array
    kw = dict(point_data={"displacement": rng.normal(size=(n, 3)), "phi": rng.random(n),
                          "flag": rng.random(n) > 0.5, "count": rng.integers(0, 9, n).astype(np.int32),
                          "pair": rng.normal(size=(n, 2))},
              cell_data={"cauchy_stress": rng.normal(size=(m, 3, 3)), "J": rng.random(m)},
              field_data={"TimeValue": 0.25, "step": 3, "series": np.arange(big, dtype=float)},
              metadata={"units": {"J": "1"}, "note": "α ⊥ <&> \"quoted\""},
              active={"vectors": "displacement", "tensors": "cauchy_stress"})
    ours = write_vtu(tmp_path / "ours.vtu", mesh, **kw)
    _write_with_vtk(tmp_path / "vtk.vtu", mesh, **kw)
    a, b = _everything(ours), _everything(tmp_path / "vtk.vtu")
    for key in b:
        assert a[key] == b[key], key
    assert a["active"] == ("displacement", "cauchy_stress")
    assert read_vtu_field_data(ours)["note"] == "α ⊥ <&> \"quoted\""
    meshio = pytest.importorskip("meshio")
    ma, mb = meshio.read(ours), meshio.read(tmp_path / "vtk.vtu")
    np.testing.assert_array_equal(ma.points, mb.points)
    np.testing.assert_array_equal(ma.cells[0].data, mb.cells[0].data)
    for mine, theirs in ((ma.point_data, mb.point_data), (ma.cell_data, mb.cell_data),
                         (ma.field_data, mb.field_data)):
        assert list(mine) == list(theirs)
        for k in theirs:
            np.testing.assert_array_equal(mine[k], theirs[k])


def test_writing_a_vtu_never_imports_vtk(tmp_path):
    code = ("import sys, numpy as np; from gelkit.vtkio import PVDWriter; from gelkit.mesh import Mesh\n"
            "from gelkit_builtins.geometry.fiber_cell import FiberCell, Params\n"
            "m = FiberCell(Params(d=10, l_over_d=3, L_over_l=1.5, D_over_d=3)).build()\n"
            f"w = PVDWriter({str(tmp_path / 'a.pvd')!r}, 'chi')\n"
            "w.write_step(0.5, m, point_data={'u': np.zeros((m.n_points, 3))})\n"
            "bad = [k for k in sys.modules if k.split('.')[0] in ('vtk', 'vtkmodules')]\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "a" / "a_0000.vtu").is_file()
