"""Through cells reduced to their z-invariant (generalised plane strain) problem.

A rigid fiber running through the cell (L = l, paper Fig. 5) holds the cell's length, and the
cell, the fiber and the load are invariant along z. The equilibrium is then z-invariant too:
u_x and u_y do not depend on z, and u_z = (lam_par - 1) z + w(x, y) with lam_par the prescribed
stretch along the fiber (w = 0 on the eighth cell, whose plane z = 0 is a mirror plane). On such
a field the deformation gradient F is the same at every height, so every integrand of the
energy, its gradient and its tangent restricted to z-invariant variations is independent of z
and one quadrature point along z integrates it exactly.

The reduction has two parts, both exact on the z-invariant fields:

- :func:`tie_constraints`: every node's displacement follows the lowest node of its column
  (same x, y) -- u_x, u_y equal, u_z - g_z equal -- so u = T q + g keeps the constraints of the
  cell and the unknowns are one node layer's plus the macroscopic stretches;
- :class:`ZInvariantAssembler`: the cells' shape functions summed along their vertical axis
  (the collapsed basis N_a(x, y) of the column nodes, gradient without a z part), the in-plane
  Gauss rule of the element times the cell height, F_zz = lam_par from the prescribed stretch.
  Its element arrays are (n_a/3 or n_a/2 nodes) x 3 instead of n_a x 3 (hex27: 27 x 27 entries
  per cell instead of 81 x 81), at a third (hex27) or half (hex8) of the Gauss points.

A critical point of the reduced energy is one of the whole 3-D discretisation (the residual of
every node layer is its share of the reduced one, and the z-forces of a column cancel), so the
reduced run has the 3-D run's alpha_perp, alpha_par, A and energy (tests/fe/test_zinvariant.py).
The stability check of the reduced tangent covers the z-invariant perturbations only: modes
that vary along the fiber (within the cell's one period L) are excluded by the reduction.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.constraints import Constraints
from gelkit_builtins.fe.material import inv3

#: what the stability check of a reduced run covers (run.json, README)
STABILITY_COVERS = ("z-invariant perturbations (u_x, u_y independent of z, the cell length held "
                    "by the fiber); modes varying along the fiber are excluded by the reduction")


class Columns:
    """The node columns of a mesh extruded along z (every cell a vertical prism).

    ``rep`` (n_points,) the lowest node of each node's column, ``axis`` (n_cells,) the local
    lattice axis of each cell that runs along z, ``height`` (n_cells,) the signed z extent of
    the cell along that axis (top face minus bottom face)."""

    def __init__(self, rep, axis, height):
        self.rep, self.axis, self.height = rep, axis, height

    def __repr__(self):
        return (f"Columns({len(np.unique(self.rep))} columns of {len(self.rep)} nodes, "
                f"{len(self.axis)} prism cells)")


def prism_columns(mesh, element) -> tuple[Columns | None, str]:
    """(Columns, "") if every cell of ``mesh`` is a vertical prism (along one lattice axis its
    nodes keep x and y and z is affine, bottom and top flat), else (None, why). Columns are the
    nodes joined by the cells' vertical lattice lines; each starts on the bottom plane."""
    from scipy.sparse.csgraph import connected_components

    P, cells = mesh.points, mesh.cells
    tol = 1e-9 * float(np.ptp(P, axis=0).max())
    abc, o = element.abc, element.order
    axis = -np.ones(len(cells), dtype=np.int64)
    height = np.zeros(len(cells))
    lines = {}
    for d in range(3):
        e = [k for k in range(3) if k != d]
        key = abc[abc[:, d] == 0][:, e]
        rows = []
        for c in range(o + 1):   # the node c steps along axis d above each node of the face
            layer = np.flatnonzero(abc[:, d] == c)
            at = {tuple(k): i for k, i in zip(abc[layer][:, e], layer)}
            rows.append([at[tuple(k)] for k in key])
        rows = lines[d] = np.array(rows)                     # (o+1, n_face) lattice indices
        X = P[cells[:, rows]]                                # (n_c, o+1, n_face, 3)
        vertical = np.all(np.abs(X[..., :2] - X[:, :1, :, :2]) <= tol, axis=(1, 2, 3))
        z = X[..., 2]
        flat = np.all(np.abs(z - z[:, :, :1]) <= tol, axis=(1, 2))
        h = z[:, -1, 0] - z[:, 0, 0]
        affine = np.all(np.abs(z[:, :, 0] - z[:, :1, 0] - h[:, None] * np.arange(o + 1) / o) <= tol, axis=1)
        ok = vertical & flat & affine & (np.abs(h) > tol) & (axis < 0)
        axis[ok], height[ok] = d, h[ok]
    if np.any(axis < 0):
        return None, f"{int((axis < 0).sum())} of {len(cells)} cells are not vertical prisms"
    edges = [np.zeros((0, 2), dtype=np.int64)]
    for d, rows in lines.items():
        cc = cells[axis == d]
        edges += [np.column_stack([cc[:, rows[0]].ravel(), cc[:, rows[c]].ravel()]) for c in range(1, o + 1)]
    edges = np.concatenate(edges)
    n = len(P)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, col = connected_components(graph, directed=False)
    order = np.lexsort((P[:, 2], col))            # by column, then by height
    first = np.ones(n, dtype=bool)
    first[1:] = col[order[1:]] != col[order[:-1]]
    rep_of_col = np.empty(col.max() + 1, dtype=np.int64)
    rep_of_col[col[order[first]]] = order[first]
    rep = rep_of_col[col]
    if np.abs(P[rep, 2] - P[:, 2].min()).max() > tol:
        return None, "not every node column starts on the bottom plane (a fiber end inside the cell)"
    if np.abs(P[:, :2] - P[rep, :2]).max() > tol:
        return None, "a node column is not vertical"
    return Columns(rep, axis, height), ""


