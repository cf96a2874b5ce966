"""Fields of the symmetric eighth cell shown on the whole cell, and the eighth cut from a whole one.

The eighth (x, y, z >= 0) of a cell with the three mirror planes x = 0, y = 0, z = 0 is solved
with symmetry conditions; its whole cell is the eighth reflected by the eight sign patterns
s = (+-1, +-1, +-1) (:func:`gelkit_builtins.geometry.fiber_cell.mirror_whole`, whose node and
cell order this follows: copy k of eighth cell c is whole cell k * n_cells + c). A field maps
with the reflection S = diag(s): a scalar is copied, a vector u becomes S u (the displacement is
odd under each mirror: u_x(-x, y, z) = -u_x(x, y, z)), a tensor sigma becomes S sigma S
(sigma_xz changes sign under the mirror x -> -x, sigma_xx does not).
"""

from __future__ import annotations

from itertools import product

import numpy as np

from gelkit.mesh import Mesh

#: the eight sign patterns, in the copy order of ``mirror_whole``
SIGNS = np.array(list(product((1.0, -1.0), repeat=3)))


class EighthToWhole:
    """Map fields of an eighth-cell mesh onto its mirrored whole cell."""

    def __init__(self, eighth: Mesh):
        from scipy.spatial import cKDTree

        from gelkit_builtins.geometry.fiber_cell import mirror_whole

        missing = [s for s in ("sym_x", "sym_y", "sym_z") if s not in eighth.point_sets]
        if missing:
            raise ValueError(f"output_part = 'whole' needs an eighth cell with the mirror-plane node "
                             f"sets sym_x, sym_y, sym_z (missing: {', '.join(missing)})")
        self.eighth = eighth
        self.mesh = mirror_whole(eighth)
        self.mesh.info.update(part="whole", mirrored_from="eighth")
        for key in ("gel_volume", "gel_volume_exact", "fiber_volume", "fiber_volume_exact"):
            if key in eighth.info:                            # the eighth's volumes, times 8
                self.mesh.info[key] = 8 * eighth.info[key]
        scale = max(1.0, float(np.abs(eighth.points).max()))
        tree = cKDTree(self.mesh.points)
        node_kp = np.empty((len(SIGNS), eighth.n_points), dtype=np.int64)
        for k, s in enumerate(SIGNS):
            dist, node_kp[k] = tree.query(eighth.points * s)
            if dist.max() > 1e-9 * scale:
                raise ValueError("the mirrored eighth does not match its whole cell "
                                 f"(a node is {dist.max():.3g} off)")
        self.node_kp = node_kp
        """whole-cell node of copy k of eighth node p"""

    def __repr__(self):
        return f"EighthToWhole({self.eighth.n_cells} cells -> {self.mesh.n_cells})"

    def point(self, values: np.ndarray, kind: str = "scalar") -> np.ndarray:
        """A point field (n_points, ...) of the eighth on the whole cell."""
        values = np.asarray(values)
        out = np.empty((self.mesh.n_points, *values.shape[1:]), dtype=values.dtype)
        for k, s in enumerate(SIGNS):
            out[self.node_kp[k]] = _reflect(values, s, kind)
        return out

    def cell(self, values: np.ndarray, kind: str = "scalar") -> np.ndarray:
        """A cell field (n_cells, ...) of the eighth on the whole cell."""
        values = np.asarray(values)
        return np.concatenate([_reflect(values, s, kind) for s in SIGNS])


def _reflect(values: np.ndarray, s: np.ndarray, kind: str) -> np.ndarray:
    if kind == "scalar":
        return values
    if kind == "vector":
        return values * s
    if kind == "tensor":
        return values * (s[:, None] * s[None, :])
    raise ValueError(f"kind must be scalar, vector or tensor (got {kind!r})")


class WholeToEighth:
    """Restrict fields of a whole, mirror-symmetric cell to its eighth x, y, z >= 0."""

    def __init__(self, whole: Mesh):
        corners = whole.points[whole.cells[:, :8]]
        self.cells_kept = np.flatnonzero((corners.mean(axis=1) > 0).all(axis=1))
        used = np.unique(whole.cells[self.cells_kept])
        new = np.full(whole.n_points, -1)
        new[used] = np.arange(len(used))
        self.nodes_kept = used
        points = whole.points[used]
        kept = {k: new[v][new[v] >= 0] for k, v in whole.point_sets.items()}
        tol = 1e-9 * max(1.0, float(np.abs(points).max()))
        sets = {"fiber": kept.get("fiber", np.zeros(0, dtype=np.int64))}
        for axis, a in enumerate("xyz"):       # the eighth's names: mirror planes and outer faces
            sets[f"sym_{a}"] = np.flatnonzero(np.abs(points[:, axis]) <= tol)
            if f"face_{a}+" in kept:
                sets[f"face_{a}"] = kept[f"face_{a}+"]
        from gelkit_builtins.geometry.fiber_cell import named_cell_sets

        cells = new[whole.cells[self.cells_kept]]
        info = {**whole.info, "part": "eighth"}
        for key in ("gel_volume", "gel_volume_exact", "fiber_volume", "fiber_volume_exact"):
            if key in info:
                info[key] = info[key] / 8
        body = whole.cell_sets.get("fiber_body")         # a meshed (elastic) fiber's cells
        if body is not None:
            body = np.flatnonzero(np.isin(self.cells_kept, body))
        self.mesh = Mesh(points, cells, sets, named_cell_sets(cells, sets, body), info=info)

    def __repr__(self):
        return f"WholeToEighth({len(self.cells_kept)} of the whole cell's cells)"

    def point(self, values, kind: str = "scalar"):
        return np.asarray(values)[self.nodes_kept]

    def cell(self, values, kind: str = "scalar"):
        return np.asarray(values)[self.cells_kept]
