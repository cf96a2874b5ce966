"""Benchmark of what a user waits for on one small FE case: the whole ``gelkit run`` process (not a test).

The case is the D/d = 3 point of ``cases/fig5_through_fiber.toml`` (the through fiber, hex27 Q2/P1,
level 1) copied without its sweep. Each variant runs in its own process, ``--repeat`` times,
round-robin (so a change of the machine's load affects every variant alike):

- ``shipped``: the point as the case ships it (a VTU file per load step, the default error estimate);
- ``no_vtu``: ``output_steps = "none"`` (the CSV and run.json only);
- ``no_estimate``: ``error_estimate = "none"`` (the bare solve, no companion mesh);
- ``bare``: both;
- ``version``: ``gelkit --version`` (the command line's start-up alone);
- ``imports``: ``import gelkit.cli, gelkit.runner`` and the plugins the case loads (numpy,
  scipy.sparse.linalg, pydantic, typer: the floor of any FE run);
- ``python``: an empty interpreter.

Printed per variant: the mean and the fastest wall time of the process, its CPU time (user + sys
of the child, the steadier number on a shared machine) and the ratio of the CPU time to
``shipped``'s. With ``--baseline DIR`` (a source tree of an earlier version, e.g. from
``git archive``) the shipped point also runs on that tree (``baseline``) and the ratio of this
tree's to it is printed. BLAS threads are not pinned: this is the process a user starts. Run:

    python bench/bench_startup.py [--repeat 5] [--baseline DIR]
"""

from __future__ import annotations

import argparse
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
IMPORTS = ("import gelkit.cli, gelkit.runner, gelkit_builtins.scenes.cell, gelkit_builtins.fe.solver, "
           "gelkit_builtins.geometry.fiber_cell, gelkit_builtins.models.constant_chi")


def one_point(text: str, scene_extra: str = "") -> str:
    """The case without its sweep (the D/d = 3 point it names in [geometry]), plus scene keys."""
    text = re.split(r"^\[sweep", text, flags=re.M)[0]
    return text.replace("[scene]\n", "[scene]\n" + scene_extra, 1)


def run_once(argv: list[str], tree: Path, cwd: Path) -> tuple[float, float]:
    """(wall, user + sys CPU) of one child process with ``tree`` (and its plugins) first on the
    path; ``cwd`` outside any source tree (``python -c`` puts the working folder first)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), str(tree / "plugins")]))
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
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup_"))
    text = CASE.read_text()
    cases = {"shipped": "", "no_vtu": 'output_steps = "none"\n', "no_estimate": 'error_estimate = "none"\n',
             "bare": 'output_steps = "none"\nerror_estimate = "none"\n'}
    py = sys.executable
    variants: dict[str, tuple[list[str], Path]] = {}
    for name, extra in cases.items():
        path = tmp / f"{name}.toml"
        path.write_text(one_point(text, extra))
        variants[name] = ([py, "-c", RUN, "run", str(path), "--out", str(tmp / f"out_{name}"), "--quiet"], ROOT)
    if args.baseline:
        variants["baseline"] = ([py, "-c", RUN, "run", str(tmp / "shipped.toml"), "--out",
                                 str(tmp / "out_baseline"), "--quiet"], args.baseline.resolve())
    variants["version"] = ([py, "-c", RUN, "--version"], ROOT)
    variants["imports"] = ([py, "-c", IMPORTS], ROOT)
    variants["python"] = ([py, "-c", "pass"], ROOT)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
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


if __name__ == "__main__":
    main()