def tie_constraints(cons: Constraints, columns: Columns) -> Constraints:
    """The constraints u = T q + g restricted to z-invariant fields: every DOF takes the row of
    T of its column's lowest node (g is affine, so u - g is the same along a column), unused
    columns of T dropped. Raises ValueError if the tied fields leave the original constraint
    space (checked on a random field)."""
    rep = columns.rep
    rows = (3 * rep[:, None] + np.arange(3)).ravel()
    T = cons.T.tocsr()[rows]
    T.eliminate_zeros()
    used = np.zeros(cons.n_q, dtype=bool)
    used[T.indices] = True
    keep = np.flatnonzero(used)
    T = T[:, keep].tocsr()
    n_u = int(used[: cons.n_u].sum())
    n_m = len(keep) - n_u
    # every tied field must be one of the original constraint space: T_full q = T q' exactly
    rng = np.random.default_rng(0)
    v = T @ rng.standard_normal(T.shape[1])
    A = (cons.T.T @ cons.T).tocsc()
    from scipy.sparse.linalg import splu

    q = splu(A).solve(cons.T.T @ v)
    if np.linalg.norm(cons.T @ q - v) > 1e-9 * max(np.linalg.norm(v), 1.0):
        raise ValueError("the z-invariant tying leaves the cell's constraints (the nodes of a "
                         "column are constrained differently)")
    info = dict(cons.info)
    if "macro" in info:   # names of the macroscopic columns that remain
        info["macro"] = [name for name, k in zip(info["macro"], used[cons.n_u:]) if k]
    if "H_basis" in info:  # the macroscopic gradients of the columns that remain
        info["H_basis"] = info["H_basis"][used[cons.n_u:][: len(info["H_basis"])]]
    info["reduction"] = "z-invariant"
    rows = np.unique(rows)
    Tu_r = T[rows][:, :n_u].tocsc()
    select = rows[Tu_r.indices] if Tu_r.nnz == n_u and np.all(Tu_r.data == 1) else None
    return Constraints(T, cons.g, n_u, n_m, cons.kind, cons.stretch_of, info,
                       rows=rows, select=select)


