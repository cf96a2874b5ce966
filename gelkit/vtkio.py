"""VTK XML output for ParaView: meshes and per-step results as VTU, time series as PVD.

Written with numpy alone; ``vtk`` is needed (and imported, inside the functions) only to read
a file back with vtk's own reader.

* :func:`write_vtu` writes one unstructured grid in the form of vtk's
  vtkXMLUnstructuredGridWriter (appended XML, base64, zlib-compressed blocks, UInt64 headers),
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
* :func:`read_vtu` and :func:`read_vtu_field_data` read a file back with vtk (the tests).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gelkit.mesh import Mesh
from gelkit.output import atomic_write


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


def quoteattr(text: str) -> str:
    """``text`` as a quoted XML attribute value, as ``xml.sax.saxutils.quoteattr`` writes it
    (&, <, >, tab and line ends escaped; single quotes around a value holding a double quote
    alone). Here, because importing xml.sax.saxutils imports xml.sax and urllib.request."""
    text = text.replace("&", "&amp;").replace(">", "&gt;").replace("<", "&lt;")
    text = text.replace("\n", "&#10;").replace("\r", "&#13;").replace("\t", "&#9;")
    if '"' not in text:
        return f'"{text}"'
    if "'" not in text:
        return f"'{text}'"
    return '"' + text.replace('"', "&quot;") + '"'


#: VTK XML type name of each numpy dtype gelkit writes (little-endian on disk)
VTK_TYPES = {"f8": "Float64", "f4": "Float32", "i8": "Int64", "i4": "Int32", "i2": "Int16",
             "i1": "Int8", "u8": "UInt64", "u4": "UInt32", "u2": "UInt16", "u1": "UInt8"}
#: uncompressed bytes per zlib block (vtkXMLWriter's default) and the zlib level
BLOCK_SIZE = 32768
ZLIB_LEVEL = 5


def _as_array(name: str, values, n: int) -> np.ndarray:
    """``values`` as a contiguous little-endian (n,) or (n, k) array, bool as uint8."""
    a = np.asarray(values)
    if a.shape[:1] != (n,):
        raise ValueError(f"data {name!r} has shape {a.shape}, expected ({n}, ...)")
    if a.dtype == bool:
        a = a.astype(np.uint8)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"data {name!r} has dtype {a.dtype}; VTU arrays are numbers")
    if a.dtype.str[1:] not in VTK_TYPES:          # float16 (VTK has no half precision)
        a = a.astype(np.float32)
    a = a.reshape(n, -1) if a.ndim > 1 else a
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))


def _mask(n: int, index) -> np.ndarray:
    index = np.asarray(index, dtype=np.int64)
    m = np.zeros(n, dtype=np.uint8)
    m[index[:, 0] if index.ndim == 2 else index] = 1
    return m


def _encode(a: np.ndarray) -> str:
    """One array's appended data as vtkXMLWriter writes it (zlib, UInt64 header, base64): the
    header [blocks, block size, last block size, compressed sizes...] and the blocks are
    encoded separately, header first."""
    import base64
    import zlib

    raw = a.tobytes()
    blocks = [zlib.compress(raw[i:i + BLOCK_SIZE], ZLIB_LEVEL) for i in range(0, len(raw), BLOCK_SIZE)]
    last = len(raw) - (len(blocks) - 1) * BLOCK_SIZE if blocks else 0
    header = np.array([len(blocks), BLOCK_SIZE, last, *map(len, blocks)], dtype="<u8")
    return base64.b64encode(header.tobytes()).decode() + base64.b64encode(b"".join(blocks)).decode()


def _range(a: np.ndarray) -> tuple[float, float] | None:
    """vtk's RangeMin/RangeMax: the values' range, the Euclidean norm's for several components."""
    if not a.size:
        return None
    v = a.astype(float) if a.ndim == 1 else np.sqrt((a.astype(float) ** 2).sum(axis=1))
    finite = v[np.isfinite(v)]
    return (float(finite.min()), float(finite.max())) if finite.size else None


