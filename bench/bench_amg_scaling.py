"""Benchmark: AMG-CG scaling with the problem size on the capped Fig. 7 cell (not a test).

For each level (each level has 8x the unknowns) it builds one tangent of the capped l/d = 20,
L/l = 2, D = 40 nm cell (the reference state mid-way into the first load step, as in
tests/fe/test_amg.py), solves it with a seeded random right-hand side to a relative residual of
1e-8 with the default AMGSolver, and reports: CG iterations and their ratio to the coarsest
level's (the aim: within +-30 %), the time of one V-cycle per unknown and its ratio to
the coarsest level's (aim: within 1.5x), the hierarchy's memory (matrices, prolongations,
restrictions: bytes of their index and value arrays) per unknown, and the peak resident memory
of the size per unknown (on Linux the peak is reset at the size's start and counted above the
resident memory there, so imports and earlier sizes do not count; elsewhere it is the process's
peak so far). CPU times (single thread) are reported because wall time on a
shared machine is not the solver's. hex8 Q1/P0 levels 1, 2, 3 are 6.6k, 52k and 420k unknowns;
level 4 (3.4M) is the first beyond a million, hex27 level 2 about 400k; ``--refine m`` gives the
sizes between (hex8 refine 3, 6, 11: 22k, 174k and 1.07M unknowns, each about 7x the one before). Also per
size: nonzeros per row of the finest operator, the finest Gauss-Seidel smoother's CPU time per
nonzero (one pre-smoothing call: two symmetric sweeps) and the share of the V-cycle spent in the
finest level's pre- and post-smoothing; the set-up column is wall time. Variants of the
solver: ``--amg JSON`` (AMGSolver options, stages as [name, {opts}], e.g.
'{"aggregate": ["geometric", {"beta": 2.0}]}'), ``--nullspace rigid``, ``--cycle W`` (a W-cycle:
two coarse-grid corrections on every level below the finest, each followed by the level's
smoothing; this script's own, AMGSolver has only the V-cycle): a W-cycle that needs as many CG
iterations as the V-cycle shows that the coarse levels' inexact solves are not what makes the
iterations grow. ``--variant NAME JSON`` (repeatable) runs further AMGSolver option sets
beside the default in the same invocation, interleaved size by size (CPU ratios between
variants are then measured under the same load), and ends with the scaling aims' verdicts on
the last three sizes for each; without ``--amg`` or ``--variant`` the variants are the default
and ``single`` ({"precision": "single"}: the V-cycle in float32 inside float64 CG,
gelkit_builtins.fe.amg). Run:

    PYTHONPATH=.:plugins python bench/bench_amg_scaling.py [--element hex8] [--levels 1 2 3] [--refine 4 8]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import gc  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402

import json  # noqa: E402
import types  # noqa: E402

import numpy as np  # noqa: E402

from gelkit.interfaces import CellProblem  # noqa: E402
from gelkit_builtins.fe.amg import AMGSolver, _stage  # noqa: E402
from gelkit_builtins.fe.solver import HexFESolver  # noqa: E402
from gelkit_builtins.geometry.fiber_cell import FiberCell  # noqa: E402
from gelkit_builtins.models.constant_chi import ConstantChi  # noqa: E402
from gelkit_builtins.theory.flory_rehner import chi_free  # noqa: E402

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CHI = (float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_I / ALPHA0**3, NV_VM)))


def hierarchy_bytes(amg) -> int:
    """Bytes of the index and value arrays of every level's A, P and R, and of the values of
    the finest operator's single-precision copy (its index arrays are K_uu's)."""
    ml = amg.ml
    total = 0 if amg._A0 is None else amg._A0.data.nbytes
    for lv in ml.levels:
        for attr in ("A", "P", "R"):
            M = getattr(lv, attr, None)
            if M is not None:
                total += sum(a.nbytes for a in (M.data, M.indices, M.indptr))
    return total


def _status(key: str) -> int:
    """Bytes of a /proc/self/status entry (VmRSS, VmHWM)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise OSError(f"no {key} in /proc/self/status")


