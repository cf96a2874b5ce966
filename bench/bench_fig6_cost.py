"""Where the time of a Fig. 6 point goes (not a test): the shipped case's cell at chosen (D/d, L/l),
solved as a sweep point is (the run on refine 2, then its refine-1 companion for the error
estimate), with the cost split by phase, per solver variant.

The cell is ``cases/fig6_capped_fibers.toml``'s (hex27 Q2/P1-disc, n_arc = 1, n_fiber = 3,
refine 2, Newton tol 1e-8, stability checked, the default error estimate). Each (point, variant)
runs in this process, one BLAS/MKL thread; CPU time (``time.process_time``) is taken per phase by
wrapping the solver's pieces (measurement only, nothing changes):

- ``assembly`` (asm): residual and tangent assemblies (``Assembler.residual``), incl. the line search's;
- ``linear`` (lin): the Newton solves (reduction, factorisation, solve), ``factor`` (fact) the
  factorisations (PARDISO's analyses and factorisations, SuperLU's) outside the stability checks;
- ``stability`` (stab): the stability checks of converged steps (factorisation, inertia,
  eigen-solve), ``stabF`` their SuperLU factorisations, ``bisect`` the onset bisection (its
  Newton solves and checks; its checks are also in ``stability``);
- ``companion``: the whole refine-1 companion solve; ``run``: the whole refine-2 solve.

Columns per row also give the load steps, Newton iterations, ``solves`` Newton's linear solves,
``nfact`` PARDISO's numeric factorisations (Newton's and the stability checks'; with SuperLU
the solves), ``nstabF`` the checks' own SuperLU factorisations, cut-backs, A and its error
estimate (``--verbose``: each accepted load step and each failed one). Variants (``--variants``):
``direct`` (SciPy SuperLU), ``pardiso`` (MKL PARDISO), ``auto`` (the case's default: PARDISO from
AUTO_PARDISO_MIN_DOFS unknowns where installed), and any of those with ``+key=value`` solver overrides, e.g.
``auto+initial_substeps=4``. Rows are printed as they finish, then a total per variant and its CPU
ratio to the first variant. The machine may be loaded by other jobs: ratios within one
invocation are what to compare.

    PYTHONPATH=.:plugins python bench/bench_fig6_cost.py [--points 8:1.5 10:2] [--variants direct pardiso]
        [--chi-end X] [--verbose] [--json out.json] [--case FILE]

``--points grid`` runs every point of the case's grid (not its refine searches).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

CASE = Path(__file__).resolve().parents[1] / "cases" / "fig6_capped_fibers.toml"


class Clock:
    """CPU seconds and calls per phase, by wrapping methods (restored on exit)."""

    def __init__(self):
        self.t: dict[str, float] = {}
        self.n: dict[str, int] = {}
        self._undo = []

    def wrap(self, owner, name: str, phase: str, count=None):
        orig = getattr(owner, name)
        clock = self

        def wrapped(*a, **kw):
            t0 = time.process_time()
            try:
                return orig(*a, **kw)
            finally:
                clock.t[phase] = clock.t.get(phase, 0.0) + time.process_time() - t0
                clock.n[phase] = clock.n.get(phase, 0) + 1

        setattr(owner, name, wrapped)
        self._undo.append((owner, name, orig))

    def restore(self):
        for owner, name, orig in reversed(self._undo):
            setattr(owner, name, orig)
        self._undo.clear()


def variant_params(variant: str, case: dict) -> dict:
    """The [solver] section of the case with the variant's linear solver and overrides."""
    base, *over = variant.split("+")
    params = {k: v for k, v in case["solver"].items() if k != "kind"}
    if base != "auto":
        params["linear"] = base
    for kv in over:
        k, v = kv.split("=", 1)
        params[k] = json.loads(v) if v[:1] in "0123456789-[{tf" else v
    return params


