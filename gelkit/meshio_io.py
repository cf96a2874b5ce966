"""Other mesh formats through meshio: XDMF (a long time series in one file), Gmsh 4.1 ``.msh``.

``meshio`` is imported inside the functions only (it is part of the ``gelkit[fe]`` extra).
gelkit's own VTU/PVD files (:mod:`gelkit.vtkio`) stay the primary output; this module converts
them and writes meshes in the formats meshio knows, choosing the format by the file's suffix.
Named point sets travel as uint8 0/1 point data ``set_<name>`` (as in gelkit's VTUs), and as
meshio ``point_sets`` where the format keeps them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gelkit.mesh import Mesh

#: meshio cell type of each hexahedron (VTK node order in both)
MESHIO_HEX = {8: "hexahedron", 27: "hexahedron27"}
#: suffixes gelkit writes through meshio, and meshio's format name
FORMATS = {".xdmf": "xdmf", ".msh": "gmsh", ".vtk": "vtk"}


def to_meshio(mesh: Mesh, point_data=None, cell_data=None, point_sets: bool = False):
    """A ``meshio.Mesh`` of ``mesh``: its sets as 0/1 point data (and as meshio ``point_sets``
    with ``point_sets=True``, for a format that keeps node sets of its own)."""
    import meshio

    pd = {f"set_{k}": _mask(mesh.n_points, v) for k, v in mesh.point_sets.items()}
    pd.update({k: np.asarray(v, dtype=float) for k, v in (point_data or {}).items()})
    cd = {k: [np.asarray(v, dtype=float)] for k, v in (cell_data or {}).items()}
    sets = {k: np.asarray(v) for k, v in mesh.point_sets.items()} if point_sets else {}
    return meshio.Mesh(mesh.points, [(MESHIO_HEX[mesh.nodes_per_cell], mesh.cells)], point_data=pd,
                       cell_data=cd, point_sets=sets)


def _mask(n, idx):
    m = np.zeros(n, dtype=float)
    m[np.asarray(idx, dtype=np.int64)] = 1.0
    return m


def write_mesh(mesh: Mesh, path) -> Path:
    """Write a mesh alone, by suffix: ``.vtu`` through vtk, ``.xdmf``, ``.msh``, ... through meshio."""
    from gelkit.output import atomic_path

    path = Path(path)
    if path.suffix == ".vtu":
        from gelkit.vtkio import write_mesh_vtu

        return write_mesh_vtu(mesh, path)
    fmt = _format(path)
    if fmt == "xdmf":
        m = to_meshio(mesh)
        return write_xdmf_series(path, m.points, m.cells, [(0.0, m.point_data, {})])[0]
    with atomic_path(path) as tmp:
        _write(to_meshio(mesh), tmp, fmt)
    return path


def _format(path: Path) -> str:
    if path.suffix not in FORMATS:
        raise ValueError(f"{path}: unknown mesh format {path.suffix!r}; write .vtu or one of "
                         f"{', '.join(FORMATS)}")
    return FORMATS[path.suffix]


def _write(m, path, fmt):
    if fmt == "gmsh":
        m.write(path, file_format="gmsh", binary=True)   # its ASCII writer mangles numpy 2 scalars
    else:
        m.write(path, file_format=fmt)


def convert_series(pvd, formats) -> list[Path]:
    """Write the steps of a :class:`gelkit.vtkio.PVDWriter` again in ``formats``: ``"xdmf"``
    (NAME.xdmf + NAME.h5, every step at its PVD time) and ``"msh"`` (NAME.msh, the last step)."""
    import meshio

    base = pvd.path.parent
    steps = [(t, meshio.read(base / f)) for t, f in pvd.datasets]
    written = []
    if "xdmf" in formats:
        first = steps[0][1]
        written += write_xdmf_series(pvd.path.with_suffix(".xdmf"), first.points, first.cells,
                                     [(t, m.point_data, m.cell_data) for t, m in steps])
    if "msh" in formats:
        path = pvd.path.with_suffix(".msh")
        last = steps[-1][1]
        m = meshio.Mesh(last.points, last.cells, point_data=last.point_data,
                        cell_data={k: v for k, v in last.cell_data.items()})
        with _atomic(path) as tmp:
            _write(m, tmp, "gmsh")
        written.append(path)
    return written


def xdmf_data_format() -> str:
    """"HDF" (heavy data in NAME.h5) when h5py is installed, else "XML" (inline)."""
    from importlib.util import find_spec

    return "HDF" if find_spec("h5py") is not None else "XML"


def write_xdmf_series(path, points, cells, steps, data_format: str | None = None) -> list[Path]:
    """An XDMF time series (one mesh, data per time, meshio's TimeSeriesWriter); heavy data in
    ``NAME.h5`` when h5py is installed (``data_format`` "HDF", the ``gelkit[xdmf]`` extra), else
    inline in the XML ("XML"). Each file takes its name atomically, the .h5 before the .xdmf
    that names it (inside a run folder, both are the run's own files). Returns the files
    written, the .xdmf first."""
    import meshio

    data_format = data_format or xdmf_data_format()
    if data_format not in ("HDF", "XML"):
        raise ValueError(f"XDMF data format {data_format!r}: choose 'HDF' or 'XML'")
    if data_format == "HDF":
        import h5py
    import os
    import shutil
    import tempfile

    from gelkit.output import atomic_path

    path = Path(path)
    as_float = lambda d: {k: np.asarray(v, dtype=float) for k, v in d.items()}  # noqa: E731
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:  # written under the final names in a folder beside, then moved: the .xdmf names its .h5
        w = meshio.xdmf.TimeSeriesWriter(tmp / path.name, data_format=data_format)
        if data_format == "HDF":  # meshio 5.3 would open NAME.h5 in the working folder: open it here
            w.h5_filename = path.with_suffix(".h5").name
            w.h5_file = h5py.File(tmp / w.h5_filename, "w")
        try:
            w.write_points_cells(points, cells)
            for t, point_data, cell_data in steps:
                w.write_data(t, point_data=as_float(point_data),
                             cell_data={k: [np.asarray(b, dtype=float) for b in v] for k, v in cell_data.items()})
        finally:
            w.__exit__(None, None, None)                 # writes the .xdmf, closes the .h5
        files = ([path.with_suffix(".h5")] if data_format == "HDF" else []) + [path]
        for f in files:                              # the heavy data first, the index last
            with atomic_path(f) as part:
                os.replace(tmp / f.name, part)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return files[::-1]


def _atomic(path):
    from gelkit.output import atomic_path

    return atomic_path(path)


def read_mesh(path):
    """Read any mesh meshio knows (``meshio.read``); errors name the file."""
    import meshio

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mesh file")
    try:
        return meshio.read(path)
    except Exception as exc:  # meshio raises many kinds (ReadError, KeyError, AssertionError)
        raise ValueError(f"{path}: meshio could not read it ({type(exc).__name__}: {exc})") from exc
