"""Benchmark of the hex-fe solver (not a test).

Cases: the through-fiber cell at D/d = 3 (d = 10 nm, L = l = 30 nm, Fig. 5) and the capped cell
at l/d = 20, L/l = 2, D = 40 nm (Fig. 7), phi_i = 0.125, alpha0 = 0.8, Nv/Vm = 1e-4. For each
element / formulation / level it reports DOFs, steps, Newton and CG iterations, wall time split
into assembly / AMG setup / Krylov (or factorisation) and the same run with SciPy's direct
solver, measured in the same process, as ratios.

BLAS threads are pinned to one: OMP_NUM_THREADS, OPENBLAS_NUM_THREADS and MKL_NUM_THREADS are
set to 1 before numpy is imported (threadpoolctl is not installed here). Run:

    PYTHONPATH=.:plugins python bench/bench_fe.py [--quick] [--direct-max 20000] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CHI = (float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_I / ALPHA0**3, NV_VM)))
CASES = {
    "through_Dd3": dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0),
    "capped_ld20": dict(d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0),
}
#: Richardson references of A (the convergence cases): through fiber from hex27 (orders
#: 3.75 / 4.0), capped from hex27 Q2/P1 over three levels (order 4.8)
A_REF = {"through_Dd3": 1.3416052, "capped_ld20": 1.2555179}


def single_solve_ratio(problem, solver, u):
    """One tangent at the final state u: one AMG-CG solve (fresh hierarchy) against one SuperLU
    solve of the same system (for meshes where a whole direct run is too long)."""
    import numpy as np

    from gelkit_builtins.fe.linsolve import AMGSolver, DirectSolver

    asm, cons, *_ = solver.build(problem)
    _, K = asm.residual(u.ravel(), CHI[1])
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    t0 = time.perf_counter()
    _, info = AMGSolver(points=problem.mesh.points).solve(K, cons, b, rtol=1e-8)
    t_amg = time.perf_counter() - t0
    t0 = time.perf_counter()
    DirectSolver().solve(K, cons, b)
    t_dir = time.perf_counter() - t0
    return {"amg_s": t_amg, "amg_iterations": info["iterations"], "direct_s": t_dir, "direct_over_amg": t_dir / t_amg}


def run_one(geometry, element, formulation, level, linear, amg=None):
    mesh = FiberCell(FiberCell.Params(element=element, level=level, **geometry)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, CHI)
    solver = HexFESolver(HexFESolver.Params(linear=linear, formulation=formulation, **({"amg": amg} if amg else {})))
    t0 = time.perf_counter()
    res = solver.solve(problem)
    wall = time.perf_counter() - t0
    st, last = res.stats, res.steps[-1]
    tm = st["timings"]
    return {"element": element, "formulation": formulation, "level": level,
            "linear": linear, "unknowns": st["mesh"]["n_unknowns"], "cells": st["mesh"]["n_cells"],
            "steps": len(res.steps) - 1, "newton": st["iterations"]["newton"],
            "krylov": st["iterations"]["krylov"], "wall": wall, "assembly": tm["assembly"],
            "amg_setup": tm["amg_setup"], "krylov_time": tm["krylov"],
            "factorisation": tm["factorisation_setup"], "linear_solve": tm["linear_solve"],
            "reduce": tm["reduce"],
            "us_per_cell_tangent": 1e6 * tm["tangent"] / max(1, st["iterations"]["n_tangents"]) / st["mesh"]["n_cells"],
            "alpha_perp": last["alpha_perp"], "alpha_par": last["alpha_par"], "A": last["A"],
            "single_solve": None, "_final": (problem, solver, res.fields["displacement"])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarsest levels only")
    ap.add_argument("--direct-max", type=int, default=20000,
                    help="run the direct solver only up to this many unknowns")
    ap.add_argument("--single-max", type=int, default=60000,
                    help="above --direct-max, compare one final-state linear solve AMG vs direct up to this size")
    ap.add_argument("--json", default=None)
    ap.add_argument("--levels", type=int, nargs="*", default=None, help="restrict to these levels")
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--only", nargs="*", default=None, help="restrict to element:formulation, e.g. hex8:mixed")
    ap.add_argument("--amg", default=None,
                    help='solver.amg section as JSON, e.g. the old settings: \'{"aggregate": "standard", "max_coarse": 900, '
                    '"presmoother": ["gauss_seidel", {"sweep": "symmetric", "iterations": 1}], "postsmoother": '
                    '["gauss_seidel", {"sweep": "symmetric", "iterations": 1}]}\'')
    args = ap.parse_args(argv)
    plan = {
        "through_Dd3": [("hex27", "full", lv) for lv in ((0, 1) if args.quick else (0, 1, 2))]
        + [("hex8", "mixed", lv) for lv in ((0, 1) if args.quick else (1, 2, 3))],
        "capped_ld20": [("hex8", "mixed", lv) for lv in ((0,) if args.quick else (0, 1, 2))]
        + [("hex8", "full", lv) for lv in ((0,) if args.quick else (0, 1, 2))]
        + [("hex27", "full", lv) for lv in ((0,) if args.quick else (0, 1))]
        + [("hex27", "mixed", lv) for lv in ((0,) if args.quick else (0, 1))],
    }
    rows = []
    hdr = ("case", "el", "form", "lv", "unknowns", "steps", "newton", "cg", "wall_amg", "asm", "amg_set",
           "krylov", "wall_dir", "factor", "dir/amg", "us/cell", "alpha_perp", "alpha_par", "A", "|dA|")
    print(" ".join(f"{h:>10}" for h in hdr), flush=True)
    for case in args.cases:
        for element, formulation, level in plan[case]:
            if args.levels is not None and level not in args.levels:
                continue
            if args.only is not None and f"{element}:{formulation}" not in args.only:
                continue
            amg = run_one(CASES[case], element, formulation, level, "amg", json.loads(args.amg) if args.amg else None)
            final = amg.pop("_final")
            direct = None
            if amg["unknowns"] <= args.direct_max:
                direct = run_one(CASES[case], element, formulation, level, "direct")
                direct.pop("_final")
            elif amg["unknowns"] <= args.single_max:
                amg["single_solve"] = single_solve_ratio(*final)
            row = {"case": case, "amg": amg, "direct": direct,
                   "direct_over_amg_wall": direct["wall"] / amg["wall"] if direct else None,
                   "alpha_diff": abs(direct["alpha_par"] - amg["alpha_par"]) if direct else None}
            rows.append(row)
            vals = (case[:10], element, amg["formulation"], level, amg["unknowns"], amg["steps"], amg["newton"],
                    amg["krylov"], f"{amg['wall']:.2f}", f"{amg['assembly']:.2f}", f"{amg['amg_setup']:.2f}",
                    f"{amg['krylov_time']:.2f}", f"{direct['wall']:.2f}" if direct else "-",
                    f"{direct['factorisation']:.2f}" if direct else "-",
                    f"{row['direct_over_amg_wall']:.2f}" if direct else "-", f"{amg['us_per_cell_tangent']:.1f}",
                    f"{amg['alpha_perp']:.8f}", f"{amg['alpha_par']:.8f}", f"{amg['A']:.8f}",
                    f"{abs(amg['A'] - A_REF[case]):.1e}")
            print(" ".join(f"{str(v):>10}" for v in vals), flush=True)
            if amg.get("single_solve"):
                ss = amg["single_solve"]
                print(f"{'':>10} one final-state solve: AMG-CG {ss['amg_s']:.2f} s ({ss['amg_iterations']} it), "
                      f"SuperLU {ss['direct_s']:.2f} s, direct/AMG = {ss['direct_over_amg']:.1f}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