class ZInvariantAssembler(Assembler):
    """:class:`Assembler` of a z-invariant field on an extruded mesh (module docstring).

    The residual and tangent act on the DOFs of each column's lowest node (the rows a tied
    constraint matrix reads: :func:`tie_constraints`); ``stretch_z`` is lam_par - 1, the
    prescribed stretch along the fiber that F_zz carries. Exact on z-invariant fields only."""

    def __init__(self, mesh, material, columns: Columns, stretch_z: float = 0.0,
                 formulation: str = "full", chunk: int | None = None):
        self.columns = columns
        self._stretch_z = float(stretch_z)
        super().__init__(mesh, material, formulation, chunk)

    def __repr__(self):
        return (f"ZInvariantAssembler({self.element.name} {self.formulation}, {self.mesh.n_cells} "
                f"prism cells, {len(np.unique(self.columns.rep))} columns, "
                f"{self.dV_qc.shape[0]} Gauss points per cell)")

    def _geometry(self, mesh):
        el, o, abc = self.element, self.element.order, self.element.abc
        cols = self.columns
        x, w = np.polynomial.legendre.leggauss(o + 1)
        n_face, n_q, n_c = (o + 1) ** 2, (o + 1) ** 2, mesh.n_cells
        self.N_aq = None
        dNdX = np.empty((n_face, 3, n_q, n_c))
        dV = np.empty((n_q, n_c))
        X_Iqc = np.empty((3, n_q, n_c))
        nodes = np.empty((n_c, n_face), dtype=np.int64)
        for d in range(3):
            cc = np.flatnonzero(cols.axis == d)
            if not len(cc):
                continue
            e = [k for k in range(3) if k != d]
            face = np.flatnonzero(abc[:, d] == 0)
            xi = np.zeros((3, n_q))
            g0, g1 = np.meshgrid(x, x, indexing="ij")
            xi[e[0]], xi[e[1]], xi[d] = g0.ravel(), g1.ravel(), -1.0
            w_q = np.outer(w, w).ravel() * 2.0     # the collapsed axis: length 2 in xi
            N, dN = el.shape(xi)
            N, dN = N[face], dN[face]
            dN[:, d] = 0.0                         # the collapsed function is constant along z
            X_aIc = np.transpose(mesh.points[mesh.cells[cc][:, face]], (1, 2, 0))
            J_IJqc = np.einsum("aIc,aJq->IJqc", X_aIc, dN)
            J_IJqc[2, d] = 0.5 * cols.height[cc][None, :]
            inv, det = inv3(J_IJqc)
            if np.any(det <= 0):
                raise ValueError("an extruded cell has a non-positive Jacobian")
            dNdX[..., cc] = np.einsum("aKq,KJqc->aJqc", dN, inv)
            dV[:, cc] = det * w_q[:, None]
            X_Iqc[..., cc] = np.einsum("aIc,aq->Iqc", X_aIc, N)
            nodes[cc] = cols.rep[mesh.cells[cc][:, face]]
        self.dNdX_aJqc, self.dV_qc, self.cell_nodes = dNdX, dV, nodes
        self.F_offset = np.array([0.0, 0.0, self._stretch_z])
        return X_Iqc[:2]  # P1 pressure: 1, x, y (its z mode vanishes on z-invariant fields)


def reduction_for(mesh, params_reduction: str, fiber_material, p_multigrid) -> tuple[Columns | None, str]:
    """(Columns, why) when the z-invariant reduction applies to ``mesh`` under
    ``solver.reduction``, else (None, why not)."""
    if params_reduction == "none":
        return None, "solver.reduction = \"none\""
    if mesh.info.get("fiber") != "through":
        return None, "the fiber does not run through the cell"
    if fiber_material != "rigid":
        return None, "the fiber is elastic (its length along z is an unknown)"
    if p_multigrid is True:
        return None, "p-multigrid needs the 3-D hex27 mesh"
    from gelkit_builtins.lagrange import element_for

    cols, why = prism_columns(mesh, element_for(mesh.nodes_per_cell))
    return cols, why or "through fiber, every cell a vertical prism"
