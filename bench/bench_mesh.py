"""Benchmark: time to build fiber-cell meshes of about 100k elements (not a test).

    PYTHONPATH=.:plugins python bench/bench_mesh.py [--repeat 3]

BLAS/OpenMP threads are pinned to one (set below, before numpy is imported), because unpinned
threads on a small shared machine make numpy timings erratic. The build includes merging,
named sets, face sets and the quality metrics (Jacobians at corners and Gauss points).
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

from gelkit_builtins.geometry.fiber_cell import FiberCell, Params  # noqa: E402

CASES = {
    "capped hex8 eighth": dict(d=10, l_over_d=20, L_over_l=1.2, D_over_d=5, element="hex8",
                               level=2, n_arc=4),
    "capped hex27 eighth": dict(d=10, l_over_d=20, L_over_l=1.2, D_over_d=5, element="hex27",
                                level=2, n_arc=4),
    "through hex27 whole": dict(d=10, l=30, L=30, D=40, element="hex27", part="whole",
                                level=3, n_fiber=10),
    "capped hex8 whole": dict(d=10, l_over_d=20, L_over_l=1.2, D_over_d=5, element="hex8",
                              part="whole", level=2, n_arc=2),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{'case':<22} {'cells':>8} {'points':>9} {'best s':>8} {'min SJ':>7}")
    for name, kw in CASES.items():
        params = Params(**kw)
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            mesh = FiberCell(params).build()
            best = min(best, time.perf_counter() - t0)
        print(f"{name:<22} {mesh.n_cells:>8} {mesh.n_points:>9} {best:>8.3f} "
              f"{mesh.info['min_scaled_jacobian']:>7.3f}")


if __name__ == "__main__":
    main()
