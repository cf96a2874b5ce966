"""Benchmark of Newton's stepping on extreme cells (not a test): residual-norm backtracking
(``line_search = "residual"``, the older rule) against the energy line search with the
fraction-to-boundary start (``"energy"``, the default), both without the stability check, and
the default (energy + stability check) for the check's overhead, and, with ``--before COMMIT``,
the code of an older commit (extracted with ``git archive`` into a temporary directory and run
in a subprocess, without its opt-in stability check): the stepping before the energy line search
was written. CPU time (process_time of the solve) is reported as a ratio to the "residual" run
of the same invocation; ``--repeat N`` runs every variant of a case N times, alternating, and
keeps each variant's smallest CPU time (a case whose first run needs more than ``REPEAT_MAX_CPU``
seconds of CPU runs once), which steadies the ratio of the sub-second cases on a loaded machine.

Cases (phi_i = 0.125, Nv/Vm = 1e-4, alpha0 = 0.8 unless said; d = 10 nm):
- ``thin_gap``: capped fiber with a thin end gap, L/l = 1.02, D/d = 5, Q1/P0 or Q2/P1 (``--element``,
  default hex27) level 0, tol 1e-8, l = 30 nm (``--l``);
- ``thin_gap_full``: the same at the full size l = 60 nm, hex27 Q2/P1 level 0, AMG-CG (minutes);
- ``first_step``: through fiber D/d = 3, hex27 level 0, the whole stimulus path as one first
  step (``initial_substeps = 1``) with AMG-CG, where the tangent is indefinite at the start;
- ``touching``: nearly touching through fibers, D/d = 1.05, alpha0 = 0.6, hex27 level 0, the whole
  path as one first step with the default linear solver.

BLAS threads are pinned to one. Run:

    PYTHONPATH=.:plugins python bench/bench_stepping.py [--l 30] [--element hex8] [--only thin_gap,touching]
        [--repeat 5] [--before 7063e54] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

from gelkit.errors import ConvergenceError  # noqa: E402
from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8


def chi_path(alpha0: float = ALPHA0) -> tuple[float, float]:
    """The stimulus path of the free gel from phi_i to phi_i / alpha0^3 (Eq. 9)."""
    return float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_I / alpha0**3, NV_VM))


CHI = chi_path()
#: --repeat: a case whose first run needs more CPU seconds than this runs once
REPEAT_MAX_CPU = 10.0


def cases(l_thin: float, element: str = "hex27"):
    """name -> (geometry, solver, alpha0)."""
    return {
        "thin_gap": (dict(d=10.0, l=l_thin, L_over_l=1.02, D_over_d=5.0, element=element, level=0),
                     dict(formulation="mixed", tol=1e-8), ALPHA0),
        "thin_gap_full": (dict(d=10.0, l=60.0, L_over_l=1.02, D_over_d=5.0, element="hex27", level=0),
                          dict(formulation="mixed", tol=1e-8, linear="amg"), ALPHA0),
        "first_step": (dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex27", level=0),
                       dict(linear="amg", initial_substeps=1), ALPHA0),
        "touching": (dict(d=10.0, l=30.0, L=30.0, D_over_d=1.05, element="hex27", level=0),
                     dict(initial_substeps=1), 0.6),
    }


VARIANTS = {
    "residual": dict(line_search="residual", check_stability=False),
    "energy": dict(line_search="energy", check_stability=False),
    "energy+stability": dict(line_search="energy", check_stability=True),
}


def run(geometry, solver, alpha0: float = ALPHA0):
    mesh = FiberCell(FiberCell.Params(**geometry)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, chi_path(alpha0))
    # an older commit's solver knows fewer options (no line_search: it had the residual rule)
    solver = {k: v for k, v in solver.items() if k in HexFESolver.Params.model_fields}
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = HexFESolver(HexFESolver.Params(**solver)).solve(problem)
            stats, steps, err = res.stats, res.steps, None
        except ConvergenceError as e:
            stats, steps, err = e.history.get("stats", {}), e.history.get("steps", []), str(e)[:200]
    it = stats.get("iterations", {})
    return {"time": time.process_time() - t0, "steps": len(steps) - 1, "newton": it.get("newton"),
            "line_search_cuts": it.get("line_search_cuts"), "krylov": it.get("krylov"),
            "cutbacks": it.get("cutbacks"), "n_unknowns": stats.get("mesh", {}).get("n_unknowns"),
            "A": steps[-1]["A"] if steps else None, "error": err}


def before(commit: str, case: str, args) -> dict:
    """The case run by the code of ``commit`` (this script's run() on that tree's modules)."""
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True, cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "archive", commit], cwd=root, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        env = {**os.environ, "PYTHONPATH": f"{tmp}:{tmp}/plugins"}
        cmd = [sys.executable, os.path.abspath(__file__), "--one", case, "--l", str(args.l),
               "--element", args.element]
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
        if res.returncode:
            return {"time": float("nan"), "steps": -1, "newton": -1, "line_search_cuts": -1, "krylov": -1,
                    "cutbacks": -1, "n_unknowns": None, "A": None, "error": res.stderr[-300:]}
        return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--l", type=float, default=30.0, help="fiber length of the thin-gap cell (nm)")
    ap.add_argument("--element", choices=["hex8", "hex27"], default="hex27",
                    help="element of the thin-gap cell (hex8 Q1/P0: the coarse variant of the tests)")
    ap.add_argument("--only", default=None, help="comma-separated subset of " + ", ".join(cases(30.0)))
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma-separated subset of {', '.join(VARIANTS)} (the first is the time baseline)")
    ap.add_argument("--before", default=None, metavar="COMMIT",
                    help="also run the code of this older commit (git archive into a temporary directory)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per variant (alternating; the smallest CPU time is kept; a case whose first run "
                         "needs more than REPEAT_MAX_CPU seconds runs once)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)  # subprocess: one case, JSON on stdout
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.one:
        geo, sol, alpha0 = cases(args.l, args.element)[args.one]
        print(json.dumps(run(geo, {**sol, "check_stability": False}, alpha0)))
        return
    only = args.only.split(",") if args.only else None
    unknown = sorted(set(only or ()) - set(cases(args.l)))
    if unknown:
        ap.error(f"--only: no case {', '.join(unknown)}; the cases are {', '.join(cases(args.l))}")
    out = {}
    for name, (geo, sol, alpha0) in cases(args.l, args.element).items():
        if only and name not in only:
            continue
        variants = [v for v in args.variants.split(",") if v]
        rows = {v: run(geo, {**sol, **VARIANTS[v]}, alpha0) for v in variants}
        if args.before:
            rows[f"before {args.before}"] = before(args.before, name, args)
        for _ in range(args.repeat - 1):
            if max(r["time"] for r in rows.values()) > REPEAT_MAX_CPU:
                break
            for v in rows:
                again = before(args.before, name, args) if v.startswith("before") else run(geo, {**sol, **VARIANTS[v]}, alpha0)
                rows[v]["time"] = min(rows[v]["time"], again["time"])
        base = next(iter(rows.values()))["time"]
        print(f"{name} ({next(iter(rows.values()))['n_unknowns']} unknowns; time: CPU over the first variant's)")
        for v, r in rows.items():
            n = {k: -1 if r[k] is None else r[k] for k in ("newton", "line_search_cuts", "krylov", "cutbacks")}
            print(f"  {v:17s} steps {r['steps']:3d}  newton {n['newton']:4d}  cuts {n['line_search_cuts']:4d}  "
                  f"krylov {n['krylov']:6d}  cutbacks {n['cutbacks']:2d}  time x{r['time'] / base:5.2f}  "
                  f"A {r['A']}" + (f"  FAILED {r['error']}" if r["error"] else ""))
        out[name] = {"geometry": geo, "solver": sol, "alpha0": alpha0, "rows": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
