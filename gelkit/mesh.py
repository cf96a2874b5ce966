"""The mesh container shared by geometry generators and solvers (numpy only).

Hexahedra use VTK node order from the start (VTK_HEXAHEDRON = 12 with 8 nodes,
VTK_TRIQUADRATIC_HEXAHEDRON = 29 with 27 nodes), so output needs no reordering.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

VTK_CELL_TYPES = {8: 12, 27: 29}

#: lattice position (a, b, c) of each node in units of half an element, VTK node order:
#: VTK_HEXAHEDRON (8 corners) and VTK_TRIQUADRATIC_HEXAHEDRON (corners, 12 edge mid-nodes,
#: 6 face centres in VTK's face order, centre) -- checked against vtk's own cells in the tests
HEX27_ABC = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0],
                      [0, 0, 2], [2, 0, 2], [2, 2, 2], [0, 2, 2],
                      [1, 0, 0], [2, 1, 0], [1, 2, 0], [0, 1, 0],
                      [1, 0, 2], [2, 1, 2], [1, 2, 2], [0, 1, 2],
                      [0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1],
                      [0, 1, 1], [2, 1, 1], [1, 0, 1], [1, 2, 1],
                      [1, 1, 0], [1, 1, 2], [1, 1, 1]])
HEX8_ABC = HEX27_ABC[:8] // 2


@dataclass
class Mesh:
    """An unstructured hexahedral mesh of the gel.

    Attributes
    ----------
    points : (n_points, 3) float array of reference coordinates (nm).
    cells : (n_cells, 8 or 27) int array, VTK node order.
    point_sets : named node sets, e.g. ``fiber``, ``sym_x``, ``face_x`` (int index arrays).
    cell_sets : named element sets (int index arrays).
    periodic_pairs : for a whole periodic cell, ``{"x": (n,2), "y": ..., "z": ...}`` node pairs
        (minus-face node, plus-face node) that coincide after a shift by a, b or c.
    info : free-form description of the cell: ``D``, ``L``, ``d``, ``l``, ``part``
        ("whole" or "eighth"), ``fiber`` ("through" or "capped"), generator parameters.
    """

    points: np.ndarray
    cells: np.ndarray
    point_sets: dict[str, np.ndarray] = field(default_factory=dict)
    cell_sets: dict[str, np.ndarray] = field(default_factory=dict)
    periodic_pairs: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=float)
        self.cells = np.ascontiguousarray(self.cells, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {self.points.shape}")
        if self.cells.ndim != 2 or self.cells.shape[1] not in VTK_CELL_TYPES:
            raise ValueError(f"cells must have shape (m, 8) or (m, 27), got {self.cells.shape}")

    @property
    def nodes_per_cell(self) -> int:
        return self.cells.shape[1]

    @property
    def vtk_cell_type(self) -> int:
        return VTK_CELL_TYPES[self.nodes_per_cell]

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    def __repr__(self) -> str:
        """Cells, points, sets and the cell description (not the arrays)."""
        el = {8: "hex8", 27: "hex27"}[self.nodes_per_cell]
        ext = np.ptp(self.points, axis=0) if len(self.points) else np.zeros(3)
        sets = lambda d: ", ".join(f"{k} ({len(v)})" for k, v in d.items()) or "none"  # noqa: E731
        desc = ", ".join(f"{k}={self.info[k]}" for k in ("part", "fiber", "D", "L", "d", "l") if k in self.info)
        return (f"Mesh({self.n_cells} {el} cells, {self.n_points} points, extent "
                f"{' x '.join(f'{e:.4g}' for e in ext)}; point sets: {sets(self.point_sets)}; "
                f"cell sets: {sets(self.cell_sets)}; periodic: {', '.join(self.periodic_pairs) or 'none'}"
                + (f"; {desc})" if desc else ")"))
