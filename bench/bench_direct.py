"""Benchmark: SciPy SuperLU (as gelkit's direct solver calls it) against MKL PARDISO (pypardiso)
on the actual reduced tangents of three shipped cells (not a test).

Cells, each with the geometry and solver settings of its shipped case file (phi_i = 0.125,
alpha0 = 0.8, Nv/Vm = 1e-4, constant chi):

- ``fig7``: ``cases/fig7_aspect_ratio.toml`` at l/d = 20 (hex27 Q2/P1, refine 2, n_gap = 2);
- ``fig6``: ``cases/fig6_capped_fibers.toml`` at D/d = 10, L/l = 1.5 (hex27 Q2/P1, refine 2);
- ``fig5``: ``cases/fig5_through_fiber.toml`` at D/d = 3 (the z-invariant reduced cell).

Each cell is contracted once with the direct solver; the reduced blocks (K_uu, K_um, K_mm) of its
first and last Newton tangents are kept. On each, the same Schur-complement solve as
``Bordered.factor_solve`` is made by

- ``superlu``: ``splu`` of K_uu in symmetric mode, minimum degree on K + K^T, diagonal pivots
  (``DirectSolver``'s first attempt); its inertia from U's diagonal;
- ``pardiso -2``: PARDISO real symmetric indefinite (upper triangle of K_uu, Bunch-Kaufman
  pivoting, METIS ordering); its inertia from iparm(22), iparm(23);
- ``pardiso 11``: PARDISO real unsymmetric (full K_uu);

each with 1 and 2 MKL threads (SuperLU is single-threaded). Columns: ``analyse`` the symbolic
phase (ordering; PARDISO phase 11, SuperLU does it inside ``splu``), ``factor`` the numeric
factorisation (PARDISO phase 22; SuperLU the whole ``splu``), ``solve`` the Schur complement and
one solve, CPU (process time, all threads) and wall time in seconds, the best of ``--repeat``;
``ratio`` is SuperLU's factorisation CPU time over the row's (analyse + factor: what a solver that
analyses every tangent costs), ``ratio 22`` the same over factor alone (what it costs when the
pattern's analysis is kept for a run: the tangent's sparsity pattern does not change); ``res`` the
relative residual of the bordered system; ``neg`` the number of negative eigenvalues of K_uu
counted by the factorisation. The machine may be loaded: compare the ratios of one invocation.

``--runs``: whole contraction runs instead (``RUNS``: capped l/d = 20 cells, hex8 and hex27, the
shipped Fig. 7 mesh among them; through-fiber D/d = 3 cells, z-invariant), ``linear = "direct"``
against ``linear = "pardiso"`` (what gelkit's PardisoSolver does: the analysis kept for the run),
each in its own single-threaded process (bench_fe.spawn): CPU time of the process, the ratio
direct/pardiso (> 1: PARDISO wins) and |dA|. ``AUTO_PARDISO_MIN_DOFS`` in fe/solver.py is set
from these. Run (pypardiso installed: ``pip install gelkit[pardiso]``):

    PYTHONPATH=.:plugins python bench/bench_direct.py [--cells fig7 fig6 fig5] [--repeat 3]
    PYTHONPATH=.:plugins python bench/bench_direct.py --runs
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: cell -> (case file, geometry overrides)
CELLS = {
    "fig7": ("fig7_aspect_ratio.toml", {"l_over_d": 20.0}),
    "fig6": ("fig6_capped_fibers.toml", {"D_over_d": 10.0, "L_over_l": 1.5}),
    "fig5": ("fig5_through_fiber.toml", {"D_over_d": 3.0}),
}


def tangents(cell: str) -> tuple[list, dict]:
    """The reduced blocks (K_uu, K_um, K_mm) of the first and last Newton tangents of a whole run of
    ``cell`` with the direct solver, and the run's facts."""
    from gelkit.interfaces import CellProblem
    from gelkit_builtins.fe.direct import DirectSolver
    from gelkit_builtins.fe.linsolve import reduce_blocks
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.theory.flory_rehner import chi_free

    case, over = CELLS[cell]
    data = tomllib.loads((ROOT / "cases" / case).read_text())
    geo = {k: v for k, v in data["geometry"].items() if k != "kind"} | over
    sol = {k: v for k, v in data["solver"].items() if k != "kind"}

    class Keep(DirectSolver):
        calls: list = []

        def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
            self.calls.append((K, cons))
            del self.calls[1:-1]  # the first and the last
            return super().solve(K, cons, rhs, rtol, indefinite_ok)

    mesh = FiberCell(FiberCell.Params(**geo)).build()
    chi = (float(chi_free(0.125, 1e-4)), float(chi_free(0.125 / 0.8**3, 1e-4)))
    problem = CellProblem(mesh, ConstantChi(), 1e-4, 0.125, chi)
    lin = Keep()
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = HexFESolver(HexFESolver.Params(**{**sol, "linear": lin})).solve(problem)
    st = res.stats
    facts = {"case": case, "geometry": over, "unknowns": st["mesh"]["n_unknowns"], "n_macro": st["mesh"]["n_macro"],
             "run_cpu": time.process_time() - t0, "factorisation_setup": st["timings"]["factorisation_setup"],
             "linear_solves": st["iterations"]["newton"], "A": res.steps[-1]["A"]}
    return [reduce_blocks(K, cons) for K, cons in lin.calls], facts


