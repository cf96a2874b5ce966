"""Benchmark of what a user waits for on one small FE case: the whole ``gelkit run`` process (not a test).

The case is the D/d = 3 point of ``cases/fig5_through_fiber.toml`` (the through fiber, hex27 Q2/P1,
level 1) copied without its sweep. Each variant runs in its own process, ``--repeat`` times,
round-robin (so a change of the machine's load affects every variant alike):

- ``shipped``: the point as the case ships it (a VTU file per load step, the default error estimate);
- ``no_vtu``: ``output_steps = "none"`` (the CSV and run.json only);
- ``no_estimate``: ``error_estimate = "none"`` (the bare solve, no companion mesh);
- ``bare``: both;
- ``shipped_3d``: the shipped point solved as the full 3-D problem (``reduction = "none"``);
- ``version``: ``gelkit --version`` (the command line's start-up alone);
- ``imports``: ``import gelkit.cli, gelkit.runner`` and the plugins the case loads (numpy,
  scipy.sparse.linalg, pydantic, typer: the floor of any FE run), as ``gelkit run`` makes them
  (numpy's submodules a run does not use deferred first where the tree's command line does);
- ``python``: an empty interpreter.

Printed per variant: the mean and the fastest wall time of the process, its CPU time (user + sys
of the child, the steadier number on a shared machine) and the ratio of the CPU time to
``shipped``'s. With ``--baseline DIR`` (a source tree of an earlier version, e.g. from
``git archive``) the shipped point and the imports also run on that tree (``baseline``,
``baseline_imports``) and the ratios of this tree's CPU times to them are printed. BLAS threads are not pinned: this is the process a user starts. Its
modules' bytecode comes from a cache, as an installed gelkit has its ``.pyc`` files: every child
writes and reads it under a temporary ``PYTHONPYCACHEPREFIX`` (never in the source trees), filled
by one untimed run of every variant first. Without it, an environment that sets
``PYTHONDONTWRITEBYTECODE`` would compile gelkit's own modules from source in every process.

Then the solves alone, in this process (imports done, error estimate off, no output): the
point's cell at level 1 and 2 (``--levels``), reduced (``reduction = "auto"``) and in 3-D
(``"none"``), the fastest of ``--repeat`` CPU times (``time.process_time``) each. Run:

    python bench/bench_startup.py [--repeat 5] [--levels 1 2] [--baseline DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "fig5_through_fiber.toml"
RUN = "import sys; from gelkit.cli import main; sys.exit(main())"
IMPORTS = ("import gelkit.cli; getattr(gelkit.cli, 'defer_unused_numpy_modules', lambda: None)()\n"
           "import gelkit.runner, gelkit_builtins.scenes.cell, gelkit_builtins.fe.solver, "
           "gelkit_builtins.geometry.fiber_cell, gelkit_builtins.models.constant_chi")


def one_point(text: str, scene_extra: str = "", solver_extra: str = "") -> str:
    """The case without its sweep (the D/d = 3 point it names in [geometry]), plus scene and
    solver keys."""
    text = re.split(r"^\[sweep", text, flags=re.M)[0]
    text = text.replace("[scene]\n", "[scene]\n" + scene_extra, 1)
    return text.replace("[solver]\n", "[solver]\n" + solver_extra, 1)


def solves(levels: list[int], repeat: int) -> list[dict]:
    """CPU time of the bare solve of the point's cell per level, reduced and in 3-D (fastest of
    ``repeat``, round-robin), with its unknowns and alpha_perp."""
    import tomllib
    import warnings

    from gelkit.interfaces import CellProblem
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.theory.flory_rehner import chi_free

    case = tomllib.loads(CASE.read_text())
    geo = {k: v for k, v in case["geometry"].items() if k != "kind"}
    sol = {k: v for k, v in case["solver"].items() if k != "kind"}
    phi_i, alpha0, nv_vm = 0.125, 0.8, 1e-4   # the case's scene (CellContraction's defaults)
    chi = (float(chi_free(phi_i, nv_vm)), float(chi_free(phi_i / alpha0**3, nv_vm)))
    rows = {(lv, red): {"level": lv, "reduction": red, "cpu": math.inf} for lv in levels for red in ("auto", "none")}
    for _ in range(repeat):
        for (lv, red), row in rows.items():
            mesh = FiberCell(FiberCell.Params(**{**geo, "level": lv})).build()
            problem = CellProblem(mesh, ConstantChi(), nv_vm, phi_i, chi)
            solver = HexFESolver(HexFESolver.Params(**{**sol, "reduction": red}))
            t0 = time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = solver.solve(problem)
            row["cpu"] = min(row["cpu"], time.process_time() - t0)
            row["unknowns"] = res.stats.get("mesh", {}).get("n_unknowns")
            row["alpha_perp"] = res.steps[-1]["alpha_perp"]
            row["solved_as"] = (res.stats.get("mesh", {}).get("reduction") or {}).get("kind")
    return list(rows.values())


def run_once(argv: list[str], tree: Path, cwd: Path) -> tuple[float, float]:
    """(wall, user + sys CPU) of one child process with ``tree`` (and its plugins) first on the
    path; ``cwd`` outside any source tree (``python -c`` puts the working folder first), its
    bytecode cache ``cwd/pycache`` (module docstring)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), str(tree / "plugins")]),
               PYTHONPYCACHEPREFIX=str(cwd / "pycache"))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read()
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(argv)} failed: {err}")
    return wall, usage.ru_utime + usage.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline", type=Path, help="source tree of an earlier gelkit to compare with")
    ap.add_argument("--levels", type=int, nargs="*", default=[1, 2], help="levels of the solves alone (none: skip)")
    ap.add_argument("--json", type=Path, default=None, help="write the measurements here")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup_"))
    text = CASE.read_text()
    cases = {"shipped": "", "no_vtu": 'output_steps = "none"\n', "no_estimate": 'error_estimate = "none"\n',
             "bare": 'output_steps = "none"\nerror_estimate = "none"\n'}
    py = sys.executable
    variants: dict[str, tuple[list[str], Path]] = {}
    for name, extra in [*cases.items(), ("shipped_3d", "")]:
        path = tmp / f"{name}.toml"
        path.write_text(one_point(text, extra, 'reduction = "none"\n' if name == "shipped_3d" else ""))
        variants[name] = ([py, "-c", RUN, "run", str(path), "--out", str(tmp / f"out_{name}"), "--quiet"], ROOT)
    if args.baseline:
        variants["baseline"] = ([py, "-c", RUN, "run", str(tmp / "shipped.toml"), "--out",
                                 str(tmp / "out_baseline"), "--quiet"], args.baseline.resolve())
        variants["baseline_imports"] = ([py, "-c", IMPORTS], args.baseline.resolve())
    variants["version"] = ([py, "-c", RUN, "--version"], ROOT)
    variants["imports"] = ([py, "-c", IMPORTS], ROOT)
    variants["python"] = ([py, "-c", "pass"], ROOT)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for argv, tree in variants.values():  # untimed: fills the bytecode cache
        run_once(argv, tree, tmp)
    for _ in range(args.repeat):
        for name, (argv, tree) in variants.items():
            times[name].append(run_once(argv, tree, tmp))
    load = os.getloadavg()[0]
    print(f"one point of {CASE.name} (D/d = 3), {args.repeat} runs per variant, round-robin; "
          f"load average {load:.1f} on {os.cpu_count()} CPUs")
    ref = sum(c for _w, c in times["shipped"]) / args.repeat
    print(f"{'variant':<12} {'wall mean':>9} {'wall min':>9} {'cpu mean':>9} {'cpu min':>8} {'cpu/shipped':>11}")
    for name, rows in times.items():
        walls, cpus = [w for w, _c in rows], [c for _w, c in rows]
        mean_cpu = sum(cpus) / len(cpus)
        print(f"{name:<12} {sum(walls) / len(walls):9.2f} {min(walls):9.2f} {mean_cpu:9.2f} {min(cpus):8.2f} "
              f"{mean_cpu / ref:11.2f}")
    if args.baseline:
        base = sum(c for _w, c in times["baseline"]) / args.repeat
        print(f"this tree / baseline (cpu, shipped point): {ref / base:.2f}")
        mean = {k: sum(c for _w, c in times[k]) / args.repeat for k in ("imports", "baseline_imports")}
        print(f"this tree / baseline (cpu, imports): {mean['imports'] / mean['baseline_imports']:.2f}")
    solved = solves(args.levels, args.repeat) if args.levels else []
    for r in solved:
        print(f"solve alone, level {r['level']}, reduction {r['reduction']:4s} ({r['solved_as']}): "
              f"{r['unknowns']} unknowns, CPU {r['cpu']:.2f} s, alpha_perp {r['alpha_perp']:.8f}")
    if args.json:
        args.json.write_text(json.dumps({
            "repeat": args.repeat, "load": load, "cpus": os.cpu_count(), "bytecode_cache": True,
            "variants": {name: {"wall_mean": sum(w for w, _c in rows) / len(rows), "wall_min": min(w for w, _c in rows),
                                "cpu_mean": sum(c for _w, c in rows) / len(rows), "cpu_min": min(c for _w, c in rows)}
                         for name, rows in times.items()},
            "solves": solved}, indent=1))


if __name__ == "__main__":
    main()
