"""VTK XML output for ParaView: meshes and per-step results as VTU, time series as PVD.

``vtk`` is imported inside the functions only, so importing gelkit never loads it.

* :func:`write_vtu` writes one unstructured grid (binary, zlib-compressed, appended XML),
  atomically (temporary name in the same folder, then ``os.replace``). Point and cell data:
  ``(n,)`` scalars, ``(n, 3)`` vectors, ``(n, 3, 3)`` or ``(n, 9)`` tensors (9 components,
  row-major, as ParaView expects, components named XX, XY, XZ, YX, ..., ZZ), other ``(n, k)``
  arrays as k components. ``active`` names the point vector and the cell tensor that ParaView
  treats as *the* vector and tensor of the data set (its Reflect filter flips exactly these).
  The mesh's named point sets become uint8 0/1 point data ``set_<name>``; its cell sets uint8
  cell data ``set_<name>`` (a face set, an ``(n, 2)`` array of (cell, local face), marks its
  cells).
* Field data holds numbers only, so every reader takes it (meshio's VTU reader fails on VTK
  string arrays): the numbers of ``mesh.info`` and ``field_data``; the text-valued provenance
  as codes (``part_code`` 0 eighth / 1 whole, ``fiber_code`` 0 through / 1 capped,
  ``nodes_per_cell`` 8 / 27); and everything else of it (texts, parameters, units, the
  stimulus's name) as UTF-8 JSON in the uint8 array ``gelkit_metadata`` (decoded by
  :func:`read_vtu_field_data`, or ``json.loads(bytes(array))`` anywhere).
* :class:`PVDWriter` keeps ``name.pvd`` up to date after every step, so a crashed run stays
  viewable; :meth:`PVDWriter.write_step` writes ``name/name_0000.vtu`` and adds it. The PVD's
  time values are what the writer is given (the FE output gives the stimulus, chi or T in K);
  the PVD says which in a comment and each step file repeats it as field data ``TimeValue``.
* :func:`read_vtu` reads a file back (used by the tests).
"""

from __future__ import annotations

import json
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


#: component names of a 9-component (row-major 3x3) tensor, as ParaView labels them
TENSOR_COMPONENTS = ("XX", "XY", "XZ", "YX", "YY", "YZ", "ZX", "ZY", "ZZ")
#: numeric codes of the text-valued provenance (field data ``<key>_code``)
INFO_CODES = {"part": {"eighth": 0, "whole": 1}, "fiber": {"through": 0, "capped": 1}}
METADATA = "gelkit_metadata"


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
    if a.ndim == 2 and a.shape[1] == 9:
        for i, c in enumerate(TENSOR_COMPONENTS):
            arr.SetComponentName(i, c)
    elif a.ndim == 2 and a.shape[1] == 3:
        for i, c in enumerate("XYZ"):
            arr.SetComponentName(i, c)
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


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.integer, np.floating, np.bool_)):
        return v.item()
    return v if isinstance(v, (str, int, float, bool)) or v is None else repr(v)


def field_arrays(info: dict, metadata: dict | None = None) -> dict[str, np.ndarray]:
    """Numeric field data of a VTU: numbers (and numeric arrays) as they are, the codes of the
    text-valued provenance, and everything else as UTF-8 JSON bytes under ``gelkit_metadata``."""
    out: dict[str, np.ndarray] = {}
    rest = dict(metadata or {})
    for k, v in info.items():
        if _is_number(v):
            out[k] = np.atleast_1d(np.asarray(v, dtype=float))
        elif isinstance(v, np.ndarray) and v.dtype.kind in "fiu" and v.size:
            out[k] = np.asarray(v, dtype=float).ravel()
        else:
            rest.setdefault(k, v)
            if k in INFO_CODES and v in INFO_CODES[k]:
                out[f"{k}_code"] = np.array([float(INFO_CODES[k][v])])
            if k == "element" and isinstance(v, str) and v[3:].isdigit():
                out["nodes_per_cell"] = np.array([float(v[3:])])
    if rest:
        text = json.dumps(_jsonable(rest), sort_keys=True, allow_nan=True)
        out[METADATA] = np.frombuffer(text.encode(), dtype=np.uint8).copy()
    return out


def write_vtu(path, mesh: Mesh, point_data=None, cell_data=None, field_data=None,
              metadata=None, active=None) -> Path:
    """Write ``mesh`` with its named sets and the given data as a VTU file, atomically.

    ``field_data`` and ``mesh.info`` become field data (:func:`field_arrays`); ``metadata``
    (units, names) goes into the JSON of ``gelkit_metadata``; ``active`` maps ``"vectors"``
    (a point array) and ``"tensors"`` (a cell array) to the names ParaView treats as active.
    """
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
    active = active or {}
    if "vectors" in active:
        pd.SetActiveVectors(active["vectors"])
    if "tensors" in active:
        cd.SetActiveTensors(active["tensors"])
    for name, a in field_arrays({**mesh.info, **(field_data or {})}, metadata).items():
        fd.AddArray(_vtk_array(name, a, len(a)))
    writer = vtk.vtkXMLUnstructuredGridWriter()
    writer.SetInputData(grid)
    writer.SetDataModeToAppended()
    # base64: meshio (5.3) strips the raw appended block's text, so raw binary data that happens
    # to end in a whitespace byte loses it and the last array fails to read
    writer.EncodeAppendedDataOn()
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
    """Field data of a VTU file: numbers as arrays, the ``gelkit_metadata`` JSON decoded into
    its keys (texts as str, parameters as dicts)."""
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
    if METADATA in out:
        out.update(json.loads(bytes(out.pop(METADATA).astype(np.uint8)).decode()))
    return out


class PVDWriter:
    """A ParaView time series ``name.pvd``, rewritten atomically after every ``add``."""

    def __init__(self, path, time_label: str = "step"):
        self.path = Path(path)
        if self.path.suffix != ".pvd":
            raise ValueError(f"a PVD file name must end in .pvd (got {self.path})")
        self.time_label = time_label
        """what the time values are, e.g. "stimulus T (K)"; written into the PVD as a comment"""
        self.datasets: list[tuple[float, str]] = []

    def __repr__(self):
        return f"PVDWriter({str(self.path)!r}, {len(self.datasets)} steps, time = {self.time_label})"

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
                   field_data=None, metadata=None, active=None) -> Path:
        """Write ``name/name_<k>.vtu`` for the next step and add it; returns its path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        vtu = self.folder / f"{self.path.stem}_{len(self.datasets):04d}.vtu"
        write_vtu(vtu, mesh, point_data, cell_data,
                  {"TimeValue": float(time), **(field_data or {})},
                  {"time_axis": self.time_label, **(metadata or {})}, active)
        self.add(time, vtu)
        return vtu

    def _write(self) -> None:
        rows = "".join(f'    <DataSet timestep="{t!r}" part="0" file={quoteattr(f)}/>\n'
                       for t, f in self.datasets)
        label = self.time_label.replace("--", "- -")
        text = ('<?xml version="1.0"?>\n'
                f"<!-- gelkit: timestep = {label} -->\n"
                '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                f"  <Collection>\n{rows}  </Collection>\n</VTKFile>\n")
        atomic_write(self.path, text)
