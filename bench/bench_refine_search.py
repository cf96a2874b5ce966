"""Benchmark of the refine search (not a test): gelkit's seeded parabolic search against Brent's
bounded method on the grid's bracket alone (scipy ``minimize_scalar(method="bounded")``, the
search gelkit used before), on the shipped Fig. 6 case.

The case is ``cases/fig6_capped_fibers.toml`` with both searches (max A, min alpha_perp, xtol
0.05, max_evals 8) at ``refine = 1`` (the companion level of the shipped refine 2, so minutes
rather than an hour), without error estimates, serial, on the grid D/d = 2.5, 3, 3.5, 4, 5, 6,
8 and ``--L`` (default L/l = 1.1, 1.5). Both runs solve the same grid; the table gives per search
the evaluations, the location and value each found, and the CPU time (process_time) of each
whole run, whose difference is the searches'.

    PYTHONPATH=.:plugins python bench/bench_refine_search.py [--L 1.1,1.5] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gelkit.sweep.run as sweep_run  # noqa: E402
from gelkit.runner import run_case  # noqa: E402
from gelkit.sweep.search import Extremum, find_extremum  # noqa: E402

CASE = Path(__file__).resolve().parents[1] / "cases" / "fig6_capped_fibers.toml"
GRID = [2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0]


def brent_on_bracket(xs, values, f, *, maximize, xtol, max_evals):
    """Brent's bounded method on the bracket of the grid's best point, the grid's values unused
    but for the best one (the refine search before the seeded one)."""
    from scipy.optimize import minimize_scalar

    sign = -1.0 if maximize else 1.0
    good = [(x, v) for x, v in zip(xs, values) if v is not None and math.isfinite(v)]
    if len(good) < 3:
        return None
    k = min(range(len(good)), key=lambda i: sign * good[i][1])
    if k in (0, len(good) - 1):
        return Extremum(good[k][0], good[k][1], True, 0, None, tuple(good))
    seen = [(sign * good[k][1], good[k][0])]

    def objective(x):
        v = f(float(x))
        seen.append((math.inf if v is None else sign * float(v), float(x)))
        return seen[-1][0]

    res = minimize_scalar(objective, bounds=(good[k - 1][0], good[k + 1][0]), method="bounded",
                          options={"xatol": xtol, "maxiter": max_evals})
    best, best_x = min(seen)
    known = tuple(sorted({(x, v) for x, v in good} | {(x, sign * v) for v, x in seen[1:] if math.isfinite(v)}))
    return Extremum(best_x, sign * best, False, int(res.nfev), bool(res.success), known,
                    (good[k - 1][0], good[k + 1][0]))


def case_text(L: list[float]) -> str:
    text = CASE.read_text().replace("refine = 2", "refine = 1").replace("workers = 2", 'executor = "serial"')
    text = text.replace('output_steps = "last"', 'output_steps = "last"\nerror_estimate = "none"')
    text = re.sub(r'"geometry.D_over_d" = \[.*\]', f'"geometry.D_over_d" = {GRID}', text)
    return re.sub(r'"geometry.L_over_l" = \[.*\]', f'"geometry.L_over_l" = {L}', text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", default="1.1,1.5", help="L/l values, comma separated")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    L = [float(v) for v in args.L.split(",")]
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        case = Path(tmp) / "restricted.toml"
        case.write_text(case_text(L))
        for name, fn in (("seeded", find_extremum), ("brent", brent_on_bracket)):
            sweep_run.find_extremum = fn
            cpu = time.process_time()
            info = run_case(case, out=Path(tmp) / name, quiet=True)
            out[name] = {"cpu_s": time.process_time() - cpu, "refined": [
                {k: f.get(k) for k in ("extremum", "geometry.L_over_l", "geometry.D_over_d", "A",
                                        "alpha_perp", "evaluations", "converged")}
                for f in info["summary"]["refined"]]}
        sweep_run.find_extremum = find_extremum
    print(f"{'search':8s} {'extremum':16s} {'L/l':>4s} {'D/d':>8s} {'value':>12s} evals converged")
    for name, res in out.items():
        for f in res["refined"]:
            q = f["A"] if f["extremum"] == "max A" else f["alpha_perp"]
            print(f"{name:8s} {f['extremum']:16s} {f['geometry.L_over_l']:4g} {f['geometry.D_over_d']:8.4f} "
                  f"{q:12.9f} {f['evaluations']:5d} {f['converged']}")
    for name, res in out.items():
        print(f"{name}: {sum(f['evaluations'] for f in res['refined'])} evaluations, CPU {res['cpu_s']:.1f} s "
              "(grid and searches)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
