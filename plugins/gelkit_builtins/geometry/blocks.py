"""Structured hexahedral blocks: 1-D node distributions, connectivity, merging, orientation.

A *block* is an ``(N0, N1, N2, 3)`` array of node coordinates on a structured grid. For hex8
elements the grid has one node per element corner; for hex27 it has ``2 n + 1`` nodes along an
axis of ``n`` elements (the mid-nodes are the block's map evaluated at parametric midpoints, so a
block whose face lies on a curved surface puts every mid-node on that surface too).
Everything here is numpy index arithmetic; there is no Python loop over elements.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

# the local lattice of each node (VTK order) is the core's, shared with the FE elements
from gelkit.mesh import HEX8_ABC, HEX27_ABC  # noqa: F401  (also used by tests)

ORDER = {"hex8": 1, "hex27": 2}
# VTK hexahedron faces (corner nodes), outward normals -x, +x, -y, +y, -z, +z.
HEX_FACES = np.array([[0, 4, 7, 3], [1, 2, 6, 5], [0, 1, 5, 4],
                      [3, 7, 6, 2], [0, 3, 2, 1], [4, 5, 6, 7]])


def local_abc(nodes_per_cell: int) -> np.ndarray:
    """Lattice positions (a, b, c) in {0..p} of the local nodes, VTK order."""
    return HEX8_ABC if nodes_per_cell == 8 else HEX27_ABC


def mirror_permutation(nodes_per_cell: int) -> np.ndarray:
    """Local node permutation that reflects an element in its first parametric axis."""
    abc = local_abc(nodes_per_cell)
    p = abc.max()
    flipped = abc.copy()
    flipped[:, 0] = p - flipped[:, 0]
    key = lambda x: (x[:, 0] * 9 + x[:, 1] * 3 + x[:, 2])  # noqa: E731
    lookup = np.empty(27, dtype=int)
    lookup[key(abc)] = np.arange(len(abc))
    return lookup[key(flipped)]


# ---------------------------------------------------------------- 1-D node distributions

def geometric_nodes(length: float, n: int, ratio: float) -> np.ndarray:
    """``n + 1`` nodes on [0, length], successive element sizes growing by ``ratio``."""
    if n < 1:
        return np.array([0.0])
    sizes = ratio ** np.arange(n, dtype=float)
    nodes = np.concatenate([[0.0], np.cumsum(sizes)])
    return length * nodes / nodes[-1]


def fit_grading(length: float, first: float, max_ratio: float = 1.5, n: int | None = None):
    """Element count and growth ratio of a graded 1-D mesh on ``length`` starting with ``first``.

    Without ``n``, the fewest elements whose growth ratio stays at most ``max_ratio``; the ratio
    is then solved so that the first element is ``first`` (uniform if even that is too many).
    """
    if n is None:
        if length <= 1.5 * first:
            return 1, 1.0
        n = int(np.ceil(np.log1p(length * (max_ratio - 1.0) / first) / np.log(max_ratio)))
    n = max(int(n), 1)
    if n * first >= length or n == 1:
        return n, 1.0
    from scipy.optimize import brentq  # here: scipy.optimize costs a mesh build ~0.2 s to import

    total = lambda q: first * (q ** n - 1.0) / (q - 1.0) - length  # noqa: E731
    hi = 2.0
    while total(hi) < 0:
        hi *= 2.0
    return n, brentq(total, 1.0 + 1e-12, hi, xtol=1e-14)


def subdivide(n0: int, ratio0: float, m: int) -> tuple[int, float]:
    """Count and geometric ratio of a level-0 distribution with every element split ``m`` ways.

    Level k is m = 2**k. The nodes of the level-0 distribution are every m-th node of the refined
    one, so a mesh nests in every mesh whose factor is a multiple of its own.
    """
    return n0 * m, ratio0 ** (1.0 / m)


def with_midpoints(nodes: np.ndarray, order: int) -> np.ndarray:
    """Insert the arithmetic midpoints between nodes (order 2) or return them (order 1)."""
    if order == 1:
        return nodes
    out = np.empty(2 * len(nodes) - 1)
    out[0::2] = nodes
    out[1::2] = 0.5 * (nodes[:-1] + nodes[1:])
    return out


# ---------------------------------------------------------------- connectivity

def block_cells(shape: tuple[int, int, int], order: int, mask=None) -> np.ndarray:
    """Connectivity of a structured node grid of ``shape`` (node indices in C order).

    ``mask`` (element-grid shape, bool) keeps only some elements.
    """
    n = [(s - 1) // order for s in shape]
    abc = HEX8_ABC if order == 1 else HEX27_ABC
    i, j, k = np.meshgrid(*[np.arange(m) * order for m in n], indexing="ij")
    if mask is not None:
        i, j, k = i[mask], j[mask], k[mask]
    base = np.ravel_multi_index((i.ravel(), j.ravel(), k.ravel()), shape)
    offsets = np.ravel_multi_index(abc.T, shape)
    return base[:, None] + offsets[None, :]


def boundary_mask(shape: tuple[int, int, int]) -> np.ndarray:
    """True on the six faces of a structured node grid."""
    m = np.zeros(shape, dtype=bool)
    m[0], m[-1], m[:, 0], m[:, -1], m[:, :, 0], m[:, :, -1] = (True,) * 6
    return m


class BlockSet:
    """Collects blocks (nodes, cells, merge candidates, flags) and merges coincident nodes."""

    def __init__(self, order: int):
        self.order = order
        self.points, self.cells, self.candidates, self.flags = [], [], [], {}
        self.n = 0

    def add(self, xyz: np.ndarray, mask=None, candidates=None, flags=None):
        """Add a block ``xyz`` (N0, N1, N2, 3); ``flags`` maps a name to a node-grid bool mask."""
        shape = xyz.shape[:3]
        self.points.append(xyz.reshape(-1, 3))
        self.cells.append(block_cells(shape, self.order, mask) + self.n)
        cand = boundary_mask(shape) if candidates is None else candidates
        self.candidates.append(np.flatnonzero(cand) + self.n)
        for name, f in (flags or {}).items():
            self.flags.setdefault(name, []).append(np.flatnonzero(f) + self.n)
        self.n += int(np.prod(shape))

    def merge(self, tol: float):
        """Merge nodes closer than ``tol``, drop unused ones; returns points, cells, flags."""
        points = np.concatenate(self.points)
        cells = np.concatenate(self.cells)
        cand = np.unique(np.concatenate(self.candidates))
        rep = merge_map(points, cand, tol)
        cells = rep[cells]
        used, inverse = np.unique(cells, return_inverse=True)
        cells = inverse.reshape(cells.shape)
        new_index = np.full(len(points), -1)
        new_index[used] = np.arange(len(used))
        flags = {}
        for name, idx in self.flags.items():
            f = new_index[rep[np.concatenate(idx)]]
            flags[name] = np.unique(f[f >= 0])
        return points[used], cells, flags


def merge_map(points: np.ndarray, candidates: np.ndarray, tol: float) -> np.ndarray:
    """Representative node of each node: coincident candidates map to the smallest index."""
    rep = np.arange(len(points))
    if len(candidates) < 2:
        return rep
    pairs = pairs_within(points[candidates], tol)
    if len(pairs) == 0:
        return rep
    m = len(candidates)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    smallest = np.full(m, m)
    np.minimum.at(smallest, label, np.arange(m))
    rep[candidates] = candidates[smallest[label]]
    return rep


def pairs_within(x: np.ndarray, tol: float) -> np.ndarray:
    """Every pair (i, j), i < j, of rows of ``x`` (n, 3) at most ``tol`` apart (Euclidean), as
    an (m, 2) array: what scipy's ``cKDTree(x).query_pairs(tol)`` finds, in numpy (so that a mesh build
    does not import scipy.spatial). Points are hashed to a grid of spacing ``tol``; two
    points within ``tol`` lie in the same or a neighbouring grid cell, so the pairs are found
    among the points of each cell and of its 26 neighbours."""
    n = len(x)
    if n < 2:
        return np.empty((0, 2), dtype=np.int64)
    g = np.floor((x - x.min(axis=0)) / tol).astype(np.int64)
    levels = [np.unique(g[:, a]) for a in range(3)]      # occupied grid lines per axis
    size = [len(v) for v in levels]
    if size[0] * size[1] * size[2] >= 2**62:           # pragma: no cover - beyond any mesh's size
        from scipy.spatial import cKDTree

        return np.unique(np.sort(cKDTree(x).query_pairs(tol, output_type="ndarray"), axis=1), axis=0)

    def rank(a, d):
        """Rank of grid line g + d along axis a among the occupied ones (-1: none there)."""
        r = np.searchsorted(levels[a], g[:, a] + d)
        hit = levels[a][np.minimum(r, size[a] - 1)] == g[:, a] + d
        return np.where(hit, r, -1)

    ranks = {(a, d): rank(a, d) for a in range(3) for d in (-1, 0, 1)}
    key = (ranks[0, 0] * size[1] + ranks[1, 0]) * size[2] + ranks[2, 0]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    found = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                rx, ry, rz = ranks[0, dx], ranks[1, dy], ranks[2, dz]
                target = np.where((rx >= 0) & (ry >= 0) & (rz >= 0), (rx * size[1] + ry) * size[2] + rz, -1)
                lo = np.searchsorted(sorted_key, target, "left")
                count = np.searchsorted(sorted_key, target, "right") - lo
                if not count.any():
                    continue
                i = np.repeat(np.arange(n), count)
                j = order[np.repeat(lo - np.cumsum(count) + count, count) + np.arange(count.sum())]
                keep = i < j
                found.append(np.stack([i[keep], j[keep]], axis=1))
    pairs = np.concatenate(found)
    close = ((x[pairs[:, 0]] - x[pairs[:, 1]]) ** 2).sum(axis=1) <= tol * tol
    return np.unique(pairs[close], axis=0)


def merge_exact(points: np.ndarray, cells: np.ndarray, candidates: np.ndarray):
    """Merge bitwise-identical candidate nodes (used after exact mirroring)."""
    rep = np.arange(len(points))
    _, first, inv = np.unique(points[candidates] + 0.0, axis=0, return_index=True,
                              return_inverse=True)
    rep[candidates] = candidates[first[inv.ravel()]]
    cells = rep[cells]
    used, inverse = np.unique(cells, return_inverse=True)
    new_index = np.full(len(points), -1)
    new_index[used] = np.arange(len(used))
    return points[used], inverse.reshape(cells.shape), new_index[rep]


def orient_positive(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Reflect (in local axis a) every element whose Jacobian at its centre is negative."""
    x = points[cells[:, :8]]                       # corners, VTK order
    ja = (x[:, 1] + x[:, 2] + x[:, 5] + x[:, 6]) - (x[:, 0] + x[:, 3] + x[:, 4] + x[:, 7])
    jb = (x[:, 2] + x[:, 3] + x[:, 6] + x[:, 7]) - (x[:, 0] + x[:, 1] + x[:, 4] + x[:, 5])
    jc = x[:, 4:].sum(axis=1) - x[:, :4].sum(axis=1)
    negative = np.einsum("ei,ei->e", np.cross(ja, jb), jc) < 0
    cells = cells.copy()
    cells[negative] = cells[negative][:, mirror_permutation(cells.shape[1])]
    return cells


def plane_sets(points: np.ndarray, half: tuple[float, float, float], tol: float) -> dict:
    """Nodes on the six planes of a positive-octant cell [0, half_x] x [0, half_y] x [0, half_z]:
    ``sym_x`` (x = 0) ... ``face_z`` (z = half_z), as index arrays; their coordinates are snapped
    onto the plane exactly (in place), so mirror images coincide bit for bit."""
    out = {}
    for axis, c in enumerate("xyz"):
        for name, value in ((f"sym_{c}", 0.0), (f"face_{c}", half[axis])):
            on = np.abs(points[:, axis] - value) <= tol
            points[on, axis] = value
            out[name] = np.flatnonzero(on)
    return out