def set_threads(n: int) -> None:
    """MKL's thread count (PARDISO), at run time."""
    import ctypes

    from pypardiso import PyPardisoSolver

    PyPardisoSolver().libmkl.MKL_Set_Num_Threads(ctypes.c_int(n))


def timed(fn):
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.perf_counter() - w


def superlu(blocks):
    import scipy.sparse.linalg as spla

    from gelkit_builtins.fe.linsolve import Bordered

    A = Bordered(*blocks)
    K = A.K_uu.tocsc()
    lu, c, w = timed(lambda: spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                       options={"SymmetricMode": True}))
    sym = bool(np.array_equal(lu.perm_r, lu.perm_c))
    (x, b), cs, ws = timed(lambda: _solve(A, lu))
    return {"analyse_cpu": 0.0, "analyse_wall": 0.0, "factor_cpu": c, "factor_wall": w, "solve_cpu": cs,
            "solve_wall": ws, "res": _res(A, x, b), "neg": int((lu.U.diagonal() <= 0).sum()) if sym else None,
            "fill": int(lu.L.nnz + lu.U.nnz), "perturbed": None}


def _solve(A, lu):
    b = np.random.default_rng(1).standard_normal(A.n_u + A.n_m)
    return A.factor_solve(lu)[0](b), b


def _res(A, x, b):
    return float(np.linalg.norm(A.matvec(x) - b) / np.linalg.norm(b))


def pardiso(blocks, mtype: int):
    import scipy.sparse as sp
    from pypardiso import PyPardisoSolver

    from gelkit_builtins.fe.linsolve import Bordered

    A = Bordered(*blocks)
    M = (sp.triu(A.K_uu, format="csr") if mtype == -2 else A.K_uu.tocsr()).astype(np.float64)
    M.sort_indices()
    ps = PyPardisoSolver(mtype=mtype)

    def phase(p, b=None):
        ps.set_phase(p)
        return ps._call_pardiso(M, np.zeros((M.shape[0], 1)) if b is None else np.asfortranarray(b))

    class Factor:
        def solve(self, b):
            return phase(33, b)

    ps._check_A(M)
    _, ca, wa = timed(lambda: phase(11))
    _, cf, wf = timed(lambda: phase(22))
    neg = int(ps.iparm[22]) if mtype == -2 else None
    out = {"analyse_cpu": ca, "analyse_wall": wa, "factor_cpu": cf, "factor_wall": wf, "neg": neg,
           "pos": int(ps.iparm[21]) if mtype == -2 else None, "perturbed": int(ps.iparm[13]),
           "fill": int(ps.iparm[17])}
    (x, b), cs, ws = timed(lambda: _solve(A, Factor()))
    out.update(solve_cpu=cs, solve_wall=ws, res=_res(A, x, b), refinements=int(ps.iparm[6]))
    ps.set_phase(-1)
    ps._call_pardiso(sp.csr_matrix((0, 0)), np.zeros(0))
    return out


def best(fn, repeat):
    runs = [fn() for _ in range(repeat)]
    return min(runs, key=lambda r: r["analyse_cpu"] + r["factor_cpu"])


