"""Structured box meshes (hex8 / hex27, VTK order) for tests and benchmarks.

The gel fills the box minus an optional square "fiber" prism of whole elements, whose surface
nodes form the ``fiber`` set (rigid). ``part="eighth"`` is the positive octant [0, lx] x [0, ly]
x [0, lz] with ``sym_*`` and ``face_*`` sets; ``part="whole"`` is [-lx, lx] x [-ly, ly] x [-lz, lz]
(the eighth mirrored) with ``face_x-`` ... sets and periodic node pairs. Without a fiber the
``fiber`` set is empty.
"""

from __future__ import annotations

import numpy as np

from gelkit.mesh import Mesh
from gelkit_builtins.lagrange import element_for


def box_mesh(n=(2, 2, 2), size=(1.0, 1.0, 1.0), element: str = "hex8", part: str = "eighth",
             fiber: tuple[int, int | None] | None = None) -> Mesh:
    """A box of n[0] x n[1] x n[2] elements per octant (eighth) or per half (whole).

    ``size`` is the eighth's extent (lx, ly, lz), i.e. D/2, D/2, L/2. ``fiber=(kf, kz)`` removes the
    elements with ix, iy < kf and iz < kz in the eighth (kz=None: through the box), mirrored for the
    whole cell; the remaining nodes on that prism's surface form the ``fiber`` set.
    """
    order = {"hex8": 1, "hex27": 2}[element]
    el = element_for(8 if order == 1 else 27)
    n = np.asarray(n, dtype=int)
    size = np.asarray(size, dtype=float)
    whole = part == "whole"
    ne = n * (2 if whole else 1)  # elements per direction
    nn = order * ne + 1
    lo = -size if whole else np.zeros(3)
    axes = [np.linspace(lo[d], size[d], nn[d]) for d in range(3)]
    P = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    nid = np.arange(P.shape[0]).reshape(tuple(nn))
    E = np.stack(np.meshgrid(*[np.arange(ne[d]) for d in range(3)], indexing="ij"), axis=-1).reshape(-1, 3)
    # element index in the eighth's frame (distance from the centre plane, in elements)
    Eo = np.where(E >= ne // 2, E - ne // 2, ne // 2 - 1 - E) if whole else E
    keep = np.ones(len(E), dtype=bool)
    if fiber is not None:
        kf, kz = fiber
        kz = n[2] if kz is None else kz
        keep = ~((Eo[:, 0] < kf) & (Eo[:, 1] < kf) & (Eo[:, 2] < kz))
    E = E[keep]
    base = order * E
    idx = base[:, None, :] + el.abc[None, :, :]
    cells = nid[idx[..., 0], idx[..., 1], idx[..., 2]]
    used = np.unique(cells)
    renum = -np.ones(P.shape[0], dtype=np.int64)
    renum[used] = np.arange(len(used))
    cells = renum[cells]
    P = P[used]
    tol = 1e-9 * size.max()
    sets = {}
    if fiber is not None:
        kf, kz = fiber
        h = size / n
        a, zf = kf * h[0], (n[2] if kz is None else kz) * h[2]
        infib = (np.abs(P[:, 0]) <= a + tol) & (np.abs(P[:, 1]) <= a + tol) & (np.abs(P[:, 2]) <= zf + tol)
        sets["fiber"] = np.nonzero(infib)[0]
    else:
        sets["fiber"] = np.zeros(0, dtype=np.int64)
    names = "xyz"
    pairs = {}
    for d in range(3):
        if whole:
            minus = np.nonzero(np.abs(P[:, d] + size[d]) < tol)[0]
            plus = np.nonzero(np.abs(P[:, d] - size[d]) < tol)[0]
            sets[f"face_{names[d]}-"], sets[f"face_{names[d]}+"] = minus, plus
            key = lambda q: np.round(np.delete(P[q], d, axis=1) / tol).astype(np.int64)  # noqa: E731
            km, kp = key(minus), key(plus)
            om = np.lexsort(km.T[::-1])
            op = np.lexsort(kp.T[::-1])
            pairs[names[d]] = np.stack([minus[om], plus[op]], axis=1)
        else:
            sets[f"sym_{names[d]}"] = np.nonzero(np.abs(P[:, d]) < tol)[0]
            sets[f"face_{names[d]}"] = np.nonzero(np.abs(P[:, d] - size[d]) < tol)[0]
    D, L = 2 * size[0], 2 * size[2]
    info = {"D": D, "L": L, "part": part, "element": element, "generator": "fe.box",
            "fiber": "none" if fiber is None else ("through" if fiber[1] is None else "capped")}
    return Mesh(P, cells, point_sets=sets, periodic_pairs=pairs, info=info)
