"""The per-run error estimate of scene ``cell``: its cost and its honesty (not a test).

    OMP_NUM_THREADS=1 python bench/bench_error_estimate.py cost [--quick] [--json OUT]
    OMP_NUM_THREADS=1 python bench/bench_error_estimate.py honesty [--cells I J ...] [--json OUT]
    OMP_NUM_THREADS=1 python bench/bench_error_estimate.py tol [--json OUT]

``cost``: on the default discretisations of the shipped FE cases, the run's seconds, the
estimate's seconds and their ratio, and the estimated |dA|. Both are measured in the same process
one after the other (the machine is noisy: compare the ratios, not the seconds).

``honesty``: on cells not used to design the estimate (the list ``HONESTY``, the same cells as the
slow tests of tests/fe/test_error_estimate.py), the estimate of each run refine m = 1, 2, 3 (below
the reference meshes) over its true error, the Richardson extrapolation of three much finer meshes
of the same family; the estimate is ``CompanionEstimator``'s, at the nominal order and, for
comparison, at one order below and above it; the companions' CPU time over the run's. Each mesh is
solved once (CPU time of that solve) and serves as run, companion or reference.

``tol``: how much the quantities move between a run at Newton tolerance tol and one at 1e-13
(hex8 refine 2, a through and a capped cell): the largest |dQ| / tol, which sets the lowest
target_error validation accepts.

``--json OUT`` writes the rows (``bench/measured.py run error_honesty`` etc. records them)."""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.richardson import richardson  # noqa: E402
from gelkit_builtins.scenes.cell import CellContraction  # noqa: E402
from gelkit_builtins.scenes.estimate import NOMINAL_ORDER, CompanionEstimator, extrapolated_error  # noqa: E402

THROUGH = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0)
FIG7 = dict(d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0)
CASES = [  # (label, geometry, solver)
    ("Fig. 5 through D/d = 3, hex27 full level 1", dict(THROUGH, element="hex27", level=1), {}),
    ("Fig. 5 through D/d = 3, hex8 mixed level 2", dict(THROUGH, element="hex8", level=2), {}),
    ("Fig. 7 capped l/d = 20, hex8 mixed level 1", dict(FIG7, element="hex8", level=1), {}),
    ("Fig. 7 capped l/d = 20, hex27 mixed n_arc 1 refine 1 (finer companion)",
     dict(FIG7, element="hex27", n_arc=1), {"formulation": "mixed"}),
    ("Fig. 7 capped l/d = 20, hex27 mixed n_arc 1 refine 2", dict(FIG7, element="hex27", n_arc=1, refine=2),
     {"formulation": "mixed"}),
]
Q = ("alpha_perp", "alpha_par", "A")
CAPPED27_FULL = {"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}
#: (cell, element, formulation, scene parameters, reference meshes), cheapest first
HONESTY = [
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 1.5}, "hex8", "mixed", {}, (3, 4, 5)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 2.2}, "hex8", "mixed", {"eps_par": 0.15}, (3, 4, 5)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 6}, "hex8", "mixed", {}, (4, 5, 6)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 3}, "hex8", "mixed", {"alpha0": 0.7}, (4, 5, 6)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 2}, "hex27", "mixed", {"eps_par": 0.2}, (2, 3, 4)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 4}, "hex27", "full", {"nv_vm": 1e-2}, (2, 3, 4)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}, "hex8", "mixed",
     {"nv_vm": 1e-3}, (3, 4, 5)),
    ({"d": 10, "l_over_d": 5, "L_over_l": 1.2, "D_over_d": 3, "n_arc": 1}, "hex8", "mixed", {}, (2, 3, 4)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}, "hex27", "mixed",
     {"nv_vm": 1e-3}, (2, 3, 4)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 1.5, "D_over_d": 2.5, "n_arc": 1}, "hex27", "full",
     {"eps_par": 0.1, "nv_vm": 1e-3}, (2, 3, 4)),
    (CAPPED27_FULL, "hex27", "full", {}, (3, 4, 5)),
]


def scene(cell: dict, m: int, element="hex8", formulation="mixed", tol=1e-10, **params) -> CellContraction:
    return CellContraction(CellContraction.Params(**params), ConstantChi(),
                           FiberCell(FiberCell.Params(**cell, element=element, refine=m)),
                           HexFESolver(HexFESolver.Params(formulation=formulation, tol=tol)))


def label(cell: dict, params: dict) -> str:
    names = {"l_over_d": "l/d", "L_over_l": "L/l", "D_over_d": "D/d", "nv_vm": "Nv/Vm"}
    return ", ".join(f"{names.get(k, k)}={v:g}" for k, v in {**cell, **params}.items() if k not in ("d", "n_arc"))


