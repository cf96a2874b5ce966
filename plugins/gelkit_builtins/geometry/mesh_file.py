"""Geometry plugin ``mesh-file``: a user's hexahedral mesh of the periodic cell, read through meshio.

Any format meshio reads (VTU, XDMF, Gmsh ``.msh``, Abaqus ``.inp``, ...) with one block of 8- or
27-node hexahedra in VTK node order, the gel only (the rigid fiber is a hole). Named node sets,
found by name among meshio's ``point_sets`` or as 0/1 point data (``name`` or ``set_name``, as
gelkit writes them):

* ``fiber_set``: the nodes on the fiber surface (held by the rigid fiber); empty for no fiber;
* ``part = "whole"`` (the periodic cell of Eq. 15-16): the six faces ``face_x-``, ``face_x+``,
  ``face_y-``, ... (names in ``faces``). Periodic node pairs are matched by coordinates: every
  node of a minus face must have a partner on the plus face at the same coordinates off the
  axis (within ``tol`` times the cell size), else the mesh is refused with the mismatch;
* ``part = "eighth"`` (the symmetric eighth x, y, z >= 0): the mirror planes ``sym_x``,
  ``sym_y``, ``sym_z`` and the outer faces ``face_x``, ``face_y``, ``face_z``.

The mesh is read and checked when the case is validated, so a bad mesh stops the run before
any work (exit code 2). Lengths are in nm.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from gelkit.mesh import Mesh
from gelkit.schema import StrictModel

WHOLE_FACES = ("face_x-", "face_x+", "face_y-", "face_y+", "face_z-", "face_z+")
EIGHTH_SETS = ("sym_x", "sym_y", "sym_z", "face_x", "face_y", "face_z")
MESHIO_HEX = {"hexahedron": 8, "hexahedron27": 27}


class Params(StrictModel):
    """A hexahedral mesh file and the names of its node sets."""

    file: str
    """mesh file (any format meshio reads); a relative path is taken from the working folder"""
    part: Literal["whole", "eighth"] = "whole"
    """the whole periodic cell, or its symmetric eighth x, y, z >= 0"""
    fiber_set: str = "fiber"
    """node set on the fiber surface (rigid fiber); a set that does not exist means no fiber"""
    faces: dict[str, str] = {}
    """renamed node sets: gelkit's name -> the file's (e.g. {"face_x-" = "left"})"""
    tol: float = Field(1e-6, gt=0, lt=0.1)
    """tolerance of the periodic node matching, relative to the cell size"""

    @model_validator(mode="after")
    def _read_and_check(self):
        self.mesh()
        return self

    def mesh(self) -> Mesh:
        """The mesh, read and checked (cached per file, size and modification time)."""
        path = Path(self.file).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"no such mesh file {path} (file = {self.file!r})")
        st = os.stat(path)
        key = tuple(sorted(self.faces.items()))
        return _read(str(path), st.st_size, st.st_mtime_ns, self.part, self.fiber_set, key, self.tol)


@lru_cache(maxsize=8)
def _read(path, _size, _mtime, part, fiber_set, faces, tol) -> Mesh:
    from gelkit.meshio_io import read_mesh

    m = read_mesh(path)
    blocks = [b for b in m.cells if b.type in MESHIO_HEX]
    others = sorted({b.type for b in m.cells} - set(MESHIO_HEX) - {"quad", "quad9", "vertex", "line"})
    if len(blocks) != 1 or others:
        raise ValueError(f"{path}: needs one block of hexahedra (hexahedron or hexahedron27); found "
                         f"{', '.join(f'{b.type} ({len(b.data)})' for b in m.cells) or 'no cells'}")
    cells = np.asarray(blocks[0].data, dtype=np.int64)
    used = np.unique(cells)
    new = np.full(len(m.points), -1)
    new[used] = np.arange(len(used))
    points = np.asarray(m.points, dtype=float)[used]
    if points.shape[1] == 2:
        raise ValueError(f"{path}: a 2-D mesh; the cell needs 3-D hexahedra")
    rename = dict(faces)
    wanted = WHOLE_FACES if part == "whole" else EIGHTH_SETS

    def node_set(name, required=True):
        key = rename.get(name, name)
        idx = _find_set(m, key)
        if idx is None:
            if required:
                have = sorted(set(m.point_sets) | set(m.point_data))
                raise ValueError(f"{path}: no node set {key!r} (the {part} cell's {name}); the file "
                                 f"has {', '.join(have) or 'no named sets'}; rename with "
                                 f"faces = {{\"{name}\" = \"...\"}}")
            return np.zeros(0, dtype=np.int64)
        idx = new[idx]
        return np.unique(idx[idx >= 0])

    sets = {name: node_set(name) for name in wanted}
    sets["fiber"] = node_set(fiber_set, required=False)
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = float((hi - lo).max())
    info = {"part": part, "source_file": path, "element": f"hex{cells.shape[1]}",
            "D": float(hi[0] - lo[0]) * (2 if part == "eighth" else 1),
            "L": float(hi[2] - lo[2]) * (2 if part == "eighth" else 1)}
    pairs = {}
    if part == "whole":
        for axis, a in enumerate("xyz"):
            pairs[a] = match_periodic(points, sets[f"face_{a}-"], sets[f"face_{a}+"], axis,
                                      tol * size, where=path)
        top, bottom = sets["face_z+"], sets["face_z-"]
    else:
        top, bottom = sets["face_z"], sets["sym_z"]
    fib = np.zeros(len(points), dtype=bool)
    fib[sets["fiber"]] = True
    info["fiber"] = ("none" if not fib.any() else
                     "through" if fib[top].any() and fib[bottom].any() else "capped")
    from gelkit_builtins.geometry.fiber_cell import face_sets

    return Mesh(points, cells, sets, face_sets(cells, sets, len(points)), pairs, info)


def _find_set(m, key):
    if key in m.point_sets:
        return np.asarray(m.point_sets[key], dtype=np.int64)
    for name in (key, f"set_{key}"):
        if name in m.point_data:
            return np.flatnonzero(np.asarray(m.point_data[name]).reshape(len(m.points), -1)[:, 0] > 0)
    return None


def match_periodic(points, minus, plus, axis: int, tol: float, where="mesh") -> np.ndarray:
    """(minus node, plus node) pairs with the same coordinates off ``axis`` (within ``tol``).

    Refuses faces that do not match: different node counts, or a node without a partner (the
    error gives the worst node's coordinates and its distance to the nearest plus-face node)."""
    from scipy.spatial import cKDTree

    a = "xyz"[axis]
    other = [i for i in range(3) if i != axis]
    if len(minus) == 0 or len(minus) != len(plus):
        raise ValueError(f"{where}: periodic faces along {a} do not match: face_{a}- has {len(minus)} "
                         f"nodes, face_{a}+ has {len(plus)}")
    dist, j = cKDTree(points[plus][:, other]).query(points[minus][:, other])
    worst = int(np.argmax(dist))
    if dist[worst] > tol or len(np.unique(j)) != len(j):
        x = points[minus[worst]]
        raise ValueError(f"{where}: periodic faces along {a} do not match: node {int(minus[worst])} at "
                         f"({x[0]:.6g}, {x[1]:.6g}, {x[2]:.6g}) on face_{a}- has no partner on "
                         f"face_{a}+ (nearest {dist[worst]:.3g} nm away, tolerance {tol:.3g} nm); "
                         f"{int((dist > tol).sum())} of {len(minus)} nodes unmatched")
    return np.stack([minus, plus[j]], -1)


class MeshFile:
    """Geometry plugin ``mesh-file``: a hexahedral mesh read through meshio, periodic pairs matched."""

    Params = Params
    requires_modules: ClassVar[tuple[str, ...]] = ("meshio",)

    def __init__(self, params: Params):
        self.params = params

    def __repr__(self):
        return f"MeshFile({self.params.file!r}, part={self.params.part!r})"

    def estimate(self) -> dict:
        """Cells and nodes of the file's mesh (read once at validation), for the size check."""
        m = self.params.mesh()
        return {"cells": m.n_cells, "points": m.n_points, "nodes_per_cell": m.nodes_per_cell,
                "hint": "use a coarser mesh file"}

    def build(self) -> Mesh:
        m = self.params.mesh()
        return Mesh(m.points.copy(), m.cells.copy(), dict(m.point_sets), dict(m.cell_sets),
                    dict(m.periodic_pairs), dict(m.info))
