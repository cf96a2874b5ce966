"""Benchmark of the hex-fe solver: the error-against-time front of the paper's cells (not a test).

Cells (phi_i = 0.125, alpha0 = 0.8, Nv/Vm = 1e-4, constant chi):
- ``capped_ld20``: the Fig. 7 cell, l/d = 20, L/l = 2, D = 40 nm, hex27 Q2/P1 (formulation
  "mixed"); reference A = 1.2555179 +- 1.2e-6, the Richardson extrapolation of hex27 Q2/P1 at
  refine 1-4 (cases/convergence_fig7_ld20.toml);
- ``through_Dd3``: the Fig. 5 cell at D/d = 3 (d = 10 nm, L = l = 30 nm), hex27 full
  integration; reference A = 1.3416052, the Richardson value of its hex27 convergence study.

The Fig. 7 cell runs at the Newton tolerance of ``cases/fig7_aspect_ratio.toml`` (read from it),
the Fig. 5 cell at the solver's default.

Every configuration (mesh x solver settings) runs in its own Python process, so the numbers
include what a user waits for: ``process`` is the wall time of the whole process (imports, mesh,
solve), ``solve`` the solver alone, ``cpu`` the CPU time of the whole process, ``MB`` its peak
resident memory. The process is single-threaded, so on a quiet machine cpu and process agree; on
a shared one cpu is the number to compare, and ``ratio`` is each configuration's cpu over
``today``'s on the same mesh, ``vs best`` over today's fastest on any mesh of the cell. ``today``
is the same cell run by the baseline source tree (``--baseline DIR``, e.g. a checkout of the
previous version; the faster of its AMG and direct solvers) or, without it, this tree's defaults
with a VTU file per step (what a case wrote before ``output_steps``). The front is the set of
configurations that no other beats in both error and cpu (marked ``*``).

BLAS threads are pinned to one (OMP_NUM_THREADS, OPENBLAS_NUM_THREADS, MKL_NUM_THREADS = 1). On a
shared machine compare ratios of one run; cpu is the steadier column. Run:

    PYTHONPATH=.:plugins python bench/bench_fe.py [--quick] [--cases capped_ld20] [--baseline DIR]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

GEOMETRY = {
    "through_Dd3": dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0),
    "capped_ld20": dict(d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0),
}
#: Richardson references of A (module docstring)
A_REF = {"through_Dd3": 1.3416052, "capped_ld20": 1.2555179}
FORMULATION = {"through_Dd3": "full", "capped_ld20": "mixed"}
#: the shipped case whose Newton tolerance a cell is run at (the other cell: the solver's default)
TOL_CASE = {"capped_ld20": "fig7_aspect_ratio.toml"}

RUN = {"reuse_hierarchy": "run"}
PMG = {"reuse_hierarchy": "run", "amg": {"p_multigrid": True}}
R2 = {"refine": 2, "n_arc": 1, "n_fiber": 3}
#: (label, mesh parameters, solver parameters); "today" rows are added by main()
PLAN = {
    "capped_ld20": [
        ("lv0 direct", {"level": 0}, {"linear": "direct"}),
        ("lv0 amg step-reuse", {"level": 0}, {"linear": "amg", "reuse_hierarchy": "step"}),
        ("lv0 amg run-reuse", {"level": 0}, {"linear": "amg", **RUN}),
        ("lv0 amg p-mg", {"level": 0}, {"linear": "amg", **PMG}),
        ("n_arc3 amg step-reuse", {"level": 0, "n_arc": 3}, {"linear": "amg", "reuse_hierarchy": "step"}),
        ("n_arc3 amg run-reuse", {"level": 0, "n_arc": 3}, {"linear": "amg", **RUN}),
        ("n_arc3 amg p-mg", {"level": 0, "n_arc": 3}, {"linear": "amg", **PMG}),
        ("lv1 amg run-reuse", {"level": 1}, {"linear": "amg", **RUN}),
        # radial grading: more O-grid layers between the fiber and the inner box (the error sits at
        # the fiber surface); n_fiber = 4 drops two layers along the cylinder
        ("n_gap3 amg run-reuse", {"level": 0, "n_gap": 3}, {"linear": "amg", **RUN}),
        ("n_gap4 amg run-reuse", {"level": 0, "n_gap": 4}, {"linear": "amg", **RUN}),
        ("n_gap4 amg p-mg", {"level": 0, "n_gap": 4}, {"linear": "amg", **PMG}),
        ("n_gap4 n_fiber4 amg run-reuse", {"level": 0, "n_gap": 4, "n_fiber": 4}, {"linear": "amg", **RUN}),
        # the shipped cases' layout (refine 2 of n_arc = 1, n_fiber = 3: the coarser companion of
        # the error estimate is refine 1), before and with n_gap = 2 (cases/fig7_aspect_ratio.toml)
        ("r2 amg run-reuse", R2, {"linear": "amg", **RUN}),
        ("r2 n_gap2 amg run-reuse", {**R2, "n_gap": 2}, {"linear": "amg", **RUN}),
        # SuperLU on the Fig. 7 case's layout: what "auto" runs where pypardiso is not installed
        ("r2 n_gap2 direct", {**R2, "n_gap": 2}, {"linear": "direct"}),
        # the optional PARDISO direct solver (gelkit[pardiso]; without it these rows say "failed")
        ("lv0 pardiso", {"level": 0}, {"linear": "pardiso"}),
        ("r2 n_gap2 pardiso", {**R2, "n_gap": 2}, {"linear": "pardiso"}),
    ],
    "through_Dd3": [
        ("lv0 direct", {"level": 0}, {"linear": "direct"}),
        ("lv0 amg", {"level": 0}, {"linear": "amg"}),
        ("lv1 direct", {"level": 1}, {"linear": "direct"}),
        ("lv1 amg run-reuse", {"level": 1}, {"linear": "amg", **RUN}),
        ("lv2 direct", {"level": 2}, {"linear": "direct"}),
    ],
}
QUICK = {"capped_ld20": ("lv0 direct", "lv0 amg step-reuse", "lv0 amg run-reuse", "lv0 amg p-mg"),
         "through_Dd3": ("lv0 direct", "lv0 amg", "lv1 direct")}
#: meshes where the baseline's direct solver is not tried (SuperLU's fill: minutes and gigabytes)
NO_DIRECT = ({"level": 1}, {"level": 0, "n_arc": 3})
MESH_LABEL = {json.dumps(m, sort_keys=True): lab for lab, m in
              (("lv0", {"level": 0}), ("lv1", {"level": 1}), ("lv2", {"level": 2}), ("n_arc3", {"level": 0, "n_arc": 3}),
               ("n_gap3", {"level": 0, "n_gap": 3}), ("n_gap4", {"level": 0, "n_gap": 4}),
               ("n_gap4 n_fiber4", {"level": 0, "n_gap": 4, "n_fiber": 4}), ("r2", R2),
               ("r2 n_gap2", {**R2, "n_gap": 2}))}


def case_tol(case: str) -> dict:
    """``{"tol": ...}`` of the shipped case the cell stands for (``TOL_CASE``), else ``{}``."""
    if case not in TOL_CASE:
        return {}
    import tomllib

    text = (Path(__file__).resolve().parents[1] / "cases" / TOL_CASE[case]).read_text()
    tol = tomllib.loads(text).get("solver", {}).get("tol")
    return {} if tol is None else {"tol": tol}


def child(spec: dict) -> dict:
    """One configuration in this process (``--child``): imports, mesh, solve; JSON-ready numbers."""
    import resource

    t0 = time.perf_counter()
    from gelkit.interfaces import CellProblem
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.theory.flory_rehner import chi_free

    t1 = time.perf_counter()
    nv_vm, phi_i, alpha0 = 1e-4, 0.125, 0.8
    chi = (float(chi_free(phi_i, nv_vm)), float(chi_free(phi_i / alpha0**3, nv_vm)))
    mesh = FiberCell(FiberCell.Params(**{"element": "hex27", **GEOMETRY[spec["case"]], **spec["mesh"]})).build()
    problem = CellProblem(mesh, ConstantChi(), nv_vm, phi_i, chi, options={"name": "bench"})
    params = {"formulation": spec.get("formulation", FORMULATION[spec["case"]]), **case_tol(spec["case"]),
              **spec["solver"]}
    solver = HexFESolver(HexFESolver.Params(**params))
    run = None
    if spec.get("out"):
        from gelkit.output import RunContext

        run = RunContext(Path(spec["out"]))
    t2 = time.perf_counter()
    c2 = time.process_time()
    res = solver.solve(problem, run)
    t3 = time.perf_counter()
    st = res.stats
    return {"import": t1 - t0, "mesh": t2 - t1, "solve": t3 - t2, "solve_cpu": time.process_time() - c2,
            "cpu": time.process_time(), "MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "A": res.steps[-1]["A"], "alpha_perp": res.steps[-1]["alpha_perp"],
            "unknowns": st["mesh"]["n_unknowns"], "linear": st["linear_solver"],
            "newton": st["iterations"]["newton"], "krylov": st["iterations"]["krylov"],
            "steps": len(res.steps) - 1}


def spawn(spec: dict, src: str | None = None, timeout: float = 1800.0) -> dict:
    """Run ``child(spec)`` in a fresh interpreter (source tree ``src``, default this one)."""
    here = Path(__file__).resolve().parent.parent
    root = Path(src).resolve() if src else here
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{root / 'plugins'}"}
    code = ("import json, sys; sys.path.insert(0, %r); import bench_fe; "
            "print('@@' + json.dumps(bench_fe.child(json.loads(sys.argv[1]))))" % str(here / "bench"))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env, capture_output=True, cwd=str(root),
                         text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("@@")]
    if out.returncode or not lines:
        res = {"failed": (out.stderr.strip().splitlines() or ["?"])[-1], "process": wall}
    else:
        res = {**json.loads(lines[-1][2:]), "process": wall}
    print(f"  finished {spec['case']} {spec['mesh']} {spec['solver']} {src or ''}: "
          + (f"cpu {res['cpu']:.1f} s, A {res['A']:.9f}" if "failed" not in res else f"failed: {res['failed']}"),
          file=sys.stderr, flush=True)  # progress (the tables come at the end of each cell)
    return res


def front(rows):
    """Mark the rows no other row beats in both |dA| and cpu time (errors equal within 0.1 %: the
    same mesh solved by another linear solver)."""
    for r in rows:
        r["front"] = "failed" not in r and not any(
            "failed" not in o and o is not r and o["dA"] <= r["dA"] * (1 + 1e-3) and o["cpu"] < r["cpu"] for o in rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(PLAN))
    ap.add_argument("--quick", action="store_true", help="level-0 rows only")
    ap.add_argument("--only", nargs="*", default=None, help="row labels to run")
    ap.add_argument("--baseline", default=None, help="source tree of 'today' (its gelkit/ and plugins/)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import tempfile

    all_rows = []
    for case in args.cases:
        plan = [p for p in PLAN[case] if (not args.quick or p[0] in QUICK[case])
                and (args.only is None or p[0] in args.only)]
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            base_meshes = {json.dumps(m, sort_keys=True): m for _, m, _ in plan}
            for key, m in base_meshes.items():  # today: per mesh, the best of what the baseline offers
                label = MESH_LABEL.get(key, key)
                if args.baseline:
                    lins = ("amg",) if case == "capped_ld20" and m in NO_DIRECT else ("amg", "direct")
                    cands = [spawn({"case": case, "mesh": m, "solver": {"linear": lin}}, args.baseline) for lin in lins]
                    ok = [c for c in cands if "failed" not in c]
                    today = min(ok, key=lambda c: c["cpu"]) if ok else cands[0]
                    today["label"] = f"{label} today ({args.baseline}: {today.get('linear', '?')})"
                else:
                    today = spawn({"case": case, "mesh": m, "solver": {}, "out": f"{tmp}/{len(rows)}"})
                    today["label"] = f"{label} today (auto: {today.get('linear', '?')}, VTU every step)"
                today["today_of"] = key
                rows.append(today)
            for label, m, solver in plan:
                r = spawn({"case": case, "mesh": m, "solver": solver})
                r["label"], r["today_of"] = label, json.dumps(m, sort_keys=True)
                rows.append(r)
        for r in rows:
            r["case"] = case
            if "failed" not in r:
                r["dA"] = abs(r["A"] - A_REF[case])
        front(rows)
        today = {r["today_of"]: r for r in rows if "today" in r["label"]}
        best_today = min((r["cpu"] for r in today.values() if "failed" not in r), default=float("nan"))
        print(f"\n{case}: |dA| against the Richardson reference A = {A_REF[case]} ({FORMULATION[case]} hex27); "
              f"'ratio' = cpu / today's on the same mesh, 'vs best' = cpu / today's fastest ({best_today:.1f} s)")
        print(f"{'configuration':44} {'unknowns':>8} {'|dA|':>8} {'process':>8} {'solve':>7} {'cpu':>7} "
              f"{'MB':>6} {'newton':>6} {'cg':>5} {'ratio':>6} {'vs best':>7}")
        for r in sorted(rows, key=lambda r: (r.get("unknowns", 0), r.get("cpu", 0.0))):
            if "failed" in r:
                print(f"{r['label']:44} failed: {r['failed']}")
                continue
            t = today.get(r["today_of"])
            ratio = r["cpu"] / t["cpu"] if t and "failed" not in t else float("nan")
            print(f"{r['label']:44} {r['unknowns']:>8} {r['dA']:8.1e} {r['process']:8.2f} {r['solve']:7.2f} "
                  f"{r['cpu']:7.2f} {r['MB']:6.0f} {r['newton']:>6} {r['krylov']:>5} {ratio:6.2f} "
                  f"{r['cpu'] / best_today:7.2f}" + (" *" if r["front"] else ""), flush=True)
        print(f"\n{case}: the front, error against cpu (wall on this machine in brackets)")
        for r in sorted((r for r in rows if r.get("front")), key=lambda r: r["cpu"]):
            print(f"  |dA| {r['dA']:7.1e}  cpu {r['cpu']:7.2f} s  ({r['process']:7.2f} s)  {r['MB']:5.0f} MB  "
                  f"{r['unknowns']:>6} unknowns  {r['label']}", flush=True)
        all_rows.extend(rows)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(all_rows, fh, indent=1)


if __name__ == "__main__":
    main()
