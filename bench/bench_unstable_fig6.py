"""The unstable point of the Fig. 6 case, D/d = 10, L/l = 1.1 (not a test): what its loss of
stability is, computed on the case's own mesh and on finer ones.

The case's mesh (cases/fig6_capped_fibers.toml: hex27 Q2/P1-disc, n_arc = 1, n_fiber = 3,
refine 2, Newton tol 1e-8, direct solver) is solved along the case's stimulus path, cut at
chi = ``--chi-end`` (default 0.5895, past the onset chi ~ 0.5872 of refine 2, so only the steps
that decide are solved). Runs (one process, BLAS threads pinned to one; ``--runs`` picks them):

- ``perturb``: refine 2, ``on_unstable = "perturb"``, the default error estimate (the refine-1
  companion on the same cut path, with its own stability checks): the unstable mode's
  localisation (cells carrying half its volume change, and where they lie: distance from the
  fiber axis r, height z against the fiber's tip l/2 and the end plane L/2), the homogeneous
  theory at the Gauss points (convexity in J, strong ellipticity), the branch followed and the
  mesh-dependence verdict;
- ``r<m>``: refine m (e.g. ``r3``), ``on_unstable = "stop"``, no estimate: does the onset
  persist, move or vanish on the finer mesh;
- ``out<k>``: refine 2 with the outer layer n_out = k level-0 elements (finer outside the
  fiber), ``on_unstable = "stop"``, no estimate;
- ``h8r<m>``: hex8 Q1/P0 (the other mixed element) at refine m, ``on_unstable = "stop"``, no
  estimate (refine 4 has hex27 refine 2's nodes, with 8 element layers on the axis between the
  fiber's tip and the end plane instead of 4);
- ``perturb-h8r<m>``: as ``perturb`` on hex8 Q1/P0 at refine m (companions refine m-1, m-2);
- ``perturb-r<m>``: as ``perturb`` on hex27 Q2/P1 at refine m (companions refine m-1, m-2);
- ``tip<k>``: refine 2 with n_fiber = k level-0 elements along the fiber's cylinder
  (the end gap's element layers stay as they are), ``on_unstable = "stop"``, no estimate;
- ``gap<k>``: refine 2 with n_gap = k level-0 radial elements from the fiber to the inner box
  (the case has the conformal count 1): k times the element layers across the end gap between
  the tip and the inner box's top, ``on_unstable = "stop"``, no estimate;
- ``arc<k>``: refine 2 with n_arc = k level-0 elements per 45 degrees (the case has 1): finer
  across the gap's width (the radial count follows the conformal rule), ``on_unstable = "stop"``,
  no estimate.

``--cell near`` solves ``cases/fig6_near_through.toml``'s thin end gap instead (L/l = 1.02,
D/d = 6; give ``--chi-end`` past its onset chi ~ 0.5658, e.g. 0.58).

Printed and (``--json``) written per run: unknowns, the onset (last stable and first unstable
chi of the bisection, negative eigenvalues) or "stable to chi_end", the steps per verdict,
alpha_perp, A at chi_end, CPU time. The default runs are ``perturb tip5 gap2 h8r4``; ``r3``
(refine 3: 22266 nodes against refine 2's 7094) is the uniformly finer mesh. A finer end gap
moves the onset to smaller chi rather than removing it (``gap2``, ``h8r4``; with ``--cell near``
also ``r3`` and ``arc2``). Run:

    PYTHONPATH=.:plugins python bench/bench_unstable_fig6.py [--runs perturb tip5 gap2 h8r4 r3] [--json out.json]
    PYTHONPATH=.:plugins python bench/bench_unstable_fig6.py --cell near --chi-end 0.58 --runs r2 r3 gap2 arc2
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

#: the case's geometry (cases/fig6_capped_fibers.toml) at the unstable point
CELL = dict(d=10.0, l=200.0, L_over_l=1.1, D_over_d=10.0, element="hex27", n_arc=1, n_fiber=3, refine=2)


def _scene(chi_end: float, geo_over: dict, on_unstable: str, estimate: str):
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.scenes.cell import CellContraction

    class CutPath(CellContraction):
        """The case's cell on its stimulus path cut at chi_end (companions too)."""

        def stimulus_path(self):
            s_i, s_f = super().stimulus_path()
            return s_i, min(s_f, chi_end)

        def on_geometry(self, geometry):
            return CutPath(self.params, self.model, geometry, type(self.solver)(self.solver.params))

    geo = FiberCell(FiberCell.Params(**{**CELL, **geo_over}))
    solver = HexFESolver(HexFESolver.Params(linear="direct", formulation="mixed", tol=1e-8,
                                            on_unstable=on_unstable))
    return CutPath(CellContraction.Params(error_estimate=estimate, output_steps="none"),
                   model=ConstantChi(), geometry=geo, solver=solver)


