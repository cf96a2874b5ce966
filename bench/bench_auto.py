"""Benchmark: where SuperLU stops beating AMG-CG on whole runs of the cells (not a test).

``linear = "auto"`` picks the direct solver up to a number of unknowns (AUTO_DIRECT_MAX_DOFS in
fe/solver.py, one per element, a separate one for through-fiber cells, which are one element layer thick). This
benchmark measures the crossover it is set from: the same whole contraction run (phi_i = 0.125,
alpha0 = 0.8, Nv/Vm = 1e-4) with ``linear = "direct"`` and ``linear = "amg"`` (hierarchy kept for
the run), each in its own process (bench_fe.spawn), on meshes of increasing size, and prints the
CPU-time ratio direct/AMG (> 1: AMG wins). Single-threaded; cpu is the column to trust on a
shared machine. Run:

    PYTHONPATH=.:plugins python bench/bench_auto.py [--cases capped_ld20 through_Dd3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_fe  # noqa: E402  (pins BLAS threads on import)

PLAN = {
    "capped_ld20": [("hex8", "mixed", {"level": 0}), ("hex27", "mixed", {"level": 0, "n_arc": 1}),
                    ("hex8", "mixed", {"level": 1}), ("hex27", "mixed", {"level": 0}),
                    # the shipped capped cases' mesh, and its next refine
                    ("hex27", "mixed", {"n_arc": 1, "n_fiber": 3, "refine": 2}),
                    ("hex27", "mixed", {"n_arc": 1, "n_fiber": 3, "refine": 3})],
    "through_Dd3": [("hex27", "full", {"level": 0}), ("hex27", "full", {"level": 1}),
                    ("hex27", "full", {"level": 2})],
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(PLAN))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    print(f"{'case':12} {'element':7} {'mesh':22} {'unknowns':>8} {'direct cpu':>10} {'amg cpu':>8} "
          f"{'direct/amg':>10} {'|A_d - A_a|':>11}", flush=True)
    for case in args.cases:
        for element, formulation, mesh in PLAN[case]:
            spec = {"case": case, "mesh": {**mesh, "element": element}, "formulation": formulation}
            d = bench_fe.spawn({**spec, "solver": {"linear": "direct"}})
            a = bench_fe.spawn({**spec, "solver": {"linear": "amg", "reuse_hierarchy": "run"}})
            if "failed" in d or "failed" in a:
                print(f"{case:12} {element:7} {json.dumps(mesh):22} failed: {d.get('failed') or a.get('failed')}")
                continue
            row = {"case": case, "element": element, "mesh": mesh, "unknowns": a["unknowns"],
                   "direct_cpu": d["cpu"], "amg_cpu": a["cpu"], "direct_over_amg": d["cpu"] / a["cpu"],
                   "dA": abs(d["A"] - a["A"]), "direct_MB": d["MB"], "amg_MB": a["MB"]}
            rows.append(row)
            print(f"{case:12} {element:7} {json.dumps(mesh):22} {row['unknowns']:>8} {d['cpu']:10.2f} "
                  f"{a['cpu']:8.2f} {row['direct_over_amg']:10.2f} {row['dA']:11.1e}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