def measure(cell: str, repeat: int) -> list[dict]:
    blocks_list, facts = tangents(cell)
    print(f"\n{cell}: {facts['case']} {facts['geometry']}: {facts['unknowns']} unknowns ({facts['n_macro']} "
          f"macroscopic), {facts['linear_solves']} linear solves, run cpu {facts['run_cpu']:.1f} s of which "
          f"SuperLU factorisations {facts['factorisation_setup']:.1f} s (wall)", flush=True)
    rows = []
    for which, blocks in zip(("first", "last"), blocks_list):
        K = blocks[0]
        asym = float(abs(K - K.T).max() / abs(K).max())
        print(f"  {which} tangent: K_uu {K.shape[0]} x {K.shape[0]}, {K.nnz} nonzeros, max|K - K^T|/max|K| "
              f"{asym:.1e}")
        print(f"  {'solver':12} {'threads':>7} {'analyse':>13} {'factor':>13} {'solve':>13} {'ratio':>6} "
              f"{'ratio 22':>8} {'res':>8} {'neg':>5} {'perturbed':>9} {'fill':>9}")
        print(f"  {'':12} {'':>7} {'cpu   wall':>13} {'cpu   wall':>13} {'cpu   wall':>13}")
        base = best(lambda: superlu(blocks), repeat)
        cands = [("superlu", 1, base)]
        for mtype in (-2, 11):
            for n in (1, 2):
                set_threads(n)
                cands.append((f"pardiso {mtype}", n, best(lambda: pardiso(blocks, mtype), repeat)))
        set_threads(1)
        ref = base["factor_cpu"]
        for name, n, r in cands:
            ratio = ref / (r["analyse_cpu"] + r["factor_cpu"])
            ratio22 = ref / r["factor_cpu"]
            neg = "-" if r["neg"] is None else r["neg"]
            pert = "-" if r["perturbed"] is None else r["perturbed"]
            print(f"  {name:12} {n:>7} {r['analyse_cpu']:6.3f} {r['analyse_wall']:6.3f} {r['factor_cpu']:6.3f} "
                  f"{r['factor_wall']:6.3f} {r['solve_cpu']:6.3f} {r['solve_wall']:6.3f} {ratio:6.2f} "
                  f"{ratio22:8.2f} {r['res']:8.1e} {neg:>5} {pert:>9} {r['fill']:>9}", flush=True)
            rows.append({"cell": cell, "tangent": which, "solver": name, "threads": n, **r, "ratio": ratio,
                         "ratio_22": ratio22, **facts})
    return rows


#: whole runs (``--runs``): (bench_fe cell, element, formulation, mesh); the shipped Fig. 7 mesh among them
RUNS = [("capped_ld20", "hex8", "mixed", {"level": 0}), ("capped_ld20", "hex8", "mixed", {"level": 1}),
        ("capped_ld20", "hex27", "mixed", {"level": 0, "n_arc": 1}), ("capped_ld20", "hex27", "mixed", {"level": 0}),
        ("capped_ld20", "hex27", "mixed", {"n_arc": 1, "n_fiber": 3, "refine": 2, "n_gap": 2}),
        ("through_Dd3", "hex27", "full", {"level": 1}), ("through_Dd3", "hex27", "full", {"level": 2}),
        ("through_Dd3", "hex27", "full", {"level": 3})]


def runs() -> list[dict]:
    """Whole contraction runs with ``linear = "direct"`` and ``linear = "pardiso"``, each in its
    own single-threaded process (bench_fe.spawn): process CPU time, pardiso/direct ratio, |dA|."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_fe

    out = []
    print(f"{'cell':12} {'element':7} {'mesh':46} {'unknowns':>8} {'direct cpu':>10} {'pardiso cpu':>11} "
          f"{'ratio':>6} {'|A_d - A_p|':>11}", flush=True)
    for case, element, formulation, mesh in RUNS:
        spec = {"case": case, "mesh": {**mesh, "element": element}, "formulation": formulation}
        d = bench_fe.spawn({**spec, "solver": {"linear": "direct"}})
        p = bench_fe.spawn({**spec, "solver": {"linear": "pardiso"}})
        if "failed" in d or "failed" in p:
            print(f"{case:12} {element:7} {json.dumps(mesh):46} failed: {d.get('failed') or p.get('failed')}")
            continue
        row = {"case": case, "element": element, "mesh": mesh, "unknowns": d["unknowns"], "direct_cpu": d["cpu"],
               "pardiso_cpu": p["cpu"], "ratio": d["cpu"] / p["cpu"], "dA": abs(d["A"] - p["A"]),
               "direct_MB": d["MB"], "pardiso_MB": p["MB"]}
        out.append(row)
        print(f"{case:12} {element:7} {json.dumps(mesh):46} {row['unknowns']:>8} {d['cpu']:10.2f} {p['cpu']:11.2f} "
              f"{row['ratio']:6.2f} {row['dA']:11.1e}", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", nargs="*", default=list(CELLS), choices=list(CELLS))
    ap.add_argument("--repeat", type=int, default=3, help="factorisations per variant (the fastest is kept)")
    ap.add_argument("--runs", action="store_true", help="whole runs, direct against pardiso (RUNS), instead")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = runs() if args.runs else [r for cell in args.cells for r in measure(cell, args.repeat)]
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
