"""Locality orderings of the reduced unknowns: a permutation that numbers coupled DOFs close together.

Gauss-Seidel and the sparse products of a V-cycle read x at the columns of each row; when the
DOFs a row couples lie far apart in memory (the reduced unknowns of a cell mesh number nodes
in the order of the mesh's blocks, so neighbours across a block seam are far apart), the reads
miss the cache once the vectors outgrow it. The orders here renumber the nodes and keep the
DOFs of a node together and in their order:

* ``"rcm"``: reverse Cuthill-McKee of the node graph (the pattern of K_uu on nodes): a small
  bandwidth;
* ``"morton"``: Morton (Z-order) of the node coordinates, each axis scaled to 21 bits;
* ``"none"``: the identity.

bench/bench_amg_ordering.py measures the finest smoother's CPU time per nonzero with each.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

ORDERS = ("none", "rcm", "morton")


def _spread_bits(v):
    """The low 21 bits of v (uint64) spread to every third bit (Morton interleave)."""
    v = v & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_keys(X):
    """Morton (Z-order) key of each point of X (n, 3), every axis scaled to [0, 2^21)."""
    X = np.asarray(X, dtype=float)
    lo, hi = X.min(axis=0), X.max(axis=0)
    q = ((X - lo) / np.where(hi > lo, hi - lo, 1.0) * (2**21 - 1)).astype(np.uint64)
    return _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))


def node_graph(K, node):
    """(unique nodes, node of each DOF as an index into them, the node graph: the pattern of K
    gathered onto nodes, csr)."""
    un, nid = np.unique(node, return_inverse=True)
    E = sp.csr_matrix((np.ones(len(nid)), (nid, np.arange(len(nid)))), shape=(len(un), len(nid)))
    K = sp.csr_matrix(K)
    pat = sp.csr_matrix((np.ones(len(K.indices)), K.indices, K.indptr), shape=K.shape)
    return un, nid, (E @ pat @ E.T).tocsr()


def dof_permutation(node, X, order: str, K=None):
    """Permutation p of the DOFs (new DOF k is old DOF p[k]) that numbers the nodes in ``order``
    (one of :data:`ORDERS`) and keeps each node's DOFs together in their order.

    ``node`` (n_dof,): the mesh node of each DOF; ``X``: node coordinates (``"morton"``);
    ``K``: the operator, whose pattern is the node graph (``"rcm"``)."""
    node = np.asarray(node)
    n = len(node)
    if order == "none":
        return np.arange(n)
    if order == "rcm":
        if K is None:
            raise ValueError("the 'rcm' ordering needs the operator K (its pattern is the node graph)")
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        _, nid, G = node_graph(K, node)
        rank = np.empty(G.shape[0], dtype=np.int64)
        rank[reverse_cuthill_mckee(G, symmetric_mode=True)] = np.arange(G.shape[0])
        key = rank[nid]
    elif order == "morton":
        if X is None:
            raise ValueError("the 'morton' ordering needs the node coordinates X")
        key = morton_keys(np.asarray(X, dtype=float)[node])
    else:
        raise ValueError(f"ordering must be one of {', '.join(ORDERS)}; got {order!r}")
    return np.lexsort((np.arange(n), node, key)).astype(np.int64)
