"""Benchmark: A_max map throughput against a plain scalar brentq loop, measured in one run.

    python bench/bench_amax.py [--n 200] [--scalar-points 400]

Prints points per second for the vectorised protocol (200 x 200 grid x 3 Nv/V_m, as in
Fig. 2) and for a scalar loop (scipy.optimize.brentq per equation, the obvious baseline) on
a random subset of the same points, and their ratio. Pin BLAS threads for repeatable figures
(OMP_NUM_THREADS=1 is set below before numpy is imported).
"""

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory import flory_rehner as fr  # noqa: E402
from gelkit_builtins.theory.amax import amax_grid  # noqa: E402


def scalar_point(alpha0, nv_vm, phi_i, eps):
    """The protocol point by point with brentq (unique-root case), the baseline."""
    chi_i = fr.chi_free(phi_i, nv_vm)
    chi_f = fr.chi_free(phi_i / alpha0**3, nv_vm)
    lam = phi_i ** (-1 / 3) * (1 + eps)
    g = lambda p, c: float(fr.chi_constrained(p, nv_vm, lam)) - c  # noqa: E731
    ci = brentq(g, 1e-12, 1 - 1e-15, args=(chi_i,), xtol=1e-300, rtol=8.9e-16)
    cf = brentq(g, 1e-12, 1 - 1e-15, args=(chi_f,), xtol=1e-300, rtol=8.9e-16)
    return (cf / ci) ** 0.5


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--scalar-points", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    model = ConstantChi()
    phi, eps = np.meshgrid(np.linspace(0.0025, 0.5, a.n), np.linspace(-0.5, 1.0, a.n), indexing="ij")
    nvs = [1e-2, 1e-3, 1e-4]
    best = np.inf
    for _ in range(a.repeat):
        t = time.perf_counter()
        maps = [amax_grid(model, 0.8, n, phi, eps) for n in nvs]
        best = min(best, time.perf_counter() - t)
    n_vec = phi.size * len(nvs)
    rng = np.random.default_rng(0)
    idx = rng.choice(phi.size, a.scalar_points, replace=False)
    t = time.perf_counter()
    ref = [scalar_point(0.8, 1e-3, phi.flat[k], eps.flat[k]) for k in idx]
    t_scalar = time.perf_counter() - t
    err = np.max(np.abs(np.array(ref) - maps[1]["A_max"].flat[idx]))
    vec_rate, scalar_rate = n_vec / best, a.scalar_points / t_scalar
    print(f"vectorised: {n_vec} points in {best:.3f} s -> {vec_rate:,.0f} points/s")
    print(f"scalar brentq loop: {a.scalar_points} points in {t_scalar:.3f} s -> {scalar_rate:,.0f} points/s")
    print(f"speed-up {vec_rate / scalar_rate:.1f}x; max |A_max difference| {err:.2e}")


if __name__ == "__main__":
    main()
