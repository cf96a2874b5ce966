"""The known unstable paths of the fully integrated hex27 element (not a test): where the per-step
stability check finds the path losing stability on each mesh, whether the locking-free mixed
element and the z-invariant reduction have the instability at all, and what
``on_unstable = "perturb"`` finds (the lower-energy branch, the gel's d2W/dJ2 at the Gauss points
of the perturbed state, the mesh-dependence verdict from the error estimate's companion solves).

Cell: the through fiber of Fig. 5 at D/d = 3 (d = 10 nm, L = l = 30 nm, phi_i = 0.125), on two
paths: Nv/Vm = 1e-6 (alpha0 = 0.8) and alpha0 = 0.6 (Nv/Vm = 1e-4). Runs (``CellContraction``
with the direct solver, one process, BLAS threads pinned to one):

- ``full``: hex27 full integration, the 3-D problem (``reduction = "none"``), levels ``--levels``
  (default 0 1; ``bench/measured.py run unstable_paths`` adds level 2, its slowest runs), ``on_unstable = "warn"``;
- ``mixed``: hex27 Q2/P1, 3-D, levels 0 and 1;
- ``reduced``: hex27 full, the z-invariant problem (the default for this cell), levels 0 and 1;
- ``perturb``: hex27 full, 3-D, level 0, ``on_unstable = "perturb"`` with the default error
  estimate (its companion solves carry their own stability checks).

Printed and (``--json``) written per run: the onset (last stable and first unstable stimulus chi
of the bisection), the steps per verdict, the final alpha_perp, and for ``perturb`` the branch
report and the verdict. Run:

    PYTHONPATH=.:plugins python bench/bench_unstable_paths.py [--levels 0 1 2] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

CELL = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex27")
PATHS = {"Nv/Vm = 1e-6": {"nv_vm": 1e-6}, "alpha0 = 0.6": {"alpha0": 0.6}}


def run(path: str, level: int, formulation: str, reduction: str, on_unstable: str = "warn",
        estimate: str = "none") -> dict:
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.scenes.cell import CellContraction

    geo = FiberCell(FiberCell.Params(**CELL, level=level))
    solver = HexFESolver(HexFESolver.Params(linear="direct", formulation=formulation, reduction=reduction,
                                            on_unstable=on_unstable))
    sc = CellContraction(CellContraction.Params(**PATHS[path], error_estimate=estimate, output_steps="none"),
                         model=ConstantChi(), geometry=geo, solver=solver)
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = sc.run(None)
    cpu = time.process_time() - t0
    stab = out["stability"]
    lost = stab.get("lost") or {}
    row = {"path": path, "level": level, "formulation": formulation,
           "solved_as": sc.result.stats["mesh"]["reduction"]["kind"], "on_unstable": on_unstable,
           "unknowns": out["n_unknowns"], "steps": stab["steps"], "verdict": out["stability_verdict"],
           "chi_stable": lost.get("stimulus_stable"), "chi_unstable": lost.get("stimulus_unstable"),
           "negative": lost.get("negative"), "alpha_perp": out["alpha_perp"], "err_alpha_perp": out["err_alpha_perp"],
           "cpu": cpu}
    rep = next((r for r in stab.get("perturbed", []) if r.get("followed") is not None), None)
    reports = stab.get("perturbed", [])
    mats = [r["material"] for r in reports if r.get("material")]
    if reports:   # the homogeneous theory at the Gauss points of every perturbed state
        row["perturbed"] = {"reports": len(reports), "followed": sum(r.get("followed") is not None for r in reports),
                            "chi_first": reports[0]["stimulus"], "chi_last": reports[-1]["stimulus"]}
        row["material"] = {"gauss_points": sum(m["gauss_points"] for m in mats),
                           "nonconvex_points": sum(m["nonconvex_points"] for m in mats),
                           "nonelliptic_points": sum(m["nonelliptic_points"] for m in mats),
                           "min_d2W_dJ2": min(m["min_d2W_dJ2"] for m in mats),
                           "max_d2W_dJ2": max(m["max_d2W_dJ2"] for m in mats)} if mats else None
        row["mesh_dependence"] = {k: stab["mesh_dependence"][k] for k in ("verdict", "reasons", "evidence")}
    if rep is not None:
        b = next(b for b in rep["branches"] if b["sign"] == rep["followed"])
        row["branch"] = {"chi": rep["stimulus"], "energy_below": rep["energy_unstable"] - b["energy"],
                         "relative": (rep["energy_unstable"] - b["energy"]) / abs(rep["energy_unstable"]),
                         "max_displacement_change": b["max_displacement_change"]}
    return row


def plan(levels: list[int]) -> list[tuple]:
    out = []
    for path in PATHS:
        out += [(path, lv, "full", "none") for lv in levels]
        out += [(path, lv, "mixed", "none") for lv in (0, 1)]
        out += [(path, lv, "full", "auto") for lv in (0, 1)]
        out.append((path, 0, "full", "none", "perturb", "auto"))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[0, 1], help="levels of the full-integration 3-D runs")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    for spec in plan(args.levels):
        r = run(*spec)
        rows.append(r)
        onset = ("stable along the whole path" if r["chi_unstable"] is None else
                 f"onset chi {r['chi_stable']} .. {r['chi_unstable']} ({r['negative']} negative)")
        print(f"{r['path']:13s} level {r['level']} {r['formulation']:5s} {r['solved_as']:11s} {r['on_unstable']:7s} "
              f"{r['unknowns']:6d} unknowns  {onset}  alpha_perp {r['alpha_perp']:.7f}  CPU {r['cpu']:.1f} s", flush=True)
        if "mesh_dependence" in r:
            print(f"    {r['mesh_dependence']['verdict']}: {r['mesh_dependence']['reasons']} {r.get('branch')}"
                  f" {r['material']}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
