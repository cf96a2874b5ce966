"""VTK XML output for ParaView: meshes and per-step results as VTU, time series as PVD.

``vtk`` is imported inside the functions only, so importing gelkit never loads it.

* :func:`write_vtu` writes one unstructured grid (binary, zlib-compressed, appended XML),
  atomically (temporary name in the same folder, then ``os.replace``). Point and cell data:
  ``(n,)`` scalars, ``(n, 3)`` vectors, ``(n, 3, 3)`` or ``(n, 9)`` tensors (9 components,
  row-major, as ParaView expects), other ``(n, k)`` arrays as k components. The mesh's named
  point sets become uint8 0/1 point data ``set_<name>``; its cell sets uint8 cell data
  ``set_<name>`` (a face set, an ``(n, 2)`` array of (cell, local face), marks its cells).
  Numbers and strings of ``mesh.info`` and ``field_data`` become field data.
* :class:`PVDWriter` keeps ``name.pvd`` up to date after every step, so a crashed run stays
  viewable; :meth:`PVDWriter.write_step` writes ``name/name_0000.vtu`` and adds it.
* :func:`read_vtu` reads a file back (used by the tests).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import numpy as np

from gelkit.mesh import Mesh
from gelkit.output import atomic_path, atomic_write


class VTUContents(NamedTuple):
    points: np.ndarray
    cells: np.ndarray
    point_data: dict
    cell_data: dict


def _vtk_array(name: str, values, n: int):
    from vtk.util.numpy_support import numpy_to_vtk

    a = np.asarray(values)
    if a.shape[:1] != (n,):
        raise ValueError(f"data {name!r} has shape {a.shape}, expected ({n}, ...)")
    if a.dtype == bool:
        a = a.astype(np.uint8)
    a = np.ascontiguousarray(a.reshape(n, -1) if a.ndim > 1 else a)
    arr = numpy_to_vtk(a, deep=True)
    arr.SetName(name)
    return arr


def _mask(n: int, index) -> np.ndarray:
    index = np.asarray(index, dtype=np.int64)
    m = np.zeros(n, dtype=np.uint8)
    m[index[:, 0] if index.ndim == 2 else index] = 1
    return m


def _grid(mesh: Mesh):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    grid = vtk.vtkUnstructuredGrid()
    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(mesh.points, dtype=float), deep=True))
    grid.SetPoints(pts)
    npc = mesh.nodes_per_cell
    offsets = np.arange(mesh.n_cells + 1, dtype=np.int64) * npc
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(mesh.cells.ravel().astype(np.int64), deep=True))
    grid.SetCells(mesh.vtk_cell_type, cells)
    return grid


def _field_array(name: str, value):
    import vtk

    if isinstance(value, str):
        arr = vtk.vtkStringArray()
        arr.SetName(name)
        arr.InsertNextValue(value)
        return arr
    a = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
    return _vtk_array(name, a, len(a))


def _simple_info(info: dict) -> dict:
    return {k: v for k, v in info.items()
            if isinstance(v, (str, int, float, np.integer, np.floating)) and not isinstance(v, bool)}


def write_vtu(path, mesh: Mesh, point_data=None, cell_data=None, field_data=None) -> Path:
    """Write ``mesh`` with its named sets and the given data as a VTU file, atomically."""
    import vtk

    path = Path(path)
    grid = _grid(mesh)
    pd, cd, fd = grid.GetPointData(), grid.GetCellData(), grid.GetFieldData()
    for name, idx in mesh.point_sets.items():
        pd.AddArray(_vtk_array(f"set_{name}", _mask(mesh.n_points, idx), mesh.n_points))
    for name, idx in mesh.cell_sets.items():
        cd.AddArray(_vtk_array(f"set_{name}", _mask(mesh.n_cells, idx), mesh.n_cells))
    for name, values in (point_data or {}).items():
        pd.AddArray(_vtk_array(name, values, mesh.n_points))
    for name, values in (cell_data or {}).items():
        cd.AddArray(_vtk_array(name, values, mesh.n_cells))
    for name, value in {**_simple_info(mesh.info), **(field_data or {})}.items():
        fd.AddArray(_field_array(name, value))
    writer = vtk.vtkXMLUnstructuredGridWriter()
    writer.SetInputData(grid)
    writer.SetDataModeToAppended()
    writer.EncodeAppendedDataOff()
    writer.SetCompressorTypeToZLib()
    writer.SetHeaderTypeToUInt64()
    with atomic_path(path) as tmp:
        writer.SetFileName(str(tmp))
        if writer.Write() != 1:
            raise OSError(f"vtk could not write {path}")
    return path


def write_mesh_vtu(mesh: Mesh, path) -> Path:
    """Write a mesh alone (named sets as 0/1 data, ``info`` as field data): ``gelkit mesh``."""
    return write_vtu(path, mesh)


def read_vtu(path) -> VTUContents:
    """Read a VTU file: points, cells (n, nodes per cell), point data and cell data by name."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    if not Path(path).is_file():
        raise FileNotFoundError(path)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    points = vtk_to_numpy(grid.GetPoints().GetData()).copy()
    conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray())
    offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray())
    npc = np.diff(offsets)
    cells = conn.reshape(len(npc), -1).copy() if len(npc) and (npc == npc[0]).all() else conn

    def arrays(data):
        return {data.GetArrayName(i): vtk_to_numpy(data.GetArray(i)).copy()
                for i in range(data.GetNumberOfArrays())}

    return VTUContents(points, cells, arrays(grid.GetPointData()), arrays(grid.GetCellData()))


def read_vtu_field_data(path) -> dict:
    """Field data of a VTU file: numbers as arrays, strings as str."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    fd = reader.GetOutput().GetFieldData()
    out = {}
    for i in range(fd.GetNumberOfArrays()):
        arr = fd.GetAbstractArray(i)
        if isinstance(arr, vtk.vtkStringArray):
            out[arr.GetName()] = arr.GetValue(0)
        else:
            out[arr.GetName()] = vtk_to_numpy(arr).copy()
    return out


class PVDWriter:
    """A ParaView time series ``name.pvd``, rewritten atomically after every ``add``."""

    def __init__(self, path):
        self.path = Path(path)
        if self.path.suffix != ".pvd":
            raise ValueError(f"a PVD file name must end in .pvd (got {self.path})")
        self.datasets: list[tuple[float, str]] = []

    @property
    def folder(self) -> Path:
        """Folder of the step files: ``name/`` beside ``name.pvd``."""
        return self.path.with_suffix("")

    def add(self, time: float, vtu_path) -> None:
        """Append a dataset at ``time`` (path stored relative to the .pvd) and rewrite the .pvd."""
        rel = os.path.relpath(Path(vtu_path).resolve(), self.path.parent.resolve())
        self.datasets.append((float(time), Path(rel).as_posix()))
        self._write()

    def write_step(self, time: float, mesh: Mesh, point_data=None, cell_data=None,
                   field_data=None) -> Path:
        """Write ``name/name_<k>.vtu`` for the next step and add it; returns its path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        vtu = self.folder / f"{self.path.stem}_{len(self.datasets):04d}.vtu"
        write_vtu(vtu, mesh, point_data, cell_data, {"time": float(time), **(field_data or {})})
        self.add(time, vtu)
        return vtu

    def _write(self) -> None:
        rows = "".join(f'    <DataSet timestep="{t!r}" part="0" file={quoteattr(f)}/>\n'
                       for t, f in self.datasets)
        text = ('<?xml version="1.0"?>\n'
                '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                f"  <Collection>\n{rows}  </Collection>\n</VTKFile>\n")
        atomic_write(self.path, text)
