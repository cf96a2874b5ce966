"""Benchmark: the finest Gauss-Seidel's CPU time per nonzero with the DOF order as assembled and
with locality-improving node renumberings (not a test).

For each size it builds the K_uu of bench/bench_amg_scaling.py (capped l/d = 20, L/l = 2,
D = 40 nm cell, hex8 Q1/P0 mixed, tangent mid-way into the first load step) and times pyamg's
``gauss_seidel`` (symmetric, two sweeps: one pre-smoothing call of the default AMGSolver) and
one product K_uu @ x on the symmetric permutations P K_uu P^T of the node orders

  * ``as built``: the reduced unknowns as the constraints number them,
  * ``rcm``: reverse Cuthill-McKee of the node graph,
  * ``morton``: Morton (Z-order) of the node coordinates,

each keeping a node's DOFs together (gelkit_builtins.fe.ordering). Reported per order: CPU ns per
nonzero, its ratio to ``as built`` measured in the same run, and the mean |i - j| of the
nonzeros (the distance in memory of coupled DOFs). CPU times (single thread; the least of
``--repeat`` calls): on a shared machine wall time is not the smoother's. Run:

    PYTHONPATH=.:plugins python bench/bench_amg_ordering.py [--refine 3 6 11] [--repeat 5]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import gc  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.fe.geometric_aggregation import dof_nodes  # noqa: E402
from gelkit_builtins.fe.linsolve import reduce_blocks  # noqa: E402
from gelkit_builtins.fe.ordering import dof_permutation  # noqa: E402
from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CHI = (float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_I / ALPHA0**3, NV_VM)))


def tangent(refine, element="hex8"):
    """(K_uu, node of each DOF, node coordinates) of the bench_amg_scaling cell."""
    mesh = FiberCell(FiberCell.Params(element=element, d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0,
                                      refine=refine)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, CHI)
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg", formulation="mixed")).build(problem)
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI[0] + 0.004)
    K_uu = reduce_blocks(K, cons)[0]
    return K_uu, dof_nodes(cons)[0], np.asarray(mesh.points, dtype=float)


def time_gs(A, repeat):
    """CPU s of one symmetric two-sweep Gauss-Seidel call and of one product: the least of
    ``repeat`` calls each (on a loaded machine the least is the one least disturbed)."""
    from pyamg.relaxation.relaxation import gauss_seidel

    n = A.shape[0]
    x, b = np.zeros(n), np.random.default_rng(2).standard_normal(n)
    gauss_seidel(A, x, b, iterations=2, sweep="symmetric")  # warm
    gs, mv = [], []
    for _ in range(repeat):
        c0 = time.process_time()
        gauss_seidel(A, x, b, iterations=2, sweep="symmetric")
        c1 = time.process_time()
        A @ b
        mv.append(time.process_time() - c1)
        gs.append(c1 - c0)
    return min(gs), min(mv)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refine", type=int, nargs="*", default=[3, 6, 11])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--orders", nargs="*", default=["none", "rcm", "morton"])
    args = ap.parse_args(argv)
    print("capped l/d = 20 cell, hex8 mixed, K_uu; GS = gauss_seidel symmetric x2 (one pre-smoothing); "
          "CPU ns per nonzero, ratio to 'none' in the same run", flush=True)
    print(f"{'refine':>6} {'unknowns':>9} {'order':>7} {'mean|i-j|':>10} {'GS ns/nnz':>9} {'ratio':>6} "
          f"{'SpMV ns/nnz':>11} {'ratio':>6} {'perm cpu s':>10}", flush=True)
    for m in args.refine:
        gc.collect()
        K_uu, node, X = tangent(m)
        K_uu = K_uu.tocsr()
        base = None
        for order in args.orders:
            c0 = time.process_time()
            p = dof_permutation(node, X, order, K_uu)
            A = K_uu[p][:, p].tocsr()
            A.sort_indices()
            cp = time.process_time() - c0
            r = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
            spread = float(np.abs(r - A.indices).mean())
            del r
            gs, mv = time_gs(A, args.repeat)
            gs_n, mv_n = 1e9 * gs / A.nnz, 1e9 * mv / A.nnz
            base = base or (gs_n, mv_n)
            print(f"{m:>6} {A.shape[0]:>9} {order:>7} {spread:10.0f} {gs_n:9.2f} {gs_n / base[0]:6.2f} "
                  f"{mv_n:11.2f} {mv_n / base[1]:6.2f} {cp:10.2f}", flush=True)
            del A
        del K_uu


if __name__ == "__main__":
    main()
