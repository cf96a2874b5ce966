"""Scene ``cell``: contraction of the fiber-reinforced unit cell by FE (paper section 4, Figs. 5-7).

The stimulus runs from s_i, where the free gel has phi_i, to s_f, where it has
phi_f = phi_i / alpha0^3 (Eq. 9): chi_free (Eq. 5) for constant chi, the generic free-gel
inversion (:func:`gelkit_builtins.theory.generic.free_stimulus`) for any other model (the PEO
model's stimulus is T). The reference state of the FE model is the free gel at phi_i. An
optional prestrain eps_par (Eq. 8, relative to the free gel at s_i) holds the cell's length
along the fiber at (1 + eps_par) times the free length (Fig. S4).

Every result carries an a posteriori estimate of its discretisation error, computed for that
run by companion solves on coarser (or, at refine 1, the next finer) meshes of the same family
(:mod:`gelkit_builtins.scenes.estimate`), with the time it cost. ``target_error`` instead picks
the cheapest discretisation (element, formulation, refine) predicted from cheap runs to meet the
target and verifies it with its own estimate (:meth:`CellContraction.run_to_target`).
"""

from __future__ import annotations

import math
import os
import time
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from gelkit.interfaces import CellProblem, mixing_trait
from gelkit.schema import FileStem, StrictModel
from gelkit_builtins.scenes import cell_plots
from gelkit_builtins.scenes.estimate import QUANTITIES, CompanionEstimator, ErrorEstimate

#: the smallest target_error a Newton tolerance allows, as a multiple of tol: the quantities of a
#: cell move by at most 0.02 tol between a run at tol and one at 1e-13 (hex8 refine 2, through
#: and capped cells, tol 1e-4 .. 1e-10), so 10 tol leaves the estimate's differences 500 times
#: above the Newton error
NEWTON_FLOOR = 10.0
#: ... and never below round-off in quantities of order one
ROUNDOFF_FLOOR = 1e-11
#: memory per unknown of a solve (bytes): the tangent (hex27: 81 x 3 entries a row), the AMG
#: hierarchy or SuperLU factors and the assembly blocks, rounded up
BYTES_PER_UNKNOWN = 40_000