def run_point(D: float, L: float, variant: str, chi_end: float | None, case_file: Path = CASE) -> dict:
    import gelkit_builtins.fe.direct as direct
    import gelkit_builtins.fe.stability as stability
    from gelkit_builtins.fe.assembly import Assembler
    from gelkit_builtins.fe.newton import Newton
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.scenes.cell import CellContraction

    case = tomllib.loads(Path(case_file).read_text())
    geo = {k: v for k, v in case["geometry"].items() if k != "kind"} | {"D_over_d": D, "L_over_l": L}

    class Cell(CellContraction):
        def stimulus_path(self):
            s_i, s_f = super().stimulus_path()
            return s_i, s_f if chi_end is None else min(s_f, chi_end)

        def on_geometry(self, geometry):
            return Cell(self.params, self.model, geometry, type(self.solver)(self.solver.params))

    solver = HexFESolver(HexFESolver.Params(**variant_params(variant, case)))
    scene = Cell(CellContraction.Params(output_steps="none"), model=ConstantChi(),
                 geometry=FiberCell(FiberCell.Params(**geo)), solver=solver)
    clock = Clock()
    solves: list[dict] = []
    orig_solve = HexFESolver.solve

    def timed_solve(self, problem, run=None):
        before = dict(clock.t), dict(clock.n)
        t0 = time.process_time()
        res = orig_solve(self, problem, run)
        newton = getattr(self, "_last_newton", None)
        rec = {"cpu": time.process_time() - t0, "stats": res.stats, "steps": len(res.steps) - 1,
               "path": [(round(r["t"], 4), r["newton_iterations"]) for r in res.steps[1:]],
               "failures": [(round(f["t"], 4), f["reason"][:40]) for f in getattr(newton, "failures", [])],
               "phases": {k: clock.t.get(k, 0.0) - before[0].get(k, 0.0) for k in clock.t},
               "calls": {k: clock.n.get(k, 0) - before[1].get(k, 0) for k in clock.n}}
        solves.append(rec)
        return res

    HexFESolver.solve = timed_solve
    orig_build = HexFESolver.build

    def build(self, problem):
        out = orig_build(self, problem)
        self._last_newton = out[3]
        return out

    HexFESolver.build = build
    clock.wrap(Assembler, "residual", "assembly")
    clock.wrap(Newton, "stability", "stability")
    clock.wrap(Newton, "_bisect_onset", "bisect")
    clock.wrap(direct.spla, "splu", "superlu")
    clock.wrap(stability, "_symmetric_ldl", "stability_factor")
    try:
        from gelkit_builtins.fe import pardiso

        clock.wrap(pardiso._Pardiso, "factorise", "pardiso_factor")
        clock.wrap(pardiso._Pardiso, "analyse", "pardiso_analyse")
    except ImportError:
        pass
    import gelkit_builtins.fe.linsolve as linsolve

    lin_classes = [direct.DirectSolver]
    with contextlib.suppress(ImportError):
        from gelkit_builtins.fe.pardiso import PardisoSolver

        lin_classes.append(PardisoSolver)
    for cls in lin_classes:
        clock.wrap(cls, "solve", f"linear_{cls.name}")
    del linsolve
    t0, w0 = time.process_time(), time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = scene.run(None)
    finally:
        HexFESolver.solve, HexFESolver.build = orig_solve, orig_build
        clock.restore()
    cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    main, comps = solves[0], solves[1:]
    st = main["stats"]
    it = st["iterations"]
    ph = main["phases"]
    lin = ph.get("linear_pardiso", 0.0) if "pardiso" in st["linear_solver"] else ph.get("linear_direct", 0.0)
    # pardiso's fallback calls DirectSolver.solve inside PardisoSolver.solve: count it once
    return {"D_over_d": D, "L_over_l": L, "variant": variant, "unknowns": st["mesh"]["n_unknowns"],
            "linear_solver": st["linear_solver"], "cpu": cpu, "wall": wall, "run": main["cpu"],
            "companion": sum(c["cpu"] for c in comps),
            "assembly": ph.get("assembly", 0.0), "linear": lin,
            "factor": ph.get("pardiso_factor", 0.0) + ph.get("pardiso_analyse", 0.0) + ph.get("superlu", 0.0)
            - ph.get("stability_factor", 0.0),
            "stability": ph.get("stability", 0.0), "stability_factor": ph.get("stability_factor", 0.0),
            "bisect": ph.get("bisect", 0.0),
            "steps": main["steps"], "newton": it["newton"], "linear_solves": it["linear_solves"],
            "stability_factorisations": main["calls"].get("stability_factor", 0),
            "factorisations": st["linear"].get("factorisations", it["linear_solves"])
            + st["linear"].get("stability_factorisations", 0),
            "cutbacks": it["cutbacks"], "tangents": it["n_tangents"], "residuals": it["n_residuals"],
            "stability_steps": st["stability"]["steps"], "lost": (st["stability"]["lost"] or {}).get("stimulus_unstable"),
            "companion_steps": [c["steps"] for c in comps], "path": main["path"], "failures": main["failures"],
            "A": out["A"], "alpha_perp": out["alpha_perp"], "err_A": out.get("err_A")}


