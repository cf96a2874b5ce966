"""Cost of the per-step stability check (not a test): CPU time of a cell run with the check on
over the same run with it off, and how many tangents and factorisations the check assembled or
reused from Newton. With ``--before COMMIT`` the same runs are made by an older commit's code
(``git archive`` into a temporary directory, run in a subprocess), e.g. the commit before the
check reused Newton's last tangent. BLAS threads are pinned to one; the machine may be loaded:
compare the ratios of one invocation, not the seconds.

    PYTHONPATH=.:plugins python bench/bench_stability.py [--before COMMIT] [--repeat 3]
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

CASES = {  # geometry, solver (phi_i = 0.125, alpha0 = 0.8, Nv/Vm = 1e-4, direct solver)
    "through hex27 D/d=3 level 1": (dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex27", level=1), {}),
    "capped hex8 l/d=3 refine 3": (dict(d=10.0, l_over_d=3.0, L_over_l=1.5, D_over_d=2.5, n_arc=1,
                                        element="hex8", refine=3), {}),
    "capped hex27 l/d=2 refine 2": (dict(d=10.0, l_over_d=2.0, L_over_l=2.0, D_over_d=2.0, n_arc=1,
                                         element="hex27", refine=2), {}),
}


def run(name: str, check: bool) -> dict:
    from gelkit.interfaces import CellProblem
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.theory.flory_rehner import chi_free

    geo, sol = CASES[name]
    mesh = FiberCell(FiberCell.Params(**geo)).build()
    chi = (float(chi_free(0.125, 1e-4)), float(chi_free(0.125 / 0.8**3, 1e-4)))
    problem = CellProblem(mesh, ConstantChi(), 1e-4, 0.125, chi)
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = HexFESolver(HexFESolver.Params(linear="direct", check_stability=check, **sol)).solve(problem)
    cpu = time.process_time() - t0
    it = res.stats.get("iterations", {})
    return {"cpu": cpu, "steps": len(res.steps) - 1, "tangents": it.get("n_tangents"),
            "stability_cost": res.stats.get("stability", {}).get("cost"), "A": res.steps[-1]["A"]}


def measure(repeat: int) -> dict:
    out = {}
    for name in CASES:
        off = min((run(name, False) for _ in range(repeat)), key=lambda r: r["cpu"])
        on = min((run(name, True) for _ in range(repeat)), key=lambda r: r["cpu"])
        out[name] = {"off": off, "on": on, "overhead": (on["cpu"] - off["cpu"]) / off["cpu"]}
    return out


def before(commit: str, repeat: int) -> dict:
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True,
                          cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "archive", commit], cwd=root, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        env = {**os.environ, "PYTHONPATH": f"{tmp}:{tmp}/plugins"}
        res = subprocess.run([sys.executable, os.path.abspath(__file__), "--one", "--repeat", str(repeat)],
                             env=env, capture_output=True, text=True, cwd=tmp, check=True)
        return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default=None, metavar="COMMIT")
    ap.add_argument("--repeat", type=int, default=3, help="runs per variant (the fastest is kept)")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # subprocess: JSON on stdout
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.repeat)))
        return
    out = {"now": measure(args.repeat)}
    if args.before:
        out[f"before {args.before}"] = before(args.before, args.repeat)
    for variant, rows in out.items():
        print(variant)
        for name, r in rows.items():
            print(f"  {name:30s} off {r['off']['cpu']:6.2f} s  on {r['on']['cpu']:6.2f} s  overhead "
                  f"{r['overhead']:+6.1%}  tangents {r['off']['tangents']} -> {r['on']['tangents']}  "
                  f"{r['on']['stability_cost'] or ''}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
