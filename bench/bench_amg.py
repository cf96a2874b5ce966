"""Benchmark of the AMG-CG linear solver on the fiber-cell tangents (not a test).

For each cell / element / level it builds one tangent (the reference state mid-way into the first
load step, chi_i + 0.004, as in tests/fe/test_amg.py), solves it with a seeded random right-hand
side to a relative residual of 1e-8 with each AMG configuration, and reports CG iterations, the
convergence factor, setup and Krylov time, time per CG iteration and the operator complexity;
with ``--direct`` also one SuperLU solve of the same system (factorisation + solve) and the
direct/AMG time ratio, measured in the same process.

Configurations: ``before`` is the solver as it was (algebraic ``standard`` aggregation, the three
translations, one symmetric Gauss-Seidel sweep); ``default`` the current one (geometric
aggregation with beta = 1.5, translations, two sweeps); the others vary it (six rigid-body
modes; beta = 2 with one sweep).

BLAS threads are pinned to one (OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, MKL_NUM_THREADS = 1, set
before numpy is imported). Timings on a shared machine are noisy: compare ratios of one run, and
use ``--repeat`` (the minimum over repeats is reported). Run:

    PYTHONPATH=.:plugins python bench/bench_amg.py [--cases capped_ld20 through_Dd3] [--direct]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.fe.amg import AMGSolver  # noqa: E402
from gelkit_builtins.fe.direct import DirectSolver  # noqa: E402
from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CHI = (float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_I / ALPHA0**3, NV_VM)))
CASES = {
    "capped_ld20": (dict(d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0),
                    [("hex8", "mixed", 0), ("hex8", "mixed", 1), ("hex8", "mixed", 2),
                     ("hex27", "full", 0), ("hex27", "full", 1), ("hex27", "mixed", 0), ("hex27", "mixed", 1)]),
    "through_Dd3": (dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0),
                    [("hex8", "mixed", 1), ("hex8", "mixed", 2), ("hex8", "mixed", 3),
                     ("hex27", "full", 0), ("hex27", "full", 1), ("hex27", "full", 2)]),
}
GS = lambda n: ("gauss_seidel", {"sweep": "symmetric", "iterations": n})  # noqa: E731
CHEB = lambda deg: ("chebyshev", {"degree": deg, "iterations": 1})  # noqa: E731
CONFIGS = {
    # max_coarse counts DOFs in AMGSolver (divided by the near-nullspace size for pyamg): 900 / 3 = the old 300
    "before": ({"aggregate": "standard", "max_coarse": 900, "presmoother": GS(1), "postsmoother": GS(1)},
               "translations"),
    "default": ({}, "translations"),
    "default_rigid": ({}, "rigid"),
    "beta2_gs1": ({"aggregate": ("geometric", {"beta": 2.0}), "presmoother": GS(1), "postsmoother": GS(1)},
                  "translations"),
    "beta2_gs1_rigid": ({"aggregate": ("geometric", {"beta": 2.0}), "presmoother": GS(1), "postsmoother": GS(1)},
                        "rigid"),
    "gs1": ({"presmoother": GS(1), "postsmoother": GS(1)}, "translations"),
    "cheb2": ({"presmoother": CHEB(2), "postsmoother": CHEB(2)}, "translations"),
    "cheb3": ({"presmoother": CHEB(3), "postsmoother": CHEB(3)}, "translations"),
    # the tentative (unsmoothed) prolongation on the finest level only: hex27 Q2/P1 capped cell,
    # level 0: 23 iterations against 21, a kept hierarchy's solve 0.77x (complexity 1.06 against
    # 1.26); level 1: 32 against 24 and 1.08x; whole level-0 run 0.95x: not the default
    "fine_unsmoothed": ({"smooth": [None, ("jacobi", {"omega": 4.0 / 3.0})]}, "translations"),
    # p-multigrid (hex27 only): hex27 -> hex8 on the same vertices -> smoothed aggregation
    "pmg": ({"p_multigrid": True}, "translations"),
    "pmg_fine_gs1": ({"p_multigrid": True, "presmoother": [GS(1), GS(2)], "postsmoother": [GS(1), GS(2)]},
                     "translations"),
    "pmg_gs1": ({"p_multigrid": True, "presmoother": GS(1), "postsmoother": GS(1)}, "translations"),
    "pmg_fine_gs3": ({"p_multigrid": True, "presmoother": [GS(3), GS(2)], "postsmoother": [GS(3), GS(2)]},
                     "translations"),
}


def tangent(geometry, element, formulation, level):
    mesh = FiberCell(FiberCell.Params(element=element, level=level, **geometry)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, CHI)
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg", formulation=formulation)).build(problem)
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI[0] + 0.004)
    return K, cons, mesh


def run_amg(K, cons, b, amg, nullspace, mesh):
    solver = AMGSolver(amg, nullspace=nullspace, points=mesh.points, cells=mesh.cells)
    c0 = time.process_time()
    _, info = solver.solve(K, cons, b, rtol=1e-8)
    cpu = time.process_time() - c0
    it = info["iterations"]
    return {"iterations": it, "factor": info["cg_history"][-1] ** (1 / max(it, 1)), "status": info["status"], "cpu": cpu,
            "setup": info["setup_time"], "krylov": info["solve_time"],
            "complexity": solver.ml.operator_complexity(), "levels": [lv.A.shape[0] for lv in solver.ml.levels]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--configs", nargs="*", default=list(CONFIGS))
    ap.add_argument("--max-unknowns", type=int, default=60_000)
    ap.add_argument("--direct", action="store_true", help="also one SuperLU solve per tangent")
    ap.add_argument("--direct-max", type=int, default=60_000)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--only", nargs="*", default=None, help="element:formulation:level, e.g. hex27:mixed:0")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    print(f"{'case':12} {'el':5} {'lv':>2} {'unknowns':>8} {'config':26} {'it':>4} {'factor':>6} {'setup':>7} "
          f"{'krylov':>7} {'ms/it':>7} {'cx':>5} {'cpu':>6}  direct/amg", flush=True)
    for case in args.cases:
        geometry, plan = CASES[case]
        for element, formulation, level in plan:
            if args.only is not None and f"{element}:{formulation}:{level}" not in args.only:
                continue
            K, cons, X = tangent(geometry, element, formulation, level)
            if cons.n_q > args.max_unknowns:
                continue
            b = np.random.default_rng(0).standard_normal(cons.n_q)
            direct = None
            if args.direct and cons.n_q <= args.direct_max:
                t0 = time.perf_counter()
                DirectSolver().solve(K, cons, b)
                direct = time.perf_counter() - t0
            best = {}
            for _ in range(args.repeat):  # interleaved, minimum of each
                for name in args.configs:
                    r = run_amg(K, cons, b, *CONFIGS[name], X)  # X: the mesh
                    if name in best:
                        r["setup"], r["krylov"] = min(r["setup"], best[name]["setup"]), min(r["krylov"], best[name]["krylov"])
                        r["cpu"] = min(r["cpu"], best[name]["cpu"])
                    best[name] = r
            for name in args.configs:
                r = best[name]
                total = r["setup"] + r["krylov"]
                rows.append({"case": case, "element": element, "formulation": formulation, "level": level,
                             "unknowns": cons.n_q, "config": name, **r, "direct": direct})
                ratio = f"{direct / total:.2f}" if direct else "-"
                print(f"{case:12} {element:5} {level:>2} {cons.n_q:>8} {name:26} {r['iterations']:>4} {r['factor']:6.3f} "
                      f"{r['setup']:7.2f} {r['krylov']:7.2f} {1e3 * r['krylov'] / max(r['iterations'], 1):7.2f} "
                      f"{r['complexity']:5.2f} {r['cpu']:6.2f}  {ratio}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
