"""Boundary conditions by exact elimination: u = T q + g.

``q`` holds the free nodal displacements (``n_u`` "local" columns of T, one non-zero per row
except for periodic images) followed by ``n_m`` macroscopic unknowns (columns that couple to
whole faces). ``g`` is an affine displacement field (zero, or the homogeneous prestretched state)
that every constraint is satisfied by; q = 0 gives u = g. No penalties (a penalty tie
would cost accuracy in alpha).

Eighth cell (mirror-symmetric cell, positive octant):
    rigid fiber: u = g on ``fiber``; symmetry planes: u_d = 0 on ``sym_d``;
    outer faces stay plane: u_d = g_d + q_d on ``face_d`` with one free q_d per face whose
    conjugate force (the face's resultant) vanishes at equilibrium. A face DOF that meets the
    fiber (through fiber) or is prescribed (prestretch along z) is fixed.
Whole periodic cell (Eq. 15-16):
    u(X + c) - u(X) = H c for every periodic node pair, H = H_g + sum_k q_k B_k the macroscopic
    displacement gradient (the dummy-node DOFs c' - c = H c). The B_k span the H that keep the
    rigid fiber's periodic images fixed (H o = H_g o for fiber image offsets o), leave H_zz free
    unless it is prescribed, and are symmetric when there is no fiber (rotations would be free).
    Without a fiber one node near the centre is pinned (translations).
A second rigid fiber, point set ``fiber_free`` (packed-cell's hexagonal array: a fiber that is
not a periodic image of the first): on the eighth it translates with the plane faces it touches;
on the whole cell it is one rigid body u = g + t + (H - H_g) o over its pieces (o the lattice
offset of each piece), t three more macroscopic unknowns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp


@dataclass
class Constraints:
    """u = T q + g. ``T`` is (n_dof, n_u + n_m) CSR; the last n_m columns are macroscopic."""

    T: sp.csr_matrix
    g: np.ndarray
    n_u: int
    n_m: int
    kind: str
    stretch_of: object  # callable u -> (3,) macroscopic stretches (from the reference)
    info: dict = field(default_factory=dict)
    #: the only DOFs the assembler's residual and tangent touch (a reduced assembler), or None
    rows: np.ndarray | None = None
    #: with ``rows``: the one row of ``rows`` in each local column of T when T restricted to
    #: ``rows`` selects (K_uu = K[select][:, select]), else None
    select: np.ndarray | None = None

    @property
    def n_q(self) -> int:
        return self.n_u + self.n_m

    @cached_property
    def T_u(self) -> sp.csr_matrix:
        """The local columns of T (made once: slicing T is a copy, once per reduced tangent)."""
        return self.T[:, : self.n_u]

    @cached_property
    def T_m(self) -> sp.csr_matrix:
        """The macroscopic columns of T."""
        return self.T[:, self.n_u:]

    @cached_property
    def T_u_rows(self) -> np.ndarray:
        """The row of each local column of T_u (made once), where T_u is a pure selection (one
        unit entry per column, the ``eighth`` constraints): K_uu = K[T_u_rows][:, T_u_rows]."""
        return self.T_u.tocsc().indices

    def expand(self, q):
        return self.T @ q + self.g

    def stretches(self, u):
        return np.asarray(self.stretch_of(u), dtype=float)


def _affine(points, Hg):
    return (points @ np.asarray(Hg).T).ravel()


def eighth_constraints(mesh, Hg=None, fix_z: bool = False) -> Constraints:
    """Symmetry planes, rigid fiber and plane outer faces for the eighth (positive octant).

    ``Hg`` : diagonal affine gradient of g (prestretched homogeneous state), default 0.
    ``fix_z`` : prescribe the z face (macroscopic stretch along the fiber held at g's).
    """
    n = mesh.n_points
    ps = mesh.point_sets
    Hg = np.zeros((3, 3)) if Hg is None else np.asarray(Hg, float)
    g = _affine(mesh.points, Hg)
    status = np.zeros((n, 3), dtype=np.int64)  # 0 free, -1 fixed, 1+d macro d
    fiber = np.asarray(ps.get("fiber", []), dtype=np.int64)
    for d, name in enumerate("xyz"):
        face = np.asarray(ps[f"face_{name}"], dtype=np.int64)
        status[face, d] = 1 + d
    macro_fixed = np.zeros(3, dtype=bool)
    macro_fixed[2] |= fix_z
    # a face DOF that is also on the fiber fixes that face
    for d in range(3):
        if np.any(status[fiber, d] == 1 + d):
            macro_fixed[d] = True
    for d, name in enumerate("xyz"):
        sym = np.asarray(ps[f"sym_{name}"], dtype=np.int64)
        if np.any(status[sym, d] > 0):
            raise ValueError(f"nodes on both sym_{name} and face_{name}: the eighth cell has zero size")
        status[sym, d] = -1
    status[fiber, :] = -1
    _ride_faces(ps, status, macro_fixed)
    for d in range(3):
        if macro_fixed[d]:
            status[status[:, d] == 1 + d, d] = -1
    st = status.ravel()
    free = np.nonzero(st == 0)[0]
    n_u = len(free)
    macro_ids = [d for d in range(3) if not macro_fixed[d]]
    col_of_macro = {d: n_u + k for k, d in enumerate(macro_ids)}
    rows = [free]
    cols = [np.arange(n_u)]
    for d in macro_ids:
        r = np.nonzero(st == 1 + d)[0]
        rows.append(r)
        cols.append(np.full(len(r), col_of_macro[d]))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    T = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * n, n_u + len(macro_ids)))
    face_nodes = [np.asarray(ps[f"face_{c}"], dtype=np.int64)[0] for c in "xyz"]
    X_face = np.array([mesh.points[face_nodes[d], d] for d in range(3)])

    def stretch_of(u):
        U = u.reshape(-1, 3)
        return np.array([1 + U[face_nodes[d], d] / X_face[d] for d in range(3)])

    return Constraints(T, g, n_u, len(macro_ids), "eighth", stretch_of,
                       {"macro": ["face_" + "xyz"[d] for d in macro_ids], "fixed_faces": macro_fixed.tolist()})


def _ride_faces(ps, status, macro_fixed, axes: str = "xyz", cell: str = "eighth-cell"):
    """A rigid ``fiber_free`` (the hexagonal quarter's fiber at the corner x = a, y = b) translates
    with the plane faces it touches, along each of ``axes``: u_d = g_d + q_d on all its nodes if it
    touches face_d; held (u_d = g_d) if it touches sym_d, which also fixes face_d when it touches
    both (a fiber through the cell). A direction it touches neither is an unknown rigid translation
    (not supported by the ``cell`` constraints)."""
    body = np.asarray(ps.get("fiber_free", []), dtype=np.int64)
    if len(body) == 0:
        return
    for d, name in enumerate(axes):
        on_face = np.isin(body, ps[f"face_{name}"]).any()
        on_sym = np.isin(body, ps[f"sym_{name}"]).any()
        if on_sym:
            status[body, d] = -1
            macro_fixed[d] |= bool(on_face)
        elif on_face:
            status[body, d] = 1 + d
        else:
            raise ValueError(f"fiber_free touches neither sym_{name} nor face_{name}: its rigid "
                             f"translation along {name} is not supported by the {cell} constraints")


def _periodic_masters(mesh):
    """master node and offset X_node - X_master of every node under the periodic pairs."""
    n = mesh.n_points
    master = np.arange(n)
    for _ in range(4):  # corners need three hops
        changed = False
        for pairs in mesh.periodic_pairs.values():
            pairs = np.asarray(pairs, dtype=np.int64)
            m, s = pairs[:, 0], pairs[:, 1]
            new = master[m]
            upd = master[s] != new
            if np.any(upd):
                master[s[upd]] = new[upd]
                changed = True
        if not changed:
            break
    # resolve chains
    for _ in range(4):
        master = master[master]
    offset = mesh.points - mesh.points[master]
    return master, offset


def periodic_constraints(mesh, Hg=None, fix_zz: bool = False) -> Constraints:
    """Periodic BCs with free macroscopic displacement gradient (Eq. 15-16) for the whole cell."""
    n = mesh.n_points
    Hg = np.zeros((3, 3)) if Hg is None else np.asarray(Hg, float)
    g = _affine(mesh.points, Hg)
    master, offset = _periodic_masters(mesh)
    fiber = np.asarray(mesh.point_sets.get("fiber", []), dtype=np.int64)
    fixed_node = np.zeros(n, dtype=bool)
    fixed_node[fiber] = True
    if len(fiber) == 0:
        masters = np.unique(master)
        c = mesh.points.mean(axis=0)
        pin = masters[np.argmin(np.linalg.norm(mesh.points[masters] - c, axis=1))]
        fixed_node[pin] = True
    body = np.asarray(mesh.point_sets.get("fiber_free", []), dtype=np.int64)
    in_body = np.zeros(n, dtype=bool)
    in_body[body] = True
    body_offset, body_self = _rigid_pieces(mesh, body)
    is_slave = master != np.arange(n)
    bad = fixed_node & is_slave & ~fixed_node[master]
    if np.any(bad):
        raise ValueError("a fiber node's periodic image is not on the fiber; the fiber must be periodic")
    # constraints on H (vectorised row-major, 9 entries)
    rows = []
    fo = np.concatenate([offset[fixed_node & is_slave], body_self])
    if len(fo):
        _, sv, Vt = np.linalg.svd(fo, full_matrices=False)
        O = Vt[sv > 1e-9 * sv.max()]
        for o in O:
            for i in range(3):
                r = np.zeros((3, 3))
                r[i] = o
                rows.append(r.ravel())
    if fix_zz:
        r = np.zeros((3, 3))
        r[2, 2] = 1
        rows.append(r.ravel())
    if len(fiber) == 0:
        for i, j in ((0, 1), (0, 2), (1, 2)):
            r = np.zeros((3, 3))
            r[i, j], r[j, i] = 1, -1
            rows.append(r.ravel())
    if rows:
        C = np.array(rows)
        _, sv, Vt = np.linalg.svd(C)
        rank = int((sv > 1e-9).sum())
        B = Vt[rank:]
    else:
        B = np.eye(9)
    B = B.reshape(-1, 3, 3)
    n_m = len(B)
    # local columns: free dofs of master nodes
    free_master = (~is_slave) & (~fixed_node) & (~in_body)
    col = -np.ones((n, 3), dtype=np.int64)
    col[free_master] = np.arange(3 * free_master.sum()).reshape(-1, 3)
    n_u = int(3 * free_master.sum())
    col_node = col[master]  # slave dofs follow their master
    live = ~fixed_node & ~in_body
    r_idx = (3 * np.arange(n)[:, None] + np.arange(3)).astype(np.int64)
    mask = live[:, None] & (col_node >= 0)
    rows_l, cols_l = r_idx[mask], col_node[mask]
    # macro columns: (B_k o)_i for slave dofs
    sl = np.nonzero(is_slave & live)[0]
    Bo_kni = np.einsum("kij,nj->kni", B, offset[sl])
    rows_m = np.broadcast_to(r_idx[sl][None], Bo_kni.shape).ravel()
    cols_m = np.broadcast_to((n_u + np.arange(n_m))[:, None, None], Bo_kni.shape).ravel()
    vals_m = Bo_kni.ravel()
    if len(body):  # rigid fiber_free: u = g + t + (H - H_g) o_piece, t three more macro columns
        Bo_kni = np.einsum("kij,nj->kni", B, body_offset)
        rows_m = np.concatenate([rows_m, np.broadcast_to(r_idx[body][None], Bo_kni.shape).ravel(),
                                 r_idx[body].ravel()])
        cols_m = np.concatenate([cols_m, np.broadcast_to((n_u + np.arange(n_m))[:, None, None],
                                                         Bo_kni.shape).ravel(),
                                 np.broadcast_to(n_u + n_m + np.arange(3), (len(body), 3)).ravel()])
        vals_m = np.concatenate([vals_m, Bo_kni.ravel(), np.ones(3 * len(body))])
        n_m += 3
    keep = np.abs(vals_m) > 0
    T = sp.csr_matrix((np.concatenate([np.ones(len(rows_l)), vals_m[keep]]),
                       (np.concatenate([rows_l, rows_m[keep]]), np.concatenate([cols_l, cols_m[keep]]))),
                      shape=(3 * n, n_u + n_m))
    # macroscopic stretches from one pair per direction
    pair0 = {d: np.asarray(mesh.periodic_pairs[c], dtype=np.int64)[0] for d, c in enumerate("xyz")}

    def stretch_of(u):
        U = u.reshape(-1, 3)
        out = []
        for d in range(3):
            m, s = pair0[d]
            c = mesh.points[s, d] - mesh.points[m, d]
            out.append(1 + (U[s, d] - U[m, d]) / c)
        return np.array(out)

    return Constraints(T, g, n_u, n_m, "periodic", stretch_of, {"H_basis": B})


def _rigid_pieces(mesh, body):
    """Lattice offset of each ``fiber_free`` node's piece and the body's own periods.

    The pieces of the rigid body (cell-connected parts of ``fiber_free``, e.g. the four corner
    quarters of the hexagonal whole cell) are periodic images of one fiber: a piece reached from
    the first through periodic pairs sits at the sum of their period vectors o. A piece reached
    twice with different o (a fiber through the cell along z) is the same body in another period:
    those differences are returned as periods the macroscopic gradient must keep (H o = H_g o)."""
    if len(body) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    from scipy.sparse.csgraph import connected_components

    n = mesh.n_points
    local = -np.ones(n, dtype=np.int64)
    local[body] = np.arange(len(body))
    lc = local[mesh.cells]                          # body index of each cell node, -1 off it
    has = lc >= 0
    anchor = lc[np.arange(len(lc)), has.argmax(axis=1)]   # each cell's first body node
    rows, cols = np.broadcast_to(anchor[:, None], lc.shape)[has], lc[has]
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(body),) * 2)
    n_piece, piece = connected_components(graph, directed=False)
    links = [np.zeros((0, 5))]       # (piece of minus node, piece of plus node, period vector)
    for pairs in mesh.periodic_pairs.values():
        m, s = np.asarray(pairs, dtype=np.int64).T
        ok = (local[m] >= 0) & (local[s] >= 0)
        m, s = m[ok], s[ok]
        links.append(np.column_stack([piece[local[m]], piece[local[s]],
                                      np.round(mesh.points[s] - mesh.points[m], 12)]))
    links = np.unique(np.concatenate(links), axis=0)
    o_piece = np.full((n_piece, 3), np.nan)
    o_piece[0] = 0.0
    periods = []
    for _ in range(n_piece):         # breadth first over the few pieces
        for pm, ps_, *vec in links:
            pm, ps_, vec = int(pm), int(ps_), np.array(vec)
            for a, b, v in ((pm, ps_, vec), (ps_, pm, -vec)):
                if np.isnan(o_piece[a, 0]):
                    continue
                if np.isnan(o_piece[b, 0]):
                    o_piece[b] = o_piece[a] + v
                elif not np.allclose(o_piece[b], o_piece[a] + v):
                    periods.append(o_piece[a] + v - o_piece[b])
    if np.isnan(o_piece).any():
        raise ValueError("fiber_free has pieces that no periodic pair links to the others")
    return o_piece[piece], np.array(periods).reshape(-1, 3)


def zperiodic_constraints(mesh, Hg=None, fix_z: bool = False) -> Constraints:
    """Mirror planes across the fibers, periodic along them (packed-cell's staggered fibers).

    In x and y as the eighth cell: u_d = 0 on ``sym_d``, the plane faces ``face_d`` move by one
    free q_d each (a rigid fiber touching face_d fixes it). Along z the cell is periodic:
    u(x, y, L) - u(x, y, 0) = (H_zz - H_g,zz) L e_z + H_g (L e_z) for the pairs ``periodic_pairs['z']``,
    H_zz one more macroscopic unknown (fixed by ``fix_z``); x and y displacements repeat (the
    mirror planes make H_xz = H_yz = 0). The rigid ``fiber`` is held (u = g); a rigid
    ``fiber_free`` moves with the faces it touches in x and y (held on a mirror plane) and
    translates freely along z (one more unknown t_z). Neither fiber may cross z = 0 or L.
    """
    n = mesh.n_points
    ps = mesh.point_sets
    Hg = np.zeros((3, 3)) if Hg is None else np.asarray(Hg, float)
    g = _affine(mesh.points, Hg)
    pairs = np.asarray(mesh.periodic_pairs["z"], dtype=np.int64)
    master, slave = pairs[:, 0], pairs[:, 1]
    period = float(mesh.points[slave[0], 2] - mesh.points[master[0], 2])
    status = np.zeros((n, 3), dtype=np.int64)  # 0 free, -1 fixed, 1+d macro face d, 3 t_z
    fiber = np.asarray(ps.get("fiber", []), dtype=np.int64)
    body = np.asarray(ps.get("fiber_free", []), dtype=np.int64)
    for rigid in (fiber, body):
        if np.isin(rigid, pairs).any():
            raise ValueError("a rigid fiber crosses the periodic faces z = 0, L of a z-periodic cell")
    macro_fixed = np.zeros(3, dtype=bool)
    for d, name in enumerate("xy"):
        face = np.asarray(ps[f"face_{name}"], dtype=np.int64)
        status[face, d] = 1 + d
        if np.any(np.isin(fiber, face)):
            macro_fixed[d] = True
        status[np.asarray(ps[f"sym_{name}"], dtype=np.int64), d] = -1
    status[fiber, :] = -1
    _ride_faces(ps, status, macro_fixed, axes="xy", cell="z-periodic")
    status[body, 2] = 3
    for d in range(2):
        if macro_fixed[d]:
            status[status[:, d] == 1 + d, d] = -1
    is_slave = np.zeros(n, dtype=bool)
    is_slave[slave] = True
    own = status.copy()
    own[slave] = -2                                  # slaves take their masters' columns
    free = np.flatnonzero(own.ravel() == 0)
    col = -np.ones(3 * n, dtype=np.int64)
    col[free] = np.arange(len(free))
    n_u = len(free)
    col = col.reshape(n, 3)
    col[slave] = np.where(status[slave] == 0, col[master], -1)
    macro = [d for d in range(2) if not macro_fixed[d]]
    names = [f"face_{'xy'[d]}" for d in macro]
    mcol = {d: n_u + k for k, d in enumerate(macro)}
    k = n_u + len(macro)
    zz = None if fix_z else k
    k += 0 if fix_z else 1
    names += [] if fix_z else ["H_zz"]
    tz = k if len(body) else None
    k += 1 if len(body) else 0
    names += ["t_z"] if len(body) else []
    r_idx = 3 * np.arange(n)[:, None] + np.arange(3)
    rows, cols, vals = [r_idx[col >= 0]], [col[col >= 0]], [np.ones(int((col >= 0).sum()))]
    for d in macro:
        r = r_idx[status[:, d] == 1 + d, d]
        rows.append(r), cols.append(np.full(len(r), mcol[d])), vals.append(np.ones(len(r)))
    if zz is not None:
        rows.append(r_idx[slave, 2]), cols.append(np.full(len(slave), zz)), vals.append(np.full(len(slave), period))
    if tz is not None:
        rows.append(r_idx[body, 2]), cols.append(np.full(len(body), tz)), vals.append(np.ones(len(body)))
    T = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * n, k))
    face_nodes = [np.asarray(ps[f"face_{c}"], dtype=np.int64)[0] for c in "xy"]
    X_face = np.array([mesh.points[face_nodes[d], d] for d in range(2)])
    m0, s0 = master[0], slave[0]

    def stretch_of(u):
        U = u.reshape(-1, 3)
        return np.array([1 + U[face_nodes[0], 0] / X_face[0], 1 + U[face_nodes[1], 1] / X_face[1],
                         1 + (U[s0, 2] - U[m0, 2]) / period])

    return Constraints(T, g, n_u, k - n_u, "z-periodic", stretch_of,
                       {"macro": names, "fixed_faces": macro_fixed[:2].tolist()})


def constraints_for(mesh, Hg=None, fix_par: bool = False) -> Constraints:
    """The eighth-cell, z-periodic or periodic constraints, by ``mesh.info['part']`` (default:
    eighth)."""
    part = mesh.info.get("part", "eighth")
    if part == "eighth":
        return eighth_constraints(mesh, Hg, fix_par)
    if part == "z-periodic":
        return zperiodic_constraints(mesh, Hg, fix_par)
    if part == "whole":
        if not mesh.periodic_pairs:
            raise ValueError("a whole cell needs mesh.periodic_pairs for periodic BCs")
        return periodic_constraints(mesh, Hg, fix_par)
    raise ValueError(f"mesh.info['part'] must be 'eighth' or 'whole', got {part!r}")