def available_memory() -> int | None:
    """Bytes of memory available to a new solve (MemAvailable), None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def path_problems(sections) -> list[str]:
    """The initial and final free-gel states must exist for the case's model (a case-file error
    found before any mesh is built): the stimulus path of :meth:`CellContraction.stimulus_path`."""
    _k, model_cls, model_params = sections["model"]
    try:
        model = model_cls(model_params)
    except Exception:  # noqa: BLE001 - reported with the plugin's name when the case is built
        return []
    scene = CellContraction(cell_params(sections["scene"][2]), model, None, None)
    try:
        scene.stimulus_path()
    except ValueError as exc:
        return [f"scene: {exc}; choose phi_i, alpha0 or nv_vm where the free gel of this model "
                "contracts from phi_i to phi_i/alpha0^3"]
    return []


def cell_params(params) -> "CellContraction.Params":
    """The ``cell`` part of the parameters of a scene that extends it (cell-field, convergence)."""
    return CellContraction.Params(**{k: getattr(params, k) for k in CellContraction.Params.model_fields})


def fiber_fraction_of(mesh) -> float | None:
    """Fiber volume fraction of a cell: the generator's ``fiber_fraction``, else 1 - the exact gel
    volume over the cell volume D^2 L (fiber-cell's info), None when the mesh says neither."""
    info = getattr(mesh, "info", {})
    if "fiber_fraction" in info:
        return float(info["fiber_fraction"])
    try:
        whole = info["gel_volume_exact"] * (8 if info.get("part") == "eighth" else 1)
        return 1.0 - whole / (info["D"] ** 2 * info["L"])
    except (KeyError, TypeError):
        return None


class CellContraction:
    """Solve the cell from the initial to the final stimulus; report alpha_perp, alpha_par, A."""

    requires: ClassVar[tuple[str, ...]] = ("model", "geometry", "solver")
    #: summary keys a sweep can refine
    outputs: ClassVar[tuple[str, ...]] = ("alpha_perp", "alpha_par", "A", "mean_phi", "stimulus_i",
                                          "stimulus_f", "n_steps", "n_unknowns", "refine", "alpha_x",
                                          "alpha_y", "A_x", "A_y",
                                          *(f"err_{q}" for q in QUANTITIES), "error_order",
                                          "error_observed_order", "run_s", "estimate_s")
    plot_sweep = staticmethod(cell_plots.plot_sweep)

    class Params(StrictModel):
        phi_i: float = Field(0.125, gt=0, lt=1)
        """initial polymer fraction (free gel; reference state of the FE model)"""
        alpha0: float = Field(0.8, gt=0, lt=1)
        """isotropic contraction ratio of the free gel, phi_f = phi_i / alpha0^3 (Eq. 9)"""
        nv_vm: float = Field(1e-4, gt=0, le=100)
        """network parameter Nv/V_m"""
        eps_par: float | None = Field(None, ge=-0.5, le=10)
        """prestrain along the fiber relative to the free gel at the initial stimulus (Eq. 8);
        None leaves the macroscopic stretch along the fiber free. Compressions beyond -0.5 are
        refused: with a stiff network the prestretched state's transverse stretch lies within
        rounding of the dry limit J = phi_i (no representable equilibrium)"""
        name: FileStem = "cell"
        """base name of the output files (NAME.csv, NAME.pvd, NAME/NAME_0000.vtu, ...); letters,
        digits, '_', '.', '-' only"""
        output_steps: Literal["all", "last", "none"] = "all"
        """which load steps get a VTU file (NAME/NAME_<k>.vtu in NAME.pvd): every step, the final
        state only, or none (the CSV and run.json are always written; "none" does not load vtk)"""
        error_estimate: Literal["auto", "finer", "none"] = "auto"
        """a posteriori discretisation error of the result: auto (companion solves on the coarser
        meshes refine m-1, m-2; at refine 1 on refine 2 when it has at most error_max_unknowns
        unknowns), finer (always the next finer mesh) or none (the bare run; "not estimated")"""
        error_max_unknowns: int = Field(5_000, ge=1, le=100_000_000)
        """largest finer companion mesh (unknowns) that error_estimate = "auto" solves at refine 1"""
        target_error: float | None = Field(None, gt=0, lt=1)
        """choose the cheapest discretisation (element, formulation, refine) whose own estimated
        error of target_quantity is at most this, predicted from cheap runs and verified by its
        estimate; the result is that mesh's (README, "Error estimate of a cell run")"""
        target_candidates: list[Literal["hex8/mixed", "hex8/full", "hex27/mixed", "hex27/full"]] | None = None
        """the element/formulation families target_error chooses from; None: the case's own,
        hex8/mixed and hex27/mixed"""
        target_quantity: Literal["alpha_perp", "alpha_par", "A", "mean_phi"] = "A"
        """the quantity target_error applies to"""
        max_refine: int = Field(16, ge=2, le=64)
        """largest subdivision factor the target_error search may try"""

        @model_validator(mode="after")
        def _final_state_exists(self):
            """The contracted free gel must have phi_f = phi_i / alpha0^3 < 1 (a case-file error)."""
            phi_f = self.phi_i / self.alpha0**3
            if not phi_f < 1:
                raise ValueError(
                    f"phi_i/alpha0^3 = {phi_f:.4g} is the final polymer fraction phi_f and must be below 1: "
                    f"with phi_i = {self.phi_i:g} alpha0 must exceed phi_i^(1/3) = {self.phi_i ** (1 / 3):.6g}, "
                    f"or with alpha0 = {self.alpha0:g} phi_i must be below alpha0^3 = {self.alpha0**3:.6g}")
            return self

    @classmethod
    def check(cls, sections) -> list[str]:
        """The free-gel path exists for the model; target_error needs an estimate, a geometry with
        ``refine`` and a reachable target."""
        _n, _c, p = sections["scene"]
        problems = path_problems(sections)
        if p.target_error is None:
            return problems
        if p.error_estimate == "none":
            problems.append("scene.target_error: needs an error estimate (got error_estimate = \"none\"); "
                            "remove error_estimate or target_error")
        _n, _c, gp = sections["geometry"]
        if "refine" not in type(gp).model_fields:
            problems.append(f"scene.target_error: needs a geometry with a 'refine' parameter (e.g. "
                            f"fiber-cell; got {type(gp).__name__})")
        elif p.target_candidates is not None and "element" not in type(gp).model_fields:
            problems.append(f"scene.target_candidates: needs a geometry with an 'element' parameter (e.g. "
                            f"fiber-cell; got {type(gp).__name__}); remove target_candidates to search "
                            "the case's own element and formulation")
        _n, _c, sp = sections["solver"]
        tol = getattr(sp, "tol", None)
        if tol is not None:
            floor = max(NEWTON_FLOOR * tol, ROUNDOFF_FLOOR)
            if p.target_error < floor:
                problems.append(f"scene.target_error: must be at least {floor:.1e} = max({NEWTON_FLOOR:g} x "
                                f"solver.tol, {ROUNDOFF_FLOOR:g}) for solver.tol = {tol:g} (got "
                                f"{p.target_error:g}); lower solver.tol or raise target_error")
        return problems

    def __init__(self, params: "CellContraction.Params", model, geometry, solver):
        self.params, self.model, self.geometry, self.solver = params, model, geometry, solver

    def stimulus_path(self) -> tuple[float, float]:
        """(s_i, s_f) at which the free gel has phi_i and phi_i/alpha0^3."""
        p = self.params
        phi = np.array([p.phi_i, p.phi_i / p.alpha0**3])
        if phi[1] >= 1:
            raise ValueError(f"phi_f = phi_i/alpha0^3 = {phi[1]:.4g} must be below 1")
        if mixing_trait(self.model, "chi_bar_is_stimulus"):  # constant chi: Eq. 5 directly
            from gelkit_builtins.theory.flory_rehner import chi_free

            s = chi_free(phi, p.nv_vm)
        else:
            from gelkit_builtins.theory.generic import free_stimulus

            out = free_stimulus(self.model, p.nv_vm, phi)
            s = np.asarray(out["s"], dtype=float)
            if not np.all(np.isfinite(s)):
                raise ValueError(f"no free-gel stimulus for phi = {phi.tolist()}: {list(out.get('reason', []))}")
        return float(s[0]), float(s[1])

    def problem(self) -> CellProblem:
        p = self.params
        mesh = self.geometry.build()
        lam_par = None if p.eps_par is None else 1.0 + p.eps_par
        return CellProblem(mesh, self.model, p.nv_vm, p.phi_i, self.stimulus_path(), lam_par=lam_par,
                           options={"name": p.name, "output_steps": p.output_steps})

    def values(self, result) -> dict[str, float]:
        """The reported quantities of a solve (its last step)."""
        last = dict(result.steps[-1])
        last.setdefault("alpha_y", last.get("alpha_perp_y", last["alpha_perp"]))
        last.setdefault("A_y", last["alpha_par"] / last["alpha_y"])
        return {q: float(last[q]) for q in QUANTITIES}

    def on_geometry(self, geometry) -> "CellContraction":
        """The same cell (model, stimulus path, solver settings) on another mesh, without output."""
        return CellContraction(self.params, self.model, geometry, type(self.solver)(self.solver.params))

    def _solve_values(self, geometry) -> dict[str, float]:
        scene = self.on_geometry(geometry)
        result = scene.solver.solve(scene.problem(), None)
        # the companion's stability checks, for the mesh dependence of a perturbed branch
        self.__dict__.setdefault("companion_stability", {})[CompanionEstimator.factor(geometry)] = \
            result.stats.get("stability")
        return scene.values(result)

    def estimator(self) -> CompanionEstimator:
        return CompanionEstimator(self.params.error_estimate, self.params.error_max_unknowns)

    def run(self, run=None) -> dict:
        if self.params.target_error is not None:
            return self.run_to_target(run)
        t0 = time.perf_counter()
        problem = self.problem()
        result = self.solver.solve(problem, run)
        run_s = time.perf_counter() - t0
        self.run_values, self.companion_stability = self.values(result), {}
        est = self.estimator().estimate(self, self.run_values, self._solve_values,
                                        QUANTITIES + tuple(self.extra_orders()), self.extra_orders())
        mixed = branch_mismatch(result.stats.get("stability"), self.companion_stability,
                                CompanionEstimator.factor(self.geometry))
        if mixed and est.estimated:
            est.note = "; ".join(t for t in (est.note, mixed) if t)
        return self._summary(problem, result, run_s, est, run)

    def extra_orders(self) -> dict[str, float]:
        """Quantities beyond :data:`QUANTITIES` that :meth:`values` reports and the estimate
        covers, with their nominal orders (none for ``cell``; scene ``cell-field`` adds its
        stress extremes)."""
        return {}

    def families(self) -> list[tuple[str, str]]:
        """The (element, formulation) families target_error chooses from (``target_candidates``;
        by default the case's own, hex8 Q1/P0 and hex27 Q2/P1), those the geometry can build."""
        from gelkit_builtins.fe.solver import resolve_formulation

        gp = self.geometry.params
        own_el = getattr(gp, "element", None)
        own = (own_el or "hex8", resolve_formulation(getattr(self.solver.params, "formulation", "auto"),
                                                     27 if own_el == "hex27" else 8))
        if own_el is None or "element" not in type(gp).model_fields:
            return [own]  # a geometry without an element choice: its own family only
        wanted = self.params.target_candidates
        fams = [own, ("hex8", "mixed"), ("hex27", "mixed")] if wanted is None else [
            tuple(c.split("/")) for c in wanted]
        return list(dict.fromkeys(fams))

    def on_family(self, family: tuple[str, str], m: int) -> "CellContraction":
        """The same cell on refine m of the (element, formulation) family, without output."""
        element, formulation = family
        gp = self.geometry.params
        upd = {"level": 0, "refine": m}
        if "element" in type(gp).model_fields:
            upd["element"] = element
        geometry = type(self.geometry)(gp.model_copy(update=upd))
        sp = self.solver.params
        solver = type(self.solver)(sp.model_copy(update={"formulation": formulation})
                                   if "formulation" in type(sp).model_fields else sp)
        return CellContraction(self.params, self.model, geometry, solver)

    def run_to_target(self, run=None) -> dict:
        """The cheapest discretisation whose own estimate of target_quantity meets target_error.

        1. Cheap runs: refine 1 and 2 of every candidate family (:meth:`families`). Each gives
           the estimate of refine 2 from refine 1 (and of refine 1 from refine 2) with the
           family's nominal order p; a family that already meets the target there is a candidate
           answer at that run's cost.
        2. Otherwise predict, per family, the error e(m) = e(m0) (m0/m)^p from its finest
           estimated mesh m0 and the smallest refine m meeting the target, and the cost of that
           run and its missing companions (m-1, m-2) from the family's own CPU times,
           t(m) = t(2) (n(m)/n(2))^beta with beta the exponent seen between refine 1 and 2 (kept
           in [1, 2]), n the unknowns. Solve the predicted cheapest; its estimate (from its
           coarser companions, observed order with three meshes) verifies it. Not met: its
           family's prediction restarts from that estimate, and the choice is made again.

        The result is the chosen mesh's run (its files are written by a solve of it with
        ``run``), with the error reached, its run time and the search's (``walk_s``);
        run.json records every family's solves and predictions and the reason of the choice."""
        p = self.params
        q, target = p.target_quantity, p.target_error
        free = available_memory()
        walk_t0 = time.perf_counter()
        fams = self.families()
        solved: dict[tuple, dict] = {}  # (family, m) -> values, seconds, unknowns, problem, result
        latest: dict[tuple, tuple[int, float, float]] = {}  # family -> (m0, error at m0, order)
        log: dict[str, dict] = {f"{e}/{fo}": {"solves": {}, "predictions": []} for e, fo in fams}
        skipped: dict[str, str] = {}

        def fits(fam, m):
            scene = self.on_family(fam, m)
            n = CompanionEstimator.unknowns(scene.geometry, scene.solver)
            return n, free is None or n * BYTES_PER_UNKNOWN <= free

        def solve(fam, m, with_run=None):
            scene = self.on_family(fam, m)
            n, ok = fits(fam, m)
            if not ok:
                raise MemoryError(n)
            t0, c0 = time.perf_counter(), time.process_time()
            problem = scene.problem()
            result = scene.solver.solve(problem, with_run)
            rec = {"values": scene.values(result), "seconds": time.perf_counter() - t0,
                   "cpu": time.process_time() - c0,
                   "unknowns": int(result.stats.get("mesh", {}).get("n_unknowns", n)), "n_mesh": n,
                   "problem": problem, "result": result, "scene": scene, "output": with_run is not None}
            solved[fam, m] = rec
            log[f"{fam[0]}/{fam[1]}"]["solves"][m] = {"seconds": rec["seconds"], "cpu_seconds": rec["cpu"], "unknowns": rec["unknowns"],
                                                      q: rec["values"][q]}
            return rec

        def estimate(fam, m) -> ErrorEstimate:
            scene = solved[fam, m]["scene"]
            mode = "finer" if m == 1 else "auto"
            est = CompanionEstimator(mode, 10**12).estimate(
                scene, solved[fam, m]["values"], lambda g, f=fam: solved[f, g.params.factor()]["values"])
            est.companions = [(k, solved[fam, k]["seconds"]) for k, _t in est.companions]
            return est

        def others(chosen):  # what the other families were predicted to need
            out = []
            for g in latest:
                if g != chosen:
                    pr = log[f"{g[0]}/{g[1]}"]["predictions"][-1]
                    out.append(f"{g[0]}/{g[1]} " + (f"refine {pr['refine']} {pr['seconds']:.2f} s" if pr.get("refine")
                                                    else pr["why"]))
            return out

        met = []  # (run CPU seconds, family, m, estimate)
        for fam in fams:
            key = f"{fam[0]}/{fam[1]}"
            try:
                for m in (1, 2):
                    solve(fam, m)
            except MemoryError as e:
                skipped[key] = (f"refine {m} has {e.args[0]} unknowns, about "
                                f"{e.args[0] * BYTES_PER_UNKNOWN / 2**30:.2g} GiB, over the "
                                f"{(free or 0) / 2**30:.2g} GiB available")
                continue
            for m in (1, 2):
                est = estimate(fam, m)
                log[key]["solves"][m]["error"] = est.errors[q]
                if est.errors[q] <= target:
                    met.append((solved[fam, m]["cpu"], fam, m, est))
            latest[fam] = (2, est.errors[q], CompanionEstimator.nominal(  # est: refine 2's
                solved[fam, 2]["scene"].geometry, solved[fam, 2]["scene"].solver))
        if not latest:
            raise MemoryError(
                f"target_error = {target:g} on {q} not reached: refine 1 or 2 of every candidate "
                f"discretisation needs more than the memory ({BYTES_PER_UNKNOWN / 1000:.0f} kB per "
                "unknown): " + "; ".join(f"{k}: {v}" for k, v in skipped.items())
                + ". Raise target_error or run on a machine with more memory")
        if met:
            _t, fam, m, est = min(met, key=lambda x: x[0])
            reason = (f"the cheap runs already meet the target: {fam[0]}/{fam[1]} refine {m} "
                      f"({est.errors[q]:.2e} <= {target:g}) is the fastest of "
                      + ", ".join(f"{f[0]}/{f[1]} refine {k} ({t:.2f} s)" for t, f, k, _e in sorted(met, key=lambda x: x[0])))
        else:
            fam = m = est = None
            while True:
                preds = []
                for f, (m0, e0, order) in latest.items():
                    pred = self._predict(f, m0, e0, order, target, solved, fits)
                    log[f"{f[0]}/{f[1]}"]["predictions"].append(pred)
                    if pred.get("refine") is not None:
                        preds.append((pred["seconds"], f, pred))
                if not preds:
                    best = min(latest.items(), key=lambda kv: kv[1][1])
                    (bf, (bm, be, _o)) = best
                    why = "; ".join([f"{f[0]}/{f[1]}: {log[f'{f[0]}/{f[1]}']['predictions'][-1]['why']}"
                                     for f in latest] + [f"{k}: {v}" for k, v in skipped.items()])
                    exc = MemoryError if "GiB available" in why else RuntimeError
                    raise exc(f"target_error = {target:g} on {q} not reached: {why}. The smallest "
                              f"estimate reached is {be:.2e} ({bf[0]}/{bf[1]} refine {bm}); raise "
                              "target_error or max_refine" + (", or run on a machine with more memory"
                                                               if exc is MemoryError else ""))
                _cost, f, pred = min(preds, key=lambda x: x[0])
                k = pred["refine"]
                for c in (k - 2, k - 1):
                    if c >= 1 and (f, c) not in solved:
                        solve(f, c)
                solve(f, k, run)
                est = estimate(f, k)
                log[f"{f[0]}/{f[1]}"]["solves"][k]["error"] = est.errors[q]
                order = est.order if math.isfinite(est.order) else latest[f][2]
                latest[f] = (k, est.errors[q], order)
                if est.errors[q] <= target:
                    fam, m = f, k
                    reason = (f"predicted cheapest: {f[0]}/{f[1]} refine {k} (predicted {pred['error']:.2e} "
                              f"in {pred['seconds']:.2f} s CPU with its companions; against "
                              + "; ".join(others(f))
                              + f"); its own estimate {est.errors[q]:.2e} meets {target:g}")
                    break
        rec = solved[fam, m]
        if not rec["output"] and run is not None:  # the chosen run's files: a solve of it with run
            rec_out = solve(fam, m, run)
            rec.update(problem=rec_out["problem"], result=rec_out["result"], output=True)
        scene = rec["scene"]
        self.geometry, self.solver = scene.geometry, scene.solver
        walk_s = time.perf_counter() - walk_t0
        out = self._summary(rec["problem"], rec["result"], rec["seconds"], est, run)
        chosen = f"{fam[0]}/{fam[1]}"
        out.update(target_error=target, target_quantity=q, target_refine=m, walk_s=walk_s,
                   target_discretisation=chosen, target_reason=reason)
        out["headline"]["target"] = (f"|d{q}| <= {target:g}: {chosen} refine {m} reached {est.errors[q]:.2e} "
                                     f"({rec['seconds']:.2f} s; search {walk_s:.2f} s over "
                                     f"{len(solved)} solve(s)); {reason}")
        if run is not None and hasattr(run, "record"):
            run.record("target_error", {"target": target, "quantity": q, "chosen": {
                "discretisation": chosen, "element": fam[0], "formulation": fam[1], "refine": m,
                "error": est.errors[q], "seconds": rec["seconds"]}, "reason": reason, "search_seconds": walk_s,
                "families": log, "skipped": skipped})
        return out

    def _predict(self, fam, m0, e0, order, target, solved, fits) -> dict:
        """The smallest refine m > m0 of ``fam`` predicted to meet ``target`` (e(m) = e0 (m0/m)^p)
        and the seconds of it and its missing companions (run_to_target's cost model)."""
        p = self.params
        if e0 <= target:  # pragma: no cover - met families end the search
            return {"refine": None, "why": "met"}
        if not (math.isfinite(e0) and math.isfinite(order) and order > 0):
            return {"refine": None, "why": f"no usable estimate at refine {m0}"}
        m = max(m0 + 1, math.ceil(m0 * (e0 / target) ** (1.0 / order) - 1e-9))
        n_m, ok = fits(fam, min(m, p.max_refine))
        if not ok:
            free = available_memory() or 0
            return {"refine": None, "why": (
                f"refine {min(m, p.max_refine)} {'(predicted) ' if m <= p.max_refine else ''}has {n_m} unknowns, "
                f"about {n_m * BYTES_PER_UNKNOWN / 2**30:.2g} GiB, over the {free / 2**30:.2g} GiB available")}
        if m > p.max_refine:
            return {"refine": None, "why": f"refine {m} predicted (e(refine {m0}) = {e0:.2e}, order "
                                           f"{order:.2f}), beyond max_refine = {p.max_refine}"}
        s1, s2 = solved[fam, 1], solved[fam, 2]
        beta = math.log(max(s2["cpu"], 1e-9) / max(s1["cpu"], 1e-9)) / math.log(s2["n_mesh"] / s1["n_mesh"])
        beta = min(max(beta, 1.0), 2.0)
        seconds = 0.0
        for k in (m - 2, m - 1, m):
            if k >= 1 and (fam, k) not in solved:
                n_k = n_m if k == m else fits(fam, k)[0]
                seconds += s2["cpu"] * (n_k / s2["n_mesh"]) ** beta  # n counted alike
        return {"refine": m, "error": e0 * (m0 / m) ** order, "seconds": seconds, "beta": beta,
                "from_refine": m0, "order": order}

    def _summary(self, problem, result, run_s: float, est: ErrorEstimate, run) -> dict:
        last = result.steps[-1]
        mesh = result.stats.get("mesh", {})
        out = {"alpha_perp": last["alpha_perp"], "alpha_par": last["alpha_par"], "A": last["A"],
               "mean_phi": last["mean_phi"], "stimulus_i": problem.stimulus_path[0],
               "stimulus_f": problem.stimulus_path[1],
               "chi_bar_is_stimulus": bool(mixing_trait(self.model, "chi_bar_is_stimulus")),
               "n_steps": len(result.steps) - 1,
               "n_unknowns": mesh.get("n_unknowns"), "refine": CompanionEstimator.factor(self.geometry),
               **{f"err_{q}": est.errors[q] for q in QUANTITIES},
               "error_method": est.method, "error_order": est.order,
               "error_observed_order": est.observed_order, "error_note": est.note,
               "run_s": run_s, "estimate_s": est.seconds,
               # in-plane contraction per direction (alpha_perp is alpha_x) and the fiber content
               "alpha_x": last["alpha_perp"], "alpha_y": last.get("alpha_perp_y", last["alpha_perp"]),
               # A is alpha_par / alpha_x; per direction A_x (= A) and A_y = alpha_par / alpha_y
               "A_x": last["A"], "A_y": last["alpha_par"] / last.get("alpha_perp_y", last["alpha_perp"]),
               "fiber_fraction": fiber_fraction_of(problem.mesh),
               # the cell a packed geometry solved and the symmetries it used (packed-cell)
               **({"cell_symmetry": problem.mesh.info["symmetry_text"]}
                  if "symmetry_text" in getattr(problem.mesh, "info", {}) else {}),
               "headline": {"alpha_perp": f"{last['alpha_perp']:.8f}", "alpha_par": f"{last['alpha_par']:.8f}",
                            "A": f"{last['A']:.8f}"}}
        stab = result.stats.get("stability")
        if stab is not None:
            out["stability"] = stab
            # scalars for the sweep CSV: the worst verdict of the run and its unstable steps
            n = stab["steps"]
            out["stability_verdict"] = ("unstable" if n["unstable"] or stab.get("lost") else
                                        "stable" if n["stable"] and not n["not checked"] else
                                        "not checked" if not n["stable"] else "partly checked")
            out["unstable_steps"] = int(n["unstable"])
            out["headline"]["stability"] = stability_headline(stab)
            if stab.get("perturbed"):
                rel = [est.errors[q] / abs(out[q]) for q in ("alpha_perp", "alpha_par", "A")
                       if math.isfinite(est.errors[q]) and out[q]]
                verdict = branch_mesh_dependence(stab, getattr(self, "companion_stability", {}),
                                                 CompanionEstimator.factor(self.geometry), max(rel, default=math.nan),
                                                 (result.stats.get("mesh") or {}).get("formulation"))
                stab["mesh_dependence"] = verdict
                out["headline"]["lower-energy branch"] = verdict["message"]
                import warnings

                from gelkit_builtins.fe.newton import StabilityWarning

                warnings.warn(f"gelkit: {verdict['message']}", StabilityWarning, stacklevel=2)
        out["headline"]["error estimate"] = error_headline(est, run_s)
        if run is not None and hasattr(run, "write_csv"):
            run.write_csv(f"{self.params.name}_error.csv", error_table({**getattr(self, "run_values", {}), **out}, est))
        if run is not None and hasattr(run, "record"):
            run.record("cell", {k: v for k, v in out.items() if k != "headline"})
            run.record("error_estimate", {"method": est.method, "errors": est.errors, "order": est.order,
                                          "observed_order": est.observed_order, "note": est.note,
                                          "companions": [{"refine": k, "seconds": t} for k, t in est.companions],
                                          "run_seconds": run_s, "estimate_seconds": est.seconds})
        self.result, self.estimate = result, est
        return out


#: an onset of instability that moves between the run's and a companion mesh by more than this
#: many times the run's largest relative discretisation error (of alpha_perp, alpha_par, A) moves
#: with the mesh: a bifurcation of the continuum converges at least as fast as those quantities
#: (eigenvalues converge at twice the rate of the solution's error), an element artefact does not
ONSET_SHIFT_FACTOR = 10.0


def branch_mesh_dependence(stab: dict, companions: dict, m: int | None, rel_error: float = math.nan,
                           formulation: str | None = None) -> dict:
    """Is the lower-energy branch that ``on_unstable = "perturb"`` followed a property of the
    mesh? Decided from two computations, never from a list of known cases:

    * the homogeneous theory at the Gauss points of the perturbed state (solver report
      ``material``, :func:`gelkit_builtins.fe.stability.material_convexity`): where the gel's
      free energy is not convex in J (d2W/dJ2 < 0, its spinodal) or not strongly elliptic, the
      model has no gradient term, so nothing but the mesh sets the size of the pattern the
      state separates into;
    * the companion solves of the error estimate (other members of the mesh family, same path
      and settings): a finer companion that stays stable along the whole path shows that the
      instability belongs to the run's mesh (a coarser one does not: it may be too coarse to
      resolve the unstable mode, as on a thin end gap), and so does an onset that moves between the meshes
      by more than :data:`ONSET_SHIFT_FACTOR` times ``rel_error`` (relative), the run's largest
      relative error estimate. The branches followed on both meshes (energy below the unstable
      state, largest displacement change) are reported beside.

    The message's advice follows the reasons: past the spinodal no mesh converges the pattern
    (only the cell averages, within their error estimates, mean something); an instability of
    the mesh alone calls for a finer mesh, or the mixed element where ``formulation`` is "full".

    Returns ``verdict`` ("mesh-dependent", "no sign of mesh dependence" or "undecided"), the
    ``reasons`` and other ``evidence``, and a one-line ``message``."""
    reasons, evidence = [], []
    mats = [r["material"] for r in stab.get("perturbed", []) if r.get("material")]
    bad = 0
    if mats:
        n_pts = sum(x["gauss_points"] for x in mats)
        bad = sum(x["nonconvex_points"] for x in mats)
        loc = sum(x["nonelliptic_points"] for x in mats)
        lo, hi = min(x["min_d2W_dJ2"] for x in mats), max(x["max_d2W_dJ2"] for x in mats)
        if bad:
            reasons.append(f"the gel's free energy is not convex in J (d2W/dJ2 < 0, down to {lo:.3g}: "
                           f"the spinodal) at {bad} of {n_pts} Gauss points of the perturbed state, and "
                           "the model has no gradient term to set a length scale")
        if loc:
            reasons.append(f"the material loses strong ellipticity at {loc} of {n_pts} Gauss points")
        if not bad and not loc:
            evidence.append(f"the gel is convex in J (d2W/dJ2 from {lo:.3g} to {hi:.3g}) and strongly "
                            f"elliptic at all {n_pts} Gauss points of the perturbed state, so the "
                            "homogeneous theory has no instability there")
    lost = stab.get("lost") or {}
    s_on = lost.get("stimulus_unstable")
    compared = undeciding = 0
    for k, cs in sorted((companions or {}).items(), key=lambda kv: kv[0] or 0):
        if not cs:
            continue
        n = cs["steps"]
        if not n["stable"]:
            continue
        compared += 1
        if cs.get("lost") is None and not n["unstable"]:
            text = (f"the companion mesh refine {k} stays stable along the whole path ({n['stable']} "
                    f"checked steps), while refine {m} loses stability at {s_on:.6g}")
            if k is not None and m is not None and k < m:
                evidence.append(text + "; a coarser mesh may not resolve the unstable mode, so this "
                                "does not decide")
                undeciding += 1
            else:
                reasons.append(text)
        elif cs.get("lost"):
            s_k = cs["lost"]["stimulus_unstable"]
            shift = abs(s_k - s_on) / max(abs(s_on), 1e-300)
            text = (f"the onset moves from {s_on:.6g} (refine {m}) to {s_k:.6g} (companion refine {k}), "
                    f"a relative shift of {shift:.2g}")
            if math.isfinite(rel_error) and shift > ONSET_SHIFT_FACTOR * rel_error:
                reasons.append(text + f", {shift / rel_error:.3g} times the run's largest relative error "
                               f"estimate {rel_error:.2g}")
            else:
                evidence.append(text + (f" (within {ONSET_SHIFT_FACTOR:g} times the run's relative error "
                                        f"estimate {rel_error:.2g})" if math.isfinite(rel_error) else
                                        " (no error estimate to compare with)"))
            for name, st_ in ((f"refine {m}", stab), (f"refine {k}", cs)):
                rep = next((r for r in st_.get("perturbed", []) if r.get("followed") is not None), None)
                if rep is not None:
                    b = next(b for b in rep["branches"] if b["sign"] == rep["followed"])
                    evidence.append(f"{name} follows a branch at {rep['stimulus']:.6g} "
                                    f"whose energy lies {rep['energy_unstable'] - b['energy']:.3g} below the unstable state's, "
                                    f"displacements changed by up to {b['max_displacement_change']:.3g}")
    if not compared:
        evidence.append("no companion solve with stability checks to compare with (the error estimate "
                        "made none)")
    verdict = ("mesh-dependent" if reasons else "no sign of mesh dependence" if compared > undeciding and mats
               else "undecided")
    head = 'the lower-energy branch that on_unstable = "perturb" follows '
    if verdict == "mesh-dependent":
        if bad:
            advice = ("the gel separates into swollen and collapsed regions whose size only the mesh "
                      "sets, so refining does not converge the pattern; compare the cell averages with "
                      "their error estimates")
        elif formulation == "full":
            advice = "refine the mesh or use formulation = \"mixed\""
        else:
            advice = "refine the mesh"
        msg = head + "is mesh-dependent: " + "; ".join(reasons) + ". " + advice[0].upper() + advice[1:]
    elif verdict == "undecided":
        msg = head + "may be mesh-dependent (not decided): " + "; ".join(evidence)
    else:
        msg = head + "shows no sign of mesh dependence: " + "; ".join(evidence)
    return {"verdict": verdict, "reasons": reasons, "evidence": evidence, "message": msg}


def branch_mismatch(stab: dict | None, companions: dict, m: int | None) -> str:
    """'' when the run and its companion solves agree on stability along the path, else a note
    for the error estimate: where one path lost stability and a companion's stayed stable (or
    the other way round), their final states may lie on different branches, and their difference
    is then not the discretisation error alone."""
    def lost_at(st):
        if not st:
            return None, False
        n = st.get("steps") or {}
        checked = bool(n.get("stable") or n.get("unstable"))
        return (st.get("lost") or {}).get("stimulus_unstable"), checked

    s_run, checked = lost_at(stab)
    if not checked:
        return ""
    parts = []
    for k, cs in sorted((companions or {}).items(), key=lambda kv: kv[0] or 0):
        s_k, checked_k = lost_at(cs)
        if not checked_k or (s_run is None) == (s_k is None):
            continue
        if s_run is not None:
            parts.append(f"refine {m} loses stability at {s_run:.6g} while its companion refine {k} stays stable")
        else:
            parts.append(f"its companion refine {k} loses stability at {s_k:.6g} while refine {m} stays stable")
    if not parts:
        return ""
    return ("; ".join(parts) + ": the meshes may end on different branches, so the estimate may not be "
            "the discretisation error alone (on_unstable = \"perturb\" says whether the branch is the mesh's)")


def stability_headline(stab: dict) -> str:
    """One line on the stability checks of a run (solver stats["stability"])."""
    n = stab["steps"]
    if stab.get("lost"):
        return stab["lost"]["message"] + f" ({n['unstable']} unstable step(s), on_unstable = {stab['on_unstable']})"
    if n["stable"] and not n["not checked"]:
        return f"stable at all {n['stable']} steps"
    if not n["stable"] and not n["unstable"]:
        return "not checked"
    return f"stable at {n['stable']} checked steps, {n['not checked']} not checked"


def error_table(out: dict, est: ErrorEstimate) -> dict[str, list]:
    """NAME_error.csv: one row per solve (the run, then its companions) with its mesh, wall time
    and quantities, the run's row with the estimated errors: error against run time per run."""
    qs = list(dict.fromkeys([*QUANTITIES, *est.errors]))
    rows = [{"solve": "run", "refine": out["refine"], "seconds": out["run_s"],
             **{q: out.get(q, math.nan) for q in qs}, **{f"err_{q}": est.errors.get(q, math.nan) for q in qs},
             "method": est.method, "order": est.order, "note": est.note}]
    for k, t in est.companions:
        vals = est.values.get(k, {})
        rows.append({"solve": "companion", "refine": k, "seconds": t,
                     **{q: vals.get(q, math.nan) for q in qs}})
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return {k: [r.get(k, "") for r in rows] for k in keys}


def error_headline(est: ErrorEstimate, run_s: float) -> str:
    """One line: the estimated errors, the method and what they cost beside the run."""
    if not est.estimated:
        return f"not estimated ({est.note})"
    order = "" if not math.isfinite(est.order) else (
        f", order {est.order:.2f}" + (" observed" if est.order == est.observed_order else " nominal"))
    errs = ", ".join(f"|d{q}| ~ {est.errors[q]:.1e}" for q in ("alpha_perp", "alpha_par", "A"))
    share = f" = {est.seconds / run_s:.0%} of the run" if run_s > 0 else ""
    return (f"{errs} ({est.method}{order}; +{est.seconds:.2f} s{share})"
            + (f"; {est.note}" if est.note else ""))