def where(mesh, cells: list[int]) -> dict:
    """Where cells lie: their centroids' distance r from the fiber axis and height z (eighth
    cell: axis x = y = 0, mid-plane z = 0), against the fiber radius d/2, its tip l/2 and the end
    plane L/2; how many sit in the end gap (z > l/2, r < d/2), on the cap (within d/2 of the
    tip's centre, z > l/2 - d/2) and outside the fiber's radius."""
    info = mesh.info
    c = mesh.points[mesh.cells[np.asarray(cells, dtype=int)]].mean(axis=1)
    r, z = np.hypot(c[:, 0], c[:, 1]), c[:, 2]
    rad, tip, end = info["d"] / 2, info["l"] / 2, info["L"] / 2
    return {"r_range": [float(r.min()), float(r.max())], "z_range": [float(z.min()), float(z.max())],
            "fiber_radius": rad, "tip_z": tip, "end_z": end,
            "in_end_gap": int(np.count_nonzero((z > tip) & (r < rad))),
            "beside_cap": int(np.count_nonzero((z > tip - rad) & (r >= rad))),
            "beside_cylinder": int(np.count_nonzero(z <= tip - rad))}


def run(name: str, chi_end: float) -> dict:
    if name == "perturb":
        over, on_unstable, estimate = {}, "perturb", "auto"
    elif name.startswith("perturb-h8r"):
        over, on_unstable, estimate = {"element": "hex8", "refine": int(name[11:])}, "perturb", "auto"
    elif name.startswith("perturb-r"):
        over, on_unstable, estimate = {"refine": int(name[9:])}, "perturb", "auto"
    elif name.startswith("h8r"):
        over, on_unstable, estimate = {"element": "hex8", "refine": int(name[3:])}, "stop", "none"
    elif name.startswith("r"):
        over, on_unstable, estimate = {"refine": int(name[1:])}, "stop", "none"
    elif name.startswith("out"):
        over, on_unstable, estimate = {"n_out": int(name[3:])}, "stop", "none"
    elif name.startswith("tip"):
        over, on_unstable, estimate = {"n_fiber": int(name[3:])}, "stop", "none"
    elif name.startswith("gap"):
        over, on_unstable, estimate = {"n_gap": int(name[3:])}, "stop", "none"
    elif name.startswith("arc"):
        over, on_unstable, estimate = {"n_arc": int(name[3:])}, "stop", "none"
    else:
        raise SystemExit(f"unknown run {name!r}: perturb, perturb-r<m>, r<m>, h8r<m>, out<k>, tip<k>, gap<k> or arc<k>")
    from gelkit.errors import ConvergenceError

    sc = _scene(chi_end, over, on_unstable, estimate)
    problem_mesh = {}
    orig_problem = sc.problem

    def problem():
        p = orig_problem()
        problem_mesh["mesh"] = p.mesh
        return p

    sc.problem = problem
    t0 = time.process_time()
    row = {"run": name, "geometry": {**CELL, **over}, "on_unstable": on_unstable, "chi_end": chi_end}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = sc.run(None)
        except ConvergenceError as e:  # on_unstable = "stop": the onset is the finding
            hist = getattr(e, "history", None) or {}
            lost = hist.get("stability_lost") or {}
            row.update(status="stopped at the onset", steps=len(hist.get("steps", [])),
                       chi_stable=lost.get("stimulus_stable"), chi_unstable=lost.get("stimulus_unstable"),
                       negative=lost.get("negative"), message=str(e).split(";")[0])
            out = None
    row["cpu"] = time.process_time() - t0
    mesh = problem_mesh.get("mesh")
    if mesh is not None:
        row["cells"] = int(mesh.n_cells) if hasattr(mesh, "n_cells") else int(len(mesh.cells))
    if out is None:
        return row
    stab = out["stability"]
    lost = stab.get("lost") or {}
    row.update(status="finished", unknowns=out["n_unknowns"], steps=stab["steps"],
               chi_stable=lost.get("stimulus_stable"), chi_unstable=lost.get("stimulus_unstable"),
               negative=lost.get("negative"), alpha_perp=out["alpha_perp"], A=out["A"],
               err_A=out["err_A"], verdict=out["stability_verdict"])
    reports = stab.get("perturbed", [])
    if reports:
        row["perturbed"] = []
        for rep in reports:
            r = {"chi": rep["stimulus"], "mode_cells_half": rep["mode"]["cells_half"],
                 "n_cells": rep["mode"]["n_cells"], "where": where(mesh, rep["mode"]["cells"]),
                 "followed": rep.get("followed"),
                 "branches": [{k: b.get(k) for k in ("sign", "converged", "stability", "reason")}
                              | ({"energy_below": rep["energy_unstable"] - b["energy"]} if b.get("converged") else {})
                              for b in rep["branches"]],
                 "material": rep.get("material")}
            row["perturbed"].append(r)
        md = stab.get("mesh_dependence") or {}
        row["mesh_dependence"] = {k: md.get(k) for k in ("verdict", "reasons", "evidence")}
    return row


