"""Cost of the per-run error estimate of scene ``cell``: wall time of the companion solves over
the run's own, on the default discretisations of the shipped FE cases.

    OMP_NUM_THREADS=1 python bench/bench_error_estimate.py [--quick]

Each line: the cell, its mesh, the run's seconds, the estimate's seconds and their ratio, and the
estimated |dA|. Both are measured in the same process one after the other (the machine is noisy:
compare the ratios, not the seconds)."""

from __future__ import annotations

import sys

from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.geometry.fiber_cell import FiberCell
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.cell import CellContraction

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


def main(quick: bool) -> None:
    for label, geo, sol in CASES[:3] if quick else CASES:
        scene = CellContraction(CellContraction.Params(error_max_unknowns=20_000), ConstantChi(),
                                FiberCell(FiberCell.Params(**geo)), HexFESolver(HexFESolver.Params(**sol)))
        out = scene.run(None)
        print(f"{label}: {out['n_unknowns']} unknowns, run {out['run_s']:.2f} s, estimate "
              f"{out['estimate_s']:.2f} s (x{out['estimate_s'] / out['run_s']:.2f}), |dA| ~ {out['err_A']:.1e} "
              f"[{out['error_method']}]", flush=True)


if __name__ == "__main__":
    main("--quick" in sys.argv)
