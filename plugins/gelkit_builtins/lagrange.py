"""Lagrange hexahedra in VTK node order and their Gauss quadrature (numpy only).

The one home of the hex basis: it sits below both the geometry generator (element quality,
volumes: :mod:`gelkit_builtins.geometry.quality`) and the FE solver (:mod:`gelkit_builtins.fe`),
so neither imports the other.

``hex8`` is VTK_HEXAHEDRON (trilinear), ``hex27`` VTK_TRIQUADRATIC_HEXAHEDRON (triquadratic).
Reference coordinates are xi in [-1, 1]^3. Shape-function arrays carry the node index first and
the quadrature point last: ``N_aq``, ``dNdxi_aJq``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gelkit.mesh import HEX8_ABC as _HEX8_ABC, HEX27_ABC as _HEX27_ABC  # VTK node lattice


def _lagrange_1d(order: int, x: np.ndarray):
    """1-D Lagrange polynomials on equidistant nodes of [-1, 1] and their derivatives, (k, q)."""
    x = np.asarray(x, dtype=float)
    if order == 1:
        L = np.stack([(1 - x) / 2, (1 + x) / 2])
        dL = np.stack([-0.5 * np.ones_like(x), 0.5 * np.ones_like(x)])
    elif order == 2:
        L = np.stack([x * (x - 1) / 2, 1 - x**2, x * (x + 1) / 2])
        dL = np.stack([x - 0.5, -2 * x, x + 0.5])
    else:  # pragma: no cover - guarded by Element
        raise ValueError(f"order must be 1 or 2, got {order}")
    return L, dL


def gauss_hex(n: int):
    """Tensor Gauss-Legendre rule with n points per direction: (xi_Jq (3, n^3), w_q)."""
    x, w = np.polynomial.legendre.leggauss(n)
    X = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=0).reshape(3, -1)
    W = np.einsum("i,j,k->ijk", w, w, w).ravel()
    return X, W


@dataclass(frozen=True)
class Element:
    """A Lagrange hexahedron: ``name``, polynomial ``order``, VTK lattice of its nodes."""

    name: str
    order: int
    abc: np.ndarray  # (n_nodes, 3) lattice positions in {0..order}

    @property
    def n_nodes(self) -> int:
        return len(self.abc)

    @property
    def xi_nodes(self) -> np.ndarray:
        """Reference coordinates of the nodes, (n_nodes, 3)."""
        return self.abc * (2.0 / self.order) - 1.0

    def default_quadrature(self):
        """Full integration: 2x2x2 for hex8, 3x3x3 for hex27."""
        return gauss_hex(self.order + 1)

    def shape(self, xi_Jq: np.ndarray):
        """Shape functions and reference gradients at points xi_Jq (3, q): (N_aq, dNdxi_aJq)."""
        xi_Jq = np.atleast_2d(np.asarray(xi_Jq, dtype=float))
        L, dL = zip(*(_lagrange_1d(self.order, xi_Jq[J]) for J in range(3)))
        a, b, c = self.abc.T
        N_aq = L[0][a] * L[1][b] * L[2][c]
        dNdxi_aJq = np.stack([dL[0][a] * L[1][b] * L[2][c],
                              L[0][a] * dL[1][b] * L[2][c],
                              L[0][a] * L[1][b] * dL[2][c]], axis=1)
        return N_aq, dNdxi_aJq


HEX8 = Element("hex8", 1, _HEX8_ABC)
HEX27 = Element("hex27", 2, _HEX27_ABC)
ELEMENTS = {8: HEX8, 27: HEX27}


def element_for(nodes_per_cell: int) -> Element:
    """The element of a mesh by its nodes per cell (8 or 27)."""
    try:
        return ELEMENTS[nodes_per_cell]
    except KeyError:
        raise ValueError(f"no hexahedron with {nodes_per_cell} nodes; choose 8 (hex8) or 27 (hex27)") from None
