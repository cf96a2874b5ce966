"""Node merging finds exactly the pairs scipy's k-d tree finds (the numpy grid hash that replaced
it, so that a mesh build does not import scipy.spatial)."""

import subprocess
import sys

import numpy as np
import pytest

from gelkit_builtins.geometry.blocks import merge_map, pairs_within


@pytest.mark.parametrize("seed", range(40))
def test_pairs_within_equals_the_kd_tree(seed):
    cKDTree = pytest.importorskip("scipy.spatial").cKDTree
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    x = rng.random((n, 3)) * rng.choice([1.0, 30.0, 1e3])
    if seed % 3 == 0:
        x = np.round(x, 1)                                # many points on grid lines
    dup = rng.integers(0, n, n // 2)                     # near-coincident copies, as blocks share faces
    x = np.concatenate([x, x[dup] + rng.normal(scale=1e-10, size=(len(dup), 3))])
    for tol in (1e-9, 1e-3, 0.1, 0.7):
        ours = pairs_within(x, tol)
        ref = cKDTree(x).query_pairs(tol, output_type="ndarray")
        ref = np.unique(np.sort(ref, axis=1), axis=0) if len(ref) else np.empty((0, 2), dtype=np.int64)
        np.testing.assert_array_equal(ours, ref)
        d = np.linalg.norm(x[ours[:, 0]] - x[ours[:, 1]], axis=1)
        assert (d <= tol).all()


def test_merge_map_sends_each_cluster_to_its_smallest_index():
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1e-12], [1, 1e-12, 0], [0, 1e-12, 0], [5, 5, 5]], float)
    rep = merge_map(x, np.arange(6), 1e-9)
    np.testing.assert_array_equal(rep, [0, 1, 0, 1, 0, 5])


def test_building_a_mesh_does_not_import_scipy_spatial_or_optimize():
    code = ("import sys\nfrom gelkit_builtins.geometry.fiber_cell import FiberCell, Params\n"
            "FiberCell(Params(d=10, l=30, L=30, D_over_d=3, element='hex27', level=1)).build()\n"
            "bad = [m for m in ('scipy.spatial', 'scipy.optimize', 'scipy.special') if m in sys.modules]\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