COLS = [("D/d", "D_over_d", "{:g}"), ("L/l", "L_over_l", "{:g}"), ("variant", "variant", "{}"),
        ("n_q", "unknowns", "{}"), ("cpu", "cpu", "{:.1f}"), ("run", "run", "{:.1f}"),
        ("comp", "companion", "{:.1f}"), ("asm", "assembly", "{:.1f}"), ("lin", "linear", "{:.1f}"),
        ("fact", "factor", "{:.1f}"), ("stab", "stability", "{:.1f}"), ("stabF", "stability_factor", "{:.1f}"),
        ("bisect", "bisect", "{:.1f}"), ("steps", "steps", "{}"), ("newton", "newton", "{}"),
        ("solves", "linear_solves", "{}"), ("nfact", "factorisations", "{}"),
        ("nstabF", "stability_factorisations", "{}"),
        ("cuts", "cutbacks", "{}"), ("A", "A", "{:.8f}"), ("err_A", "err_A", "{:.1e}")]


def line(row: dict) -> str:
    return " | ".join(fmt.format(row[key]) if row.get(key) is not None else "-" for _h, key, fmt in COLS)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", nargs="+", default=["8:1.5", "10:2"],
                    help="D/d:L/l pairs (default 8:1.5 10:2), or 'grid': the case's whole grid")
    ap.add_argument("--variants", nargs="+", default=["direct", "pardiso"])
    ap.add_argument("--chi-end", type=float, default=None, help="cut the stimulus path at this chi")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--case", type=Path, default=CASE,
                    help="the case file (default: this tree's; e.g. an older tree's with PYTHONPATH set to it)")
    ap.add_argument("--verbose", action="store_true", help="print each point's load steps and failures")
    a = ap.parse_args(argv)
    print("CPU seconds (process_time), one thread; machine load (1-min average) at start "
          f"{os.getloadavg()[0]:.2f}")
    print(" | ".join(h for h, _k, _f in COLS))
    rows = []
    if a.points == ["grid"]:
        par = tomllib.loads(a.case.read_text())["sweep"]["parameters"]
        a.points = [f"{D}:{L}" for L in par["geometry.L_over_l"] for D in par["geometry.D_over_d"]]
    for pt in a.points:
        D, L = map(float, pt.split(":"))
        for v in a.variants:
            row = run_point(D, L, v, a.chi_end, a.case)
            rows.append(row)
            print(line(row), flush=True)
            if a.verbose:
                print(f"    steps (t, Newton iterations): {row['path']}; failed: {row['failures']}", flush=True)
    print(f"\ntotals (load average at end {os.getloadavg()[0]:.2f}):")
    base = sum(r["cpu"] for r in rows if r["variant"] == a.variants[0])
    for v in a.variants:
        tot = sum(r["cpu"] for r in rows if r["variant"] == v)
        print(f"  {v}: {tot:.1f} s CPU over {len(a.points)} point(s), {tot / base:.2f}x of {a.variants[0]}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