def reset_peak() -> int | None:
    """Reset the peak resident memory to the resident memory now and return it (bytes; Linux,
    /proc/self/clear_refs); None where the peak cannot be reset. Memory an earlier size or
    variant freed is first handed back to the system (glibc malloc_trim), so that a size does not
    reuse it unseen below the resident memory its peak is counted above."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return _status("VmRSS")
    except OSError:
        return None


def peak_since(start: int | None) -> int:
    """Peak resident bytes above ``start`` (reset_peak's), or the process's peak if None."""
    if start is None:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return _status("VmHWM") - start


def w_cycle(self, lvl, b):
    """AMGSolver._cycle as a W-cycle: on every level below the finest, two coarse-grid
    corrections, each between the level's pre- and post-smoothing."""
    levels = self.ml.levels
    if len(levels) == 1:
        return self._coarse(b)
    L = levels[lvl]
    A = self._A0 if lvl == 0 and self._A0 is not None else L.A
    x = np.zeros_like(b)
    for k in range(1 if lvl == 0 else 2):
        L.presmoother(A, x, b)
        bc = L.R @ (b - A @ x)
        xc = self._coarse(bc) if lvl == len(levels) - 2 else self._cycle(lvl + 1, bc)
        x += L.P @ xc
        L.postsmoother(A, x, b)
    return x


def one_level(element, formulation, level, pmg, refine=None, amg_opts=None, nullspace="translations", cycle="V"):
    gc.collect()
    start = reset_peak()
    mesh_kw = {"level": level} if refine is None else {"refine": refine}
    mesh = FiberCell(FiberCell.Params(element=element, d=10.0, l_over_d=20.0, L_over_l=2.0, D=40.0,
                                      **mesh_kw)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, CHI)
    asm, cons, *_ = HexFESolver(HexFESolver.Params(linear="amg", formulation=formulation)).build(problem)
    _, K = asm.residual(cons.expand(np.zeros(cons.n_q)), CHI[0] + 0.004)
    del _
    b = np.random.default_rng(0).standard_normal(cons.n_q)
    amg = AMGSolver({"p_multigrid": pmg, **{k: _stage(v) for k, v in (amg_opts or {}).items()}},
                    points=mesh.points, cells=mesh.cells, nullspace=nullspace)
    if cycle == "W":
        amg._cycle = types.MethodType(w_cycle, amg)
    c0 = time.process_time()
    _, info = amg.solve(K, cons, b, rtol=1e-8)
    c1 = time.process_time()
    r = np.random.default_rng(1).standard_normal(cons.n_u)
    n_cycles = 5
    for _ in range(n_cycles):
        amg.vcycle(r)
    c2 = time.process_time()
    s = amg.summary()
    fine = amg.ml.levels[0]
    A0 = fine.A if amg._A0 is None else amg._A0
    x = np.zeros(A0.shape[0], dtype=A0.dtype)
    f = np.random.default_rng(2).standard_normal(A0.shape[0]).astype(A0.dtype)
    c3 = time.process_time()
    for _ in range(n_cycles):
        fine.presmoother(A0, x, f)
    c4 = c3 + (time.process_time() - c3) / n_cycles
    return {"smoother_share": 2 * (c4 - c3) / ((c2 - c1) / n_cycles),
            "fine_smoother_ns_per_nnz": 1e9 * (c4 - c3) / A0.nnz, "fine_nnz_per_row": A0.nnz / A0.shape[0],
            "unknowns": cons.n_q, "iterations": info["iterations"], "status": info["status"],
            "solve_cpu": c1 - c0, "setup": info["setup_time"], "vcycle_cpu": (c2 - c1) / n_cycles,
            "levels": s["levels"], "complexity": s["operator_complexity"],
            "hierarchy_B_per_unknown": hierarchy_bytes(amg) / cons.n_q,
            "peak_B_per_unknown": peak_since(start) / cons.n_q, "peak_of": "size" if start is not None else "process"}


def verdict(rows: list[dict]) -> str:
    """The scaling aims on the last three sizes of ``rows`` (smallest first), against the
    smallest of them: CG iterations within +-30 %, V-cycle CPU per unknown within 1.5x, memory
    per unknown reported (bench/measured.py renders the same sentence)."""
    rows = rows[-3:]
    it = [r["iterations"] / rows[0]["iterations"] for r in rows]
    cyc = [r["ns_per_unknown_vcycle"] / rows[0]["ns_per_unknown_vcycle"] for r in rows]
    met = {True: "met", False: "NOT met"}
    peak = ", ".join(f"{r['peak_B_per_unknown'] / 1e3:.1f}" for r in rows)
    hier = ", ".join(f"{r['hierarchy_B_per_unknown'] / 1e3:.1f}" for r in rows)
    return (f"iterations x {', '.join(f'{x:.2f}' for x in it[1:])} (aim +-30 %: "
            f"{met[all(0.7 <= x <= 1.3 for x in it)]}); V-cycle CPU per unknown x "
            f"{', '.join(f'{x:.2f}' for x in cyc[1:])} (aim 1.5x: {met[all(1 / 1.5 <= x <= 1.5 for x in cyc)]}); "
            f"peak kB per unknown {peak}, hierarchy {hier}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--element", default="hex8", choices=("hex8", "hex27"))
    ap.add_argument("--levels", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--refine", type=int, nargs="*", default=None,
                    help="subdivision factors instead of levels (refine 4, 8 = levels 2, 3; hex8 refine 11: 1.07M unknowns)")
    ap.add_argument("--p-multigrid", action="store_true", help="hex27 only")
    ap.add_argument("--json", default=None, help="write the rows (bench/measured.py run amg_scaling)")
    ap.add_argument("--amg", type=json.loads, default=None, help="AMGSolver options (JSON) of the first variant")
    ap.add_argument("--variant", nargs=2, action="append", metavar=("NAME", "JSON"), default=None,
                    help="a further variant: a name and its AMGSolver options (JSON); repeatable")
    ap.add_argument("--nullspace", default="translations", choices=("translations", "rigid"))
    ap.add_argument("--cycle", default="V", choices=("V", "W"))
    ap.add_argument("--formulation", default="mixed", choices=("mixed", "full"),
                    help="mixed (hex8 Q1/P0, the capped cells' default) or full (displacement only)")
    args = ap.parse_args(argv)
    variants = [("default" if args.amg is None else "amg", args.amg or {})]
    if args.variant is not None:
        variants += [(name, json.loads(opts)) for name, opts in args.variant]
    elif args.amg is None:
        variants.append(("single", {"precision": "single"}))
    rows = []
    formulation = args.formulation
    extra = "".join(f", {k} {v}" for k, v in (("nullspace", args.nullspace), ("cycle", args.cycle))
                    if v not in ("translations", "V"))
    print(f"capped l/d = 20 cell, {args.element} {formulation}, AMG-CG to 1e-8{extra} (one thread; CPU times); variants: "
          + "; ".join(f"{name} {json.dumps(opts)}" for name, opts in variants))
    print(f"{'variant':>8} {'refine' if args.refine else 'level':>5} {'unknowns':>9} {'it':>4} {'it/it0':>6} {'levels':>6} "
          f"{'cx':>5} {'V-cycle s':>9} {'ns/unknown':>10} {'ratio':>6} {'hier B/u':>8} {'peak B/u':>8} {'nnz/row':>7} "
          f"{'GS ns/nnz':>9} {'GS share':>8} {'setup wall':>10} {'solve cpu':>9}", flush=True)
    base = {}
    sizes = [("level", lv) for lv in args.levels] if args.refine is None else [("refine", m) for m in args.refine]
    for kind, level in sizes:
        for name, opts in variants:
            r = one_level(args.element, formulation, level if kind == "level" else 0, args.p_multigrid,
                          level if kind == "refine" else None, opts, args.nullspace, args.cycle)
            per = 1e9 * r["vcycle_cpu"] / r["unknowns"]
            b0 = base.setdefault(name, (r["iterations"], per))
            rows.append({kind: level, **{k: v for k, v in r.items() if k != "levels"}, "n_levels": r["levels"],
                         "ns_per_unknown_vcycle": per, "element": args.element, "formulation": formulation,
                         **({"variant": name, "options": opts} if len(variants) > 1 else {})})
            if args.json:   # after every size: an interrupted study keeps what it finished
                with open(args.json, "w") as fh:
                    json.dump(rows, fh, indent=1)
            print(f"{name:>8} {level:>5} {r['unknowns']:>9} {r['iterations']:>4} {r['iterations'] / b0[0]:6.2f} "
                  f"{r['levels']:>6} {r['complexity']:5.2f} {r['vcycle_cpu']:9.4f} {per:10.1f} {per / b0[1]:6.2f} "
                  f"{r['hierarchy_B_per_unknown']:8.0f} {r['peak_B_per_unknown']:8.0f} {r['fine_nnz_per_row']:7.1f} "
                  f"{r['fine_smoother_ns_per_nnz']:9.2f} {r['smoother_share']:8.2f} {r['setup']:10.1f} "
                  f"{r['solve_cpu']:9.1f}", flush=True)
    if len(sizes) >= 3:
        print("\nscaling aims on the last three sizes, against the smallest of them:")
        for name, _ in variants:
            mine = [r for r in rows if r.get("variant", name) == name]
            print(f"  {name}: {verdict(mine)}")


if __name__ == "__main__":
    main()
