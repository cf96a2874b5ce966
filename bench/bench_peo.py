"""Benchmark: the Fig. 3 PEO A_max grid (19 x 16) against the constant-chi map on the same grid.

    python bench/bench_peo.py [--repeat 5]

Speed is reported as a ratio against a baseline measured in the same run (the constant-chi
closed-form map on the same grid), since this shared machine is noisy. BLAS threads pinned.
"""

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.models.peo import PEODormidontova  # noqa: E402
from gelkit_builtins.theory.amax import amax_grid  # noqa: E402


def best_of(f, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    phi, eps = np.meshgrid(np.linspace(0.05, 0.275, 19), np.linspace(-0.5, 1.0, 16), indexing="ij")
    peo, chi = PEODormidontova(PEODormidontova.Params()), ConstantChi()
    t_peo = best_of(lambda: amax_grid(peo, 0.8, 0.002, phi, eps), a.repeat)
    t_chi = best_of(lambda: amax_grid(chi, 0.8, 0.002, phi, eps), a.repeat)
    print(f"PEO Fig. 3 grid ({phi.size} points): {t_peo:.3f} s")
    print(f"constant-chi grid, same points: {t_chi:.4f} s  (PEO/constant-chi = {t_peo / t_chi:.0f}x)")


if __name__ == "__main__":
    main()
