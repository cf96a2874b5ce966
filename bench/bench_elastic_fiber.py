"""Benchmark: Newton and CG iterations of an elastic fiber against its stiffness contrast (not a test).

Solves the whole contraction path of a fiber cell (default: the Fig. 7 capped cell, l/d = 20,
L/l = 2, D = 40 nm, hex8 Q1/P0 level 0) with a neo-Hookean fiber at contrasts c = mu_f/mu_gel,
once per linear solver: AMG-CG with the six rigid-body modes as near-nullspace (what hex-fe
uses for an elastic fiber), AMG-CG with the three translations only (what it uses for a rigid
fiber), and SuperLU; on hex27 also AMG-CG without p-multigrid (on by default for an elastic
fiber: its first coarse level is the hex8 operator on the same vertices). Reports load steps,
Newton iterations, CG iterations per Newton iteration, the largest relative residual of a direct
solve, A, and the wall and CPU times. BLAS threads are pinned
to one. Run:

    PYTHONPATH=.:plugins python bench/bench_elastic_fiber.py [--cell through|capped] [--element hex8]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import gelkit_builtins.fe.solver as fe_solver  # noqa: E402
from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CELLS = {"capped": dict(d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0),
         "through": dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0)}


def run(cell, element, level, contrast, linear, nullspace=None, p_multigrid="auto"):
    make = fe_solver.make_linear_solver
    if nullspace is not None:                       # force AMG's near-nullspace
        fe_solver.make_linear_solver = lambda *a, **kw: make(*a, **{**kw, "nullspace": nullspace})
    try:
        fiber = "rigid" if contrast is None else {"kind": "neo-hookean", "contrast": contrast}
        mesh = FiberCell(FiberCell.Params(**CELLS[cell], element=element, level=level, fiber=fiber)).build()
        path = tuple(float(chi_free(p, NV_VM)) for p in (PHI_I, PHI_I / ALPHA0**3))
        solver = fe_solver.HexFESolver(fe_solver.HexFESolver.Params(linear=linear, amg={"p_multigrid": p_multigrid}))
        residuals = []
        solver.add_hook("after_iteration", lambda info: residuals.append(info["linear"].get("residual", 0.0)))
        t0, c0 = time.perf_counter(), time.process_time()
        res = solver.solve(CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, path))
        dt = time.perf_counter() - t0
    finally:
        fe_solver.make_linear_solver = make
    it = res.stats["iterations"]
    return {"cpu": time.process_time() - c0, "steps": len(res.steps) - 1, "newton": it["newton"], "cg_per_newton": it["krylov"] / it["newton"],
            "max_direct_residual": max(residuals) if linear == "direct" else float("nan"),
            "A": res.steps[-1]["A"], "unknowns": res.stats["mesh"]["n_unknowns"], "time": dt}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cell", choices=sorted(CELLS), default="capped")
    ap.add_argument("--element", choices=["hex8", "hex27"], default="hex8")
    ap.add_argument("--level", type=int, default=0)
    ap.add_argument("--contrasts", type=float, nargs="+", default=[1.0, 1e2, 1e4, 1e6])
    a = ap.parse_args()
    print(f"{a.cell} cell, {a.element} level {a.level}")
    print(f"{'c':>8} {'solver':<18} {'steps':>5} {'newton':>6} {'CG/newton':>9} {'direct res':>10} "
          f"{'A':>14} {'time s':>7} {'cpu s':>7}")
    for c in [None, *a.contrasts]:
        configs = [("amg rigid modes", "amg", "rigid", "auto"), ("amg translations", "amg", "translations", "auto"),
                   ("direct", "direct", None, "auto")]
        if a.element == "hex27":  # "auto" is p-multigrid on for an elastic fiber: the plain hierarchy too
            configs.insert(1, ("amg rigid, no p-mg", "amg", "rigid", False))
        for label, linear, ns, pmg in configs:
            r = run(a.cell, a.element, a.level, c, linear, ns, pmg)
            print(f"{'rigid' if c is None else f'{c:.0e}':>8} {label:<18} {r['steps']:>5} {r['newton']:>6} "
                  f"{r['cg_per_newton']:>9.1f} {r['max_direct_residual']:>10.1e} {r['A']:>14.10f} "
                  f"{r['time']:>7.2f} {r['cpu']:>7.2f}", flush=True)


if __name__ == "__main__":
    main()
