"""Element geometry: Lagrange shape functions of hex8/hex27, Jacobians, quality, volume.

Parametric coordinates are in [0, 1]^3 (VTK's convention). The scaled Jacobian at a point is
``det J / (|J_1| |J_2| |J_3|)`` with ``J_i`` the columns of the Jacobian; at the corners of a hex8
this is Verdict's corner scaled Jacobian. Aspect ratio is the edge ratio: longest over shortest
of the twelve corner-to-corner edges.
"""

from __future__ import annotations

import numpy as np

from gelkit.mesh import HEX8_ABC
from gelkit_builtins.lagrange import element_for, gauss_hex  # the one Lagrange hexahedron


def shape_functions(xi: np.ndarray, nodes_per_cell: int):
    """N (q, a) and dN/dxi (q, a, 3) at parametric points ``xi`` (q, 3) in [0, 1]^3, VTK order
    (the element of :mod:`gelkit_builtins.lagrange`, whose reference cell is [-1, 1]^3)."""
    N_aq, dNdxi_aJq = element_for(nodes_per_cell).shape(2.0 * np.asarray(xi, dtype=float).T - 1.0)
    return N_aq.T, 2.0 * dNdxi_aJq.transpose(2, 0, 1)


def gauss_points(n: int):
    """Tensor Gauss-Legendre rule with ``n`` points per axis on [0, 1]^3: points, weights."""
    xi_Jq, w_q = gauss_hex(n)
    return 0.5 * (xi_Jq.T + 1.0), w_q / 8.0


def jacobians(points: np.ndarray, cells: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Jacobian matrices dx/dxi, shape (n_cells, q, 3, 3), at parametric points ``xi``."""
    _, dn = shape_functions(xi, cells.shape[1])                    # (q, a, 3)
    q, a, _ = dn.shape
    x_eia = points[cells].transpose(0, 2, 1)                       # (e, 3, a)
    j_eiqj = x_eia @ dn.transpose(1, 0, 2).reshape(a, q * 3)       # one BLAS product
    return j_eiqj.reshape(len(cells), 3, q, 3).transpose(0, 2, 1, 3)


def det3(j: np.ndarray) -> np.ndarray:
    """Determinants of (..., 3, 3) matrices, written out (much faster than LU for 3 x 3)."""
    a, b, c = j[..., 0, :], j[..., 1, :], j[..., 2, :]
    return (a[..., 0] * (b[..., 1] * c[..., 2] - b[..., 2] * c[..., 1])
            - a[..., 1] * (b[..., 0] * c[..., 2] - b[..., 2] * c[..., 0])
            + a[..., 2] * (b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0]))


def _scaled(j: np.ndarray) -> np.ndarray:
    det = det3(j)
    norms = np.sqrt(np.einsum("...ij,...ij->...j", j, j).prod(axis=-1))
    return det / norms, det


def quality(points: np.ndarray, cells: np.ndarray, chunk: int = 20000) -> dict:
    """Minimum Jacobian and scaled Jacobian (corners and Gauss points), worst edge ratio, volume."""
    npc = cells.shape[1]
    order = 1 if npc == 8 else 2
    g, wg = gauss_points(order + 1)
    corners = HEX8_ABC.astype(float)
    xi = np.concatenate([corners, g])
    min_sj, min_det, volume = np.inf, np.inf, 0.0
    for start in range(0, len(cells), chunk):
        c = cells[start:start + chunk]
        sj, det = _scaled(jacobians(points, c, xi))
        min_sj = min(min_sj, sj.min())
        min_det = min(min_det, det.min())
        volume += float((det[:, 8:] @ wg).sum())
    return {"min_scaled_jacobian": float(min_sj), "min_jacobian": float(min_det),
            "max_aspect_ratio": float(edge_ratio(points, cells).max()), "volume": volume}


_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                   [0, 4], [1, 5], [2, 6], [3, 7]])


def edge_ratio(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Longest over shortest corner edge of each element."""
    e = points[cells[:, _EDGES[:, 1]]] - points[cells[:, _EDGES[:, 0]]]
    sq = np.einsum("eki,eki->ek", e, e)
    return np.sqrt(sq.max(axis=1) / sq.min(axis=1))


def cell_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Volume of each element by Gauss quadrature (exact for the isoparametric map's det J)."""
    g, wg = gauss_points(2 if cells.shape[1] == 8 else 3)
    return det3(jacobians(points, cells, g)) @ wg
