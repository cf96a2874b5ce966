"""p-multigrid for hex27: the prolongation from the hex8 (Q1) space on the same vertices into the
hex27 (Q2) space, in the reduced DOFs of the constraints.

Smoothed aggregation straight on the Q2 stencil pays for its 27-node couplings on every level it
builds (prolongation smoothing and the Galerkin product of a 125-column stencil). The standard
remedy for high-order elements: the first coarse space is the Q1 space of the same mesh, Q1 in
Q2 exactly (each hex27 node takes the trilinear interpolant of its cell's 8 corners: 1 at a
corner, 1/2 on an edge, 1/4 on a face, 1/8 at the centre), A_1 = P^T A P is the hex8-sized
operator of the same discretisation, and smoothed aggregation (geometric on the vertices) goes on
from there. The three translations are in Q1, so the near-nullspace restricts exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from gelkit.mesh import HEX8_ABC, HEX27_ABC


def q1_in_q2_weights() -> np.ndarray:
    """(27, 8) weights of the 8 corners at each hex27 node (VTK order): trilinear interpolation."""
    a = HEX27_ABC[:, None, :] / 2.0  # node position in [0, 1]^3
    c = HEX8_ABC[None, :, :].astype(float)  # corner position in {0, 1}^3
    return np.prod(np.where(c == 1.0, a, 1.0 - a), axis=2)


def node_prolongation(cells: np.ndarray, n_points: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """(P (n_points, n_points) csr with nonzero columns at the vertices only, vertex node ids):
    nodal values of the Q1 interpolant of vertex values, for a hex27 mesh."""
    if cells.shape[1] != 27:
        raise ValueError(f"p-multigrid needs a hex27 mesh, got {cells.shape[1]} nodes per cell")
    W_kj = q1_in_q2_weights()
    k, j = np.nonzero(W_kj > 0)
    rows = cells[:, k].ravel()
    cols = cells[:, j].ravel()
    vals = np.broadcast_to(W_kj[k, j], (len(cells), len(k))).ravel()
    S = sp.csr_matrix((vals, (rows, cols)), shape=(n_points, n_points))
    C = sp.csr_matrix((np.ones_like(vals), (rows, cols)), shape=(n_points, n_points))
    S.data /= C.data  # each (node, corner) pair was added once per cell that shares it
    return S, np.unique(cells[:, :8])


def reduced_prolongation(cells, n_points, cons):
    """(P_u (n_u, n_c) csr, coarse columns (n_c,) into the local DOFs): Q1 -> Q2 in the reduced
    DOFs u = T_u q. A local DOF of the coarse space is a local column whose node (its first row:
    the node itself, or the first of a periodic pair) is a vertex."""
    P_nodes, vertices = node_prolongation(cells, n_points)
    Tu = cons.T[:, : cons.n_u].tocsc()
    first = Tu.indices[Tu.indptr[:-1]]
    is_vertex = np.zeros(n_points, dtype=bool)
    is_vertex[vertices] = True
    coarse = np.flatnonzero(is_vertex[first // 3])
    P_full = sp.kron(P_nodes, sp.identity(3), format="csr")
    P_u = (P_full[first] @ Tu[:, coarse]).tocsr()
    P_u.eliminate_zeros()
    return P_u, coarse