class _Appended:
    """XML DataArray elements and the appended data block they point into."""

    def __init__(self):
        self.chunks: list[str] = []
        self.offset = 0

    def element(self, name: str, a: np.ndarray, indent: str, tuples: bool = False,
                extra: str = "", ranged: bool = True) -> str:
        attrs = [f'type="{VTK_TYPES[a.dtype.str[1:]]}"', extra, f"Name={quoteattr(name)}"]
        if tuples:
            attrs.append(f'NumberOfTuples="{a.shape[0]}"')
        if a.ndim == 2:
            k = a.shape[1]
            attrs.append(f'NumberOfComponents="{k}"')
            names = TENSOR_COMPONENTS if k == 9 else "XYZ" if k == 3 else ()
            attrs += [f'ComponentName{i}="{c}"' for i, c in enumerate(names)]
        attrs.append('format="appended"')
        r = _range(a) if ranged else None
        if r is not None:
            attrs.append(f'RangeMin="{r[0]:.11g}" RangeMax="{r[1]:.11g}"')
        attrs.append(f'offset="{self.offset}"')
        data = _encode(a)
        self.chunks.append(data)
        self.offset += len(data)
        return f"{indent}<DataArray {' '.join(x for x in attrs if x)}/>\n"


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
    (a point array of 3 components) and ``"tensors"`` (a cell array of 9) to the names ParaView
    treats as active. Written with numpy alone, in the form of vtkXMLUnstructuredGridWriter
    (appended, base64, zlib blocks, UInt64 headers): vtk is not needed to write.
    """
    path = Path(path)
    n, m = mesh.n_points, mesh.n_cells
    pd = {f"set_{k}": _mask(n, v) for k, v in mesh.point_sets.items()}
    pd.update((k, _as_array(k, v, n)) for k, v in (point_data or {}).items())
    cd = {f"set_{k}": _mask(m, v) for k, v in mesh.cell_sets.items()}
    cd.update((k, _as_array(k, v, m)) for k, v in (cell_data or {}).items())
    fd = {k: _as_array(k, a, len(a)) for k, a in field_arrays({**mesh.info, **(field_data or {})},
                                                               metadata).items()}
    active = active or {}
    vec, ten = active.get("vectors"), active.get("tensors")
    vec = vec if vec in pd and pd[vec].ndim == 2 and pd[vec].shape[1] == 3 else None
    ten = ten if ten in cd and cd[ten].ndim == 2 and cd[ten].shape[1] == 9 else None

    out = _Appended()
    parts = [('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" '
              'byte_order="LittleEndian" header_type="UInt64" compressor="vtkZLibDataCompressor">\n'
              "  <UnstructuredGrid>\n")]
    if fd:
        parts.append("    <FieldData>\n")
        parts += [out.element(k, a, "      ", tuples=True) for k, a in fd.items()]
        parts.append("    </FieldData>\n")
    parts.append(f'    <Piece NumberOfPoints="{n}" NumberOfCells="{m}">\n')
    for tag, data, attr in (("PointData", pd, f' Vectors={quoteattr(vec)}' if vec else ""),
                            ("CellData", cd, f' Tensors={quoteattr(ten)}' if ten else "")):
        parts.append(f"      <{tag}{attr}>\n")
        parts += [out.element(k, a, "        ") for k, a in data.items()]
        parts.append(f"      </{tag}>\n")
    parts.append("      <Points>\n")
    parts.append(out.element("Points", np.ascontiguousarray(mesh.points, dtype="<f8"), "        "))
    parts.append("      </Points>\n      <Cells>\n")
    npc = mesh.nodes_per_cell
    parts.append(out.element("connectivity", np.ascontiguousarray(mesh.cells.ravel(), dtype="<i8"),
                             "        ", extra='IdType="1"', ranged=False))
    parts.append(out.element("offsets", np.arange(1, m + 1, dtype="<i8") * npc, "        ", ranged=False))
    parts.append(out.element("types", np.full(m, mesh.vtk_cell_type, dtype=np.uint8), "        ",
                             ranged=False))
    parts.append("      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n"
                 '  <AppendedData encoding="base64">\n   _')
    parts += out.chunks
    parts.append("\n  </AppendedData>\n</VTKFile>\n")
    atomic_write(path, "".join(parts).encode("ascii", "xmlcharrefreplace"))
    return path


def write_mesh_vtu(mesh: Mesh, path) -> Path:
    """Write a mesh alone (named sets as 0/1 data, ``info`` as field data): ``gelkit mesh``."""
    return write_vtu(path, mesh)


def _vtk_read(path):
    """The vtkUnstructuredGrid of a VTU file, by vtk's own reader (only the vtk modules it needs
    are loaded, not the whole ``vtk`` package)."""
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    if not Path(path).is_file():
        raise FileNotFoundError(path)
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


def read_vtu(path) -> VTUContents:
    """Read a VTU file with vtk: points, cells (n, nodes per cell), point and cell data by name."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    grid = _vtk_read(path)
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
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkStringArray

    fd = _vtk_read(path).GetFieldData()
    out = {}
    for i in range(fd.GetNumberOfArrays()):
        arr = fd.GetAbstractArray(i)
        if isinstance(arr, vtkStringArray):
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