def cost(quick: bool) -> list[dict]:
    rows = []
    for lab, geo, sol in CASES[:3] if quick else CASES:
        s = CellContraction(CellContraction.Params(error_max_unknowns=20_000), ConstantChi(),
                            FiberCell(FiberCell.Params(**geo)), HexFESolver(HexFESolver.Params(**sol)))
        out = s.run(None)
        rows.append({"cell": lab, "unknowns": out["n_unknowns"], "run_s": out["run_s"], "estimate_s": out["estimate_s"],
                     "estimate_over_run": out["estimate_s"] / out["run_s"], "err_A": out["err_A"],
                     "method": out["error_method"]})
        print(f"{lab}: {out['n_unknowns']} unknowns, run {out['run_s']:.2f} s, estimate "
              f"{out['estimate_s']:.2f} s (x{out['estimate_s'] / out['run_s']:.2f}), |dA| ~ {out['err_A']:.1e} "
              f"[{out['error_method']}]", flush=True)
    return rows


def honesty_cell(cell, element, formulation, params, ms) -> list[dict]:
    """The rows of one cell: one per run refine m < min(ms)."""
    solved: dict[int, tuple[dict, float, int]] = {}   # m -> (values, CPU s, unknowns)

    def values(m):
        if m not in solved:
            s = scene(cell, m, element, formulation, error_estimate="none", **params)
            c0 = time.process_time()
            res = s.solver.solve(s.problem(), None)
            solved[m] = (s.values(res), time.process_time() - c0, int(res.stats["mesh"]["n_unknowns"]))
            print(f"  {label(cell, params)} {element} {formulation} refine {m}: {solved[m][2]} unknowns, "
                  f"{solved[m][1]:.1f} s CPU", flush=True)
        return solved[m][0]

    nominal = NOMINAL_ORDER[element, formulation]
    refs = [values(m) for m in ms]
    ref = {q: richardson([v[q] for v in refs], [1 / m for m in ms], nominal=nominal) for q in Q}
    est = CompanionEstimator("auto", 10**12)
    rows = []
    for m_run in (1, 2, 3):
        if m_run >= ms[0]:
            continue
        s = scene(cell, m_run, element, formulation, **params)
        run = values(m_run)
        ks = est.companion_factors(m_run)
        comp = {k: values(k) for k in ks}
        e = est.estimate(s, run, lambda g: values(CompanionEstimator.factor(g)))
        row = {"cell": label(cell, params), "element": element, "formulation": formulation, "refine": m_run,
               "companions": ks, "reference": list(ms), "nominal": nominal, "unknowns": solved[m_run][2],
               "companion_cpu_over_run": sum(solved[k][1] for k in ks) / solved[m_run][1],
               "reference_includes_run": False, "ratio": {}, "ratio_lower": {}, "ratio_higher": {},
               "reference_ok": {}, "observed_orders": [o for o in ref["A"]["orders"] if math.isfinite(o)]}
        for q in Q:
            true = abs(run[q] - ref[q]["value"])
            if true < 1e-11:   # alpha_par of a through fiber: exact on every mesh
                continue
            row["reference_ok"][q] = bool(ref[q]["uncertainty"] < 0.3 * true)
            row["ratio"][q] = e.errors[q] / true
            for key, p in (("ratio_lower", nominal - 1), ("ratio_higher", nominal + 1)):
                row[key][q] = extrapolated_error(m_run, run[q], {k: comp[k][q] for k in ks}, p)[0] / true
        rows.append(row)
        print(f"{row['cell']} {element} {formulation} refine {m_run}: "
              + ", ".join(f"{q} {r:.2f}" for q, r in row["ratio"].items())
              + f"; companions/run CPU {row['companion_cpu_over_run']:.2f}", flush=True)
    return rows


def tol() -> list[dict]:
    cells = {"through D/d=3": dict(THROUGH), "capped l/d=3, L/l=1.5, D/d=2.5":
             {"d": 10, "l_over_d": 3, "L_over_l": 1.5, "D_over_d": 2.5, "n_arc": 1}}
    rows = []
    for name, cell in cells.items():
        def vals(t):
            s = scene(cell, 2, "hex8", "mixed", tol=t, error_estimate="none")
            return s.values(s.solver.solve(s.problem(), None))
        exact = vals(1e-13)
        for t in (1e-4, 1e-6, 1e-8, 1e-10):
            v = vals(t)
            r = max(abs(v[q] - exact[q]) for q in Q) / t
            rows.append({"cell": name, "tol": t, "max_dQ_over_tol": r})
            print(f"{name}: tol {t:g}: max |dQ| / tol = {r:.2g}", flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="cost", choices=("cost", "honesty", "tol"))
    ap.add_argument("--quick", action="store_true", help="cost: the three cheapest cells")
    ap.add_argument("--cells", type=int, nargs="*", default=None, help="honesty: indices into HONESTY")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.study == "cost":
        rows = cost(a.quick)
    elif a.study == "tol":
        rows = tol()
    else:
        rows = []
        for i in range(len(HONESTY)) if a.cells is None else a.cells:
            rows += honesty_cell(*HONESTY[i])
            if a.json:   # after every cell: an interrupted study keeps what it finished
                json.dump(rows, open(a.json, "w"), indent=1)
    if a.json:
        json.dump(rows, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
