"""Locality orderings of the reduced unknowns (gelkit_builtins.fe.ordering)."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from gelkit_builtins.fe.ordering import ORDERS, _spread_bits, dof_permutation, morton_keys


def _grid(n=6, seed=0):
    """Nodes of an n^3 grid numbered at random, 3 DOFs per node (node-major), and an SPD
    operator on them: the 7-point graph Laplacian (+ identity) times a 3x3 SPD block."""
    rng = np.random.default_rng(seed)
    ijk = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    perm = rng.permutation(len(ijk))
    X = ijk[perm].astype(float) * [1.0, 2.0, 0.5]  # node k sits at grid point perm[k]; stretched axes
    where = np.empty(len(ijk), dtype=np.int64)
    where[perm] = np.arange(len(ijk))  # grid point -> node number
    idx = np.arange(len(ijk)).reshape(n, n, n)
    rows, cols = [], []
    for ax in range(3):
        a = np.take(idx, np.arange(n - 1), axis=ax).ravel()
        b = np.take(idx, np.arange(1, n), axis=ax).ravel()
        rows += [where[a], where[b]]
        cols += [where[b], where[a]]
    r, c = np.concatenate(rows), np.concatenate(cols)
    G = sp.csr_matrix((-np.ones(len(r)), (r, c)), shape=(len(ijk),) * 2)
    G = G + sp.diags(1.0 - np.asarray(G.sum(axis=1)).ravel())
    block = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    K = sp.kron(G, block, format="csr")
    node = np.repeat(np.arange(len(ijk)), 3)
    return K, node, X


def _spread(A):
    r = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    return float(np.abs(r - A.indices).mean())


@pytest.mark.parametrize("order", ORDERS)
def test_permutation_keeps_nodes_together_and_solve(order):
    K, node, X = _grid()
    p = dof_permutation(node, X, order, K)
    assert np.array_equal(np.sort(p), np.arange(len(node)))  # a permutation
    # each node's three DOFs are consecutive and in their order
    assert (node[p].reshape(-1, 3) == node[p][::3, None]).all()
    assert np.array_equal(p.reshape(-1, 3) - p[::3, None], np.tile([0, 1, 2], (len(p) // 3, 1)))
    # the symmetric permutation solves the same system
    b = np.random.default_rng(1).standard_normal(K.shape[0])
    x = spla.spsolve(K.tocsc(), b)
    y = np.empty_like(b)
    y[p] = spla.spsolve(K[p][:, p].tocsc(), b[p])
    assert np.max(np.abs(x - y)) <= 1e-10 * np.max(np.abs(x))


@pytest.mark.parametrize("order", ["rcm", "morton"])
def test_orderings_bring_coupled_dofs_closer(order):
    """On a randomly numbered grid, coupled DOFs lie n^3 / 3 apart on average; both orders
    bring them to within a few grid planes (n^2 nodes, 3 n^2 DOFs)."""
    n = 6
    K, node, X = _grid(n)
    p = dof_permutation(node, X, order, K)
    assert _spread(K) > 0.25 * 3 * n**3
    assert _spread(K[p][:, p].tocsr()) < 3 * n**2


def test_morton_keys_interleave_bits():
    rng = np.random.default_rng(3)
    q = rng.integers(0, 2**21, size=(50, 3), dtype=np.uint64)

    def interleave(x, y, z):
        return sum(((int(x) >> b & 1) << 3 * b) | ((int(y) >> b & 1) << 3 * b + 1) | ((int(z) >> b & 1) << 3 * b + 2)
                   for b in range(21))

    spread = [_spread_bits(q[:, k]) for k in range(3)]
    got = spread[0] | (spread[1] << np.uint64(1)) | (spread[2] << np.uint64(2))
    assert [int(g) for g in got] == [interleave(*row) for row in q]
    # keys of the unit cube's corners: x is the lowest bit, then y, then z
    corners = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
    k = morton_keys(corners)
    full = _spread_bits(np.array([2**21 - 1], dtype=np.uint64))[0]
    assert [int(v) for v in k] == [0, int(full), int(full) << 1, int(full) << 2, 2**63 - 1]


def test_bad_order_and_missing_input():
    K, node, X = _grid(3)
    with pytest.raises(ValueError, match="ordering must be one of none, rcm, morton"):
        dof_permutation(node, X, "hilbert", K)
    with pytest.raises(ValueError, match="needs the operator"):
        dof_permutation(node, X, "rcm")
    with pytest.raises(ValueError, match="needs the node coordinates"):
        dof_permutation(node, None, "morton")