def show(r: dict) -> None:
    g = r["geometry"]
    mesh = (f"{g['element']} refine {g['refine']}, n_arc {g['n_arc']}, n_gap {g.get('n_gap', 'default')}, "
            f"n_fiber {g['n_fiber']}, n_out {g.get('n_out', 'default')}")
    if r.get("chi_unstable") is None:
        onset = f"stable to chi = {r['chi_end']}"
    else:
        onset = f"onset chi {r['chi_stable']:.6f} .. {r['chi_unstable']:.6f} ({r['negative']} negative)"
    size = f"{r['unknowns']} unknowns" if "unknowns" in r else f"{r.get('cells', '?')} cells"
    tail = (f"alpha_perp {r['alpha_perp']:.7f} A {r['A']:.7f} err_A {r['err_A']:.1e} steps {r['steps']}"
            if r["status"] == "finished" else r["status"])
    print(f"{r['run']:8s} {mesh}: {size}; {onset}; {tail}; CPU {r['cpu']:.0f} s", flush=True)
    for p in r.get("perturbed", []):
        w, m = p["where"], p["material"] or {}
        print(f"    perturb at chi {p['chi']:.6f}: mode half in {p['mode_cells_half']} of {p['n_cells']} cells "
              f"(r {w['r_range'][0]:.1f}..{w['r_range'][1]:.1f} nm, z {w['z_range'][0]:.1f}..{w['z_range'][1]:.1f} nm; "
              f"fiber radius {w['fiber_radius']:g}, tip z {w['tip_z']:g}, end plane z {w['end_z']:g}; "
              f"{w['in_end_gap']} in the end gap, {w['beside_cap']} beside the cap, {w['beside_cylinder']} "
              f"beside the cylinder); gel: {m.get('nonconvex_points')} of {m.get('gauss_points')} Gauss points "
              f"non-convex in J, {m.get('nonelliptic_points')} not strongly elliptic, d2W/dJ2 "
              f"{m.get('min_d2W_dJ2', math.nan):.3g}..{m.get('max_d2W_dJ2', math.nan):.3g}; followed {p['followed']}; "
              f"branches {p['branches']}", flush=True)
    if "mesh_dependence" in r:
        md = r["mesh_dependence"]
        print(f"    mesh dependence: {md['verdict']}: {md['reasons']}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", default=["perturb", "tip5", "gap2", "h8r4"],
                    help="perturb, perturb-h8r<m>, perturb-r<m>, r<m>, h8r<m>, out<k>, tip<k>, gap<k>, arc<k>")
    ap.add_argument("--chi-end", type=float, default=0.5895, help="where the stimulus path is cut")
    ap.add_argument("--cell", choices=["fig6", "near"], default="fig6",
                    help="fig6: D/d = 10, L/l = 1.1 (default); near: fig6_near_through's L/l = 1.02, D/d = 6")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.cell == "near":
        CELL.update(L_over_l=1.02, D_over_d=6.0)
    rows = []
    for name in args.runs:
        rows.append(run(name, args.chi_end))
        show(rows[-1])
        if args.json:
            with open(args.json, "w") as f:
                json.dump(rows, f, indent=1, default=str)


if __name__ == "__main__":
    main()
