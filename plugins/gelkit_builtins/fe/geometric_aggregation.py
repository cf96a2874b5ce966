"""Geometric aggregation: an AMG aggregation strategy from the mesh's node coordinates.

Strength of connection from matrix entries fails on the body-fitted cell meshes: hex8 stencils
couple face neighbours with nearly zero (or positive) entries, so ``symmetric`` needs theta = 0,
which calls every neighbour strong. On elements stretched up to 20:1 (above the fiber tip the
Cartesian grid is fine across and coarse along z) aggregates then straddle the weak direction,
the point smoother cannot reach the error that varies along it, and CG iterations grow with
refinement (24 -> 39 -> 60 on the capped l/d = 20 cell; a scalar Laplacian on the same mesh
shows the same growth, a uniform box does not).

:class:`GeometricAggregation` aggregates nodes instead by a strength from the node coordinates:
j is a strong neighbour of i if |x_i - x_j| <= beta * (distance from i or from j to its nearest
neighbour), so aggregates grow along the short edges of a stretched element only
(semi-coarsening), and repeats this on the aggregates' centroids for every level. The three
components of a node stay in one aggregate. Measured (bench/bench_amg.py, capped cell hex8
Q1/P0 levels 0-2): 24/39/60 CG iterations with algebraic aggregation, 16/20/21 with
beta = 1.5, the three translations and two symmetric Gauss-Seidel sweeps before and after (one
sweep: 22/29/33 at beta = 2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def geometric_strength(G, X, beta):
    """Strength graph of the node graph G from coordinates X: i and j are strongly connected if
    |x_i - x_j| <= beta * (nearest-neighbour distance of i or of j), so every node keeps at least
    its nearest neighbour; weights 1/d^2, unit diagonal."""
    G = sp.csr_matrix(G, copy=True)
    G.setdiag(0)
    G.eliminate_zeros()
    r = np.repeat(np.arange(G.shape[0]), np.diff(G.indptr))
    c = G.indices
    d = np.linalg.norm(X[r] - X[c], axis=1)
    dmin = np.full(G.shape[0], np.inf)
    np.minimum.at(dmin, r, d)
    keep = (d <= beta * dmin[r]) | (d <= beta * dmin[c])
    S = sp.csr_matrix((1.0 / np.maximum(d[keep], 1e-300) ** 2, (r[keep], c[keep])), shape=G.shape)
    return (S + sp.identity(G.shape[0], format="csr")).tocsr()


def geometric_aggregates(G, X, beta=2.0, min_nodes=50, max_levels=10):
    """Node aggregations of every level (csr (n_nodes, n_aggregates), finest first): standard
    aggregation of the geometric strength graph, then the same on the aggregates' centroids
    with the graph of aggregates that touch."""
    from pyamg.aggregation.aggregate import standard_aggregation

    G = sp.csr_matrix((np.ones(len(G.indices)), G.indices, G.indptr), shape=G.shape)
    out = []
    while len(out) < max_levels - 1 and G.shape[0] > min_nodes:
        Agg = standard_aggregation(geometric_strength(G, X, beta))[0].tocsr().astype(float)
        if Agg.shape[1] >= G.shape[0]:
            break
        out.append(Agg)
        X = (Agg.T @ X) / np.asarray(Agg.sum(axis=0)).ravel()[:, None]
        G = (Agg.T @ G @ Agg).tocsr()
        G.data[:] = 1.0
    return out


def dof_nodes(cons):
    """Node and component of each local column of T (its first row: the node itself, or the
    first of a periodic pair)."""
    Tu = cons.T[:, : cons.n_u].tocsc()
    row = Tu.indices[Tu.indptr[:-1]]
    return row // 3, row % 3


class GeometricAggregation:
    """The aggregation strategy above: ``aggregate(K_uu, node, X, ...)`` returns pyamg's
    ``aggregate`` argument (one predefined aggregation per level, then ``standard``)."""

    name = "geometric"

    def __init__(self, beta: float = 2.0):
        if not beta > 0:
            raise ValueError(f"geometric aggregation needs beta > 0, got {beta!r}")
        self.beta = float(beta)
        self.n_aggregates: list[int] = []  # nodes per level of the last aggregation, finest first

    def __repr__(self):
        levels = f", nodes per level {self.n_aggregates}" if self.n_aggregates else ""
        return f"GeometricAggregation(beta={self.beta:g}{levels})"

    def key(self):
        return (self.name, self.beta)

    def aggregate(self, K_uu, node, X, min_nodes: int, max_levels: int):
        """pyamg ``aggregate`` list for the operator K_uu whose DOFs sit at nodes ``node``
        (n_dof,) with coordinates X[node]."""
        un, nid = np.unique(node, return_inverse=True)
        E = sp.csr_matrix((np.ones(len(nid)), (nid, np.arange(len(nid)))), shape=(len(un), len(nid)))
        pat = sp.csr_matrix((np.ones(len(K_uu.indices)), K_uu.indices, K_uu.indptr), shape=K_uu.shape)
        G = (E @ pat @ E.T).tocsr()
        aggs = geometric_aggregates(G, X[un], beta=self.beta, min_nodes=min_nodes, max_levels=max_levels)
        self.n_aggregates = [len(un)] + [a.shape[1] for a in aggs]
        if aggs:
            aggs[0] = (E.T @ aggs[0]).tocsr()  # node aggregates -> DOF aggregates
        return [("predefined", {"AggOp": a}) for a in aggs] + ["standard"]
