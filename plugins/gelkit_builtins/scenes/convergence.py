"""Scene ``convergence``: mesh convergence and error against run time of one FE cell case.

The case's ``[geometry]`` (a generator with ``level`` and ``element`` parameters, e.g.
``fiber-cell``) and ``[solver]`` (``hex-fe``) sections give the cell; this scene reruns it
through the ``cell`` scene for every *variant* (element, hex8 formulation, linear solver),
every mesh ``level`` and every Newton ``tol`` listed, records wall time with the solver's split
(assembly, AMG setup, Krylov, factorisation), and estimates the discretisation error of
alpha_perp, alpha_par and A by Richardson extrapolation.

Richardson extrapolation (gelkit_builtins.richardson) on the last three meshes of each variant
gives the observed order and the extrapolated value; the reference of every error in the table is
the extrapolated value of the variant with the smallest uncertainty among those with an observed
order (``reference = "auto"``), so all variants are measured against one number.

Outputs: ``convergence.csv`` (one row per run: variant, level or refine, tol, unknowns, wall time
and its split, the three quantities and their errors against the reference), ``richardson.csv``
(per variant and quantity: the meshes and values used, observed orders, extrapolated value,
uncertainty) and ``convergence.png`` (error against wall time, log-log, one panel per quantity).
"""

from __future__ import annotations

import math
import time
from typing import Annotated, ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from gelkit.schema import StrictModel
from gelkit_builtins.richardson import richardson
from gelkit_builtins.scenes.cell import CellContraction, cell_params, path_problems
from gelkit_builtins.scenes.cell_plots import plot_error_vs_time

QUANTITIES = ("alpha_perp", "alpha_par", "A")
#: nominal convergence order of each quantity per element (used when the observed order is unusable)
NOMINAL_ORDER = {"hex8": 2.0, "hex27": 4.0}


class Variant(StrictModel):
    """One discretisation: element, formulation and linear solver."""

    element: Literal["hex8", "hex27"] = "hex27"
    formulation: Literal["mixed", "full"] = "mixed"
    """mixed (Q1/P0 on hex8, Q2/P1-disc on hex27) or full integration (2^3 / 3^3 points)"""
    linear: Literal["auto", "amg", "direct", "pardiso"] | None = None
    """linear solver; None keeps the [solver] section's choice ("pardiso" needs the gelkit[pardiso]
    extra, checked before the study starts)"""
    label: str | None = None
    """name in the table and legend (default: element-formulation)"""
    tols: list[float] | None = None
    """Newton tolerances of this variant (default: the scene's tols)"""
    levels: list[int] | None = None
    """mesh levels of this variant (default: the scene's levels)"""
    refine: list[int] | None = None
    """subdivision factors of this variant instead of levels, e.g. [1, 2, 3, 4] (h = h0/m)"""

    @model_validator(mode="after")
    def _one_sequence(self):
        if self.levels is not None and self.refine is not None:
            raise ValueError("give a variant levels or refine, not both")
        for name, seq, low in (("levels", self.levels, 0), ("refine", self.refine, 1)):
            _check_increasing(name, seq, low)
        return self

    def name(self) -> str:
        if self.label:
            return self.label
        return f"{self.element}-{self.formulation}" + (f"-{self.linear}" if self.linear else "")


#: the finest mesh a study may name: level 8 (refine 256) is the geometry's own bound
HIGHEST = {"levels": 8, "refine": 256}


def _check_increasing(name: str, seq: list[int] | None, low: int) -> None:
    high = HIGHEST[name]
    if seq is not None and (not seq or sorted(set(seq)) != seq or min(seq) < low or max(seq) > high):
        raise ValueError(f"{name} must be increasing, distinct and {low} <= {name} <= {high} (got {seq})")


def mesh_label(level: int | None, refine: int) -> str:
    """'level k' for a level-based mesh, 'refine m' for a subdivision factor."""
    return f"level {level}" if level is not None else f"refine {refine}"


class Convergence:
    """Rerun one cell case over levels x variants x tolerances; Richardson error vs wall time."""

    requires: ClassVar[tuple[str, ...]] = ("model", "geometry", "solver")
    outputs: ClassVar[tuple[str, ...]] = ()

    class Params(CellContraction.Params):
        """The parameters of scene ``cell``, plus what to vary."""

        levels: list[int] = [0, 1, 2, 3]
        """mesh levels of every variant (each halves every element); at least 3 for an observed order"""
        refine: list[int] | None = None
        """subdivision factors of every variant instead of levels, e.g. [1, 2, 3, 4]: the geometry's
        ``refine`` (h = h0/m), four meshes for the cost of level 2"""
        variants: list[Variant] = [Variant(element="hex8", formulation="mixed"),
                                   Variant(element="hex8", formulation="full"),
                                   Variant(element="hex27")]
        """discretisations to compare"""
        tols: list[float] = [1e-10]
        """Newton tolerances; the extrapolation uses the smallest, the others show its effect"""
        tol_levels: list[int] | None = None
        """levels at which tolerances other than the smallest are run (default: every level);
        level k also selects the subdivision factor refine = 2**k"""
        max_unknowns: int = Field(400_000, ge=1, le=100_000_000)
        """skip a run whose mesh would have more unknowns than this (estimated from the nodes)"""
        max_seconds: float = Field(900.0, gt=0, le=1e7)
        """skip a variant's next level when its predicted wall time (x8 for 3-D cells, x4 for
        through-fiber cells, from the last level) exceeds this"""
        reference: Literal["auto"] | str = "auto"
        """variant label whose extrapolation is the reference; auto: the smallest uncertainty among
        the variants with an observed order (then the others)"""
        target_A: list[Annotated[float, Field(gt=0, lt=1)]] = [1e-3, 1e-4]
        """errors in A for which the cheapest run is reported"""
        plot: bool = True

        @field_validator("levels")
        @classmethod
        def _levels(cls, v):
            _check_increasing("levels", v, 0)
            return v

        @field_validator("refine")
        @classmethod
        def _refine(cls, v):
            _check_increasing("refine", v, 1)
            return v

        @field_validator("tols")
        @classmethod
        def _tols(cls, v):
            if not v or any(not 0 < t < 1 for t in v):
                raise ValueError(f"tols needs tolerances 0 < tol < 1 (got {v})")
            return v

        @field_validator("variants")
        @classmethod
        def _variants(cls, v):
            if not v:
                raise ValueError("variants needs at least one entry, e.g. [{element = \"hex27\"}]")
            names = [x.name() for x in v]
            if len(set(names)) != len(names):
                raise ValueError(f"variant names must differ (got {names}); give each a label")
            return v

    @classmethod
    def check(cls, sections) -> list[str]:
        problems = []
        _n, _c, gp = sections["geometry"]
        _n, _c, p = sections["scene"]
        needs = ["level", "element"]
        if p.refine is not None or any(v.refine is not None for v in p.variants):
            needs.append("refine")
        for f in needs:
            if f not in type(gp).model_fields:
                problems.append(f"geometry.kind: scene 'convergence' needs a geometry with a '{f}' "
                                f"parameter (e.g. fiber-cell)")
        _n, _c, sp = sections["solver"]
        for f in ("tol", "formulation", "linear"):
            if f not in type(sp).model_fields:
                problems.append(f"solver.kind: scene 'convergence' needs a solver with a '{f}' "
                                "parameter (e.g. hex-fe)")
        for i, v in enumerate(p.variants):
            if v.linear == "pardiso":
                from gelkit_builtins.fe.pardiso import missing

                why = missing()
                if why:
                    problems.append(f"scene.variants.{i}.linear: linear = \"pardiso\" {why}")
        if p.reference != "auto" and p.reference not in [v.name() for v in p.variants]:
            problems.append(f"scene.reference: {p.reference!r} is not a variant; variants: "
                            + ", ".join(v.name() for v in p.variants))
        return problems or path_problems(sections)

    @classmethod
    def estimate(cls, sections):
        """The largest solve of the study: each variant's finest mesh that stays within
        max_unknowns (finer ones are skipped when the study runs)."""
        from types import SimpleNamespace

        from gelkit.case import cell_estimate

        p, worst = sections["scene"][2], None
        refine_ok = "refine" in type(sections["geometry"][2]).model_fields
        for v in p.variants:
            for level, m in reversed(cls.meshes(SimpleNamespace(params=p), v)):
                upd = {"element": v.element, "level": 0 if level is None else level}
                if refine_ok:
                    upd["refine"] = m if level is None else None
                est = cell_estimate(sections, **upd)
                if est is None or est.unknowns is None or est.unknowns <= p.max_unknowns:
                    break
            if est is not None and (worst is None or est.bytes > worst.bytes):
                worst = est
        return worst

    def __init__(self, params, model, geometry, solver):
        self.params, self.model, self.geometry, self.solver = params, model, geometry, solver

    # ------------------------------------------------------------------ one run
    def meshes(self, variant: Variant) -> list[tuple[int | None, int]]:
        """(level, subdivision factor) of every mesh of a variant, coarse to fine; level None for
        a ``refine`` factor. The variant's own sequence wins, then the scene's refine, then levels."""
        p = self.params
        if variant.refine is not None:
            return [(None, m) for m in variant.refine]
        if variant.levels is not None:
            return [(k, 2 ** k) for k in variant.levels]
        if p.refine is not None:
            return [(None, m) for m in p.refine]
        return [(k, 2 ** k) for k in p.levels]

    def _geometry(self, variant: Variant, level: int | None, refine: int):
        upd = {"element": variant.element, "level": 0 if level is None else level}
        if "refine" in type(self.geometry.params).model_fields:
            upd["refine"] = refine if level is None else None
        return type(self.geometry)(self.geometry.params.model_copy(update=upd))

    def _cell(self, variant: Variant, level: int | None, refine: int, tol: float):
        p = self.params
        geometry = self._geometry(variant, level, refine)
        upd = {"tol": tol, "formulation": variant.formulation}
        if variant.linear is not None:
            upd["linear"] = variant.linear
        solver = type(self.solver)(self.solver.params.model_copy(update=upd))
        # this scene measures the errors itself: no companion solves, no target walk per run
        cell = cell_params(p).model_copy(update={"error_estimate": "none", "target_error": None})
        scene = CellContraction(cell, model=self.model,
                                geometry=geometry, solver=solver)
        return scene, geometry

    def run_one(self, variant: Variant, level: int | None, refine: int, tol: float) -> dict:
        scene, geometry = self._cell(variant, level, refine, tol)
        t0 = time.perf_counter()
        out = scene.run(None)
        wall = time.perf_counter() - t0
        st = scene.result.stats
        tm, it = st["timings"], st["iterations"]
        return {"variant": variant.name(), "element": variant.element,
                "formulation": variant.formulation,
                "linear_solver": st["linear_solver"], "level": level, "refine": refine,
                "tol": tol,
                "n_unknowns": st["mesh"]["n_unknowns"], "n_cells": st["mesh"]["n_cells"],
                "fiber": st["mesh"].get("fiber"), "wall_s": wall, "assembly_s": tm["assembly"],
                "amg_setup_s": tm["amg_setup"], "krylov_s": tm["krylov"],
                "factorisation_s": tm["factorisation_setup"], "linear_solve_s": tm["linear_solve"],
                "steps": out["n_steps"], "newton": it["newton"], "krylov_iterations": it["krylov"],
                **{q: out[q] for q in QUANTITIES}}

    def _estimate_unknowns(self, variant: Variant, level: int | None, refine: int) -> tuple[int, bool]:
        mesh = self._geometry(variant, level, refine).build()
        fiber = len(mesh.point_sets.get("fiber", ())) if hasattr(mesh, "point_sets") else 0
        return 3 * (mesh.n_points - fiber), mesh.info.get("fiber") == "through"

    # ------------------------------------------------------------------ the study
    def run(self, run=None) -> dict:
        p = self.params
        tmin = min(p.tols)
        tol_factors = None if p.tol_levels is None else {2 ** k for k in p.tol_levels}
        plan = []
        for v in p.variants:
            for lv, m in self.meshes(v):
                for tol in sorted(set(v.tols or p.tols) | {tmin}):
                    if tol != tmin and tol_factors is not None and m not in tol_factors:
                        continue
                    plan.append((v, lv, m, tol))
        rows, skipped, last_wall = [], [], {}
        ctx = run.progress(len(plan), "convergence") if run is not None else _NullBar()
        with ctx as bar:
            for v, lv, m, tol in plan:
                name, where = v.name(), mesh_label(lv, m)
                reason = self._skip_reason(v, lv, m, last_wall.get(name))
                if reason:
                    skipped.append({"variant": name, "level": lv, "refine": m, "tol": tol,
                                    "reason": reason})
                    if run is not None:
                        run.log(f"convergence: skip {name} {where} tol {tol:g}: {reason}")
                    bar.advance(1)
                    continue
                if run is not None:
                    run.status(variant=name, level=lv, refine=m, tol=tol)
                row = self.run_one(v, lv, m, tol)
                rows.append(row)
                if run is not None:  # written after every run: an interrupted study keeps its rows
                    run.write_csv("convergence.csv", {k: [r.get(k, "") for r in rows] for k in rows[0]})
                if tol == tmin:
                    last_wall[name] = (m, row["wall_s"])
                bar.advance(1, description=f"{name} {where} tol {tol:g}: A {row['A']:.8f} "
                                            f"({row['wall_s']:.1f} s)")
        return self.report(rows, skipped, run)

    def _skip_reason(self, v: Variant, level: int | None, m: int, last) -> str | None:
        """Why a run is skipped: too many unknowns, or a predicted wall time (the last finished
        run of the variant times (m / m_last)**3, **2 for a through fiber) over max_seconds."""
        p = self.params
        n_est, through = self._estimate_unknowns(v, level, m)
        if n_est > p.max_unknowns:
            return f"~{n_est} unknowns > max_unknowns = {p.max_unknowns}"
        if last is not None and last[0] < m:
            predicted = last[1] * (m / last[0]) ** (2 if through else 3)
            if predicted > p.max_seconds:
                return f"predicted {predicted:.0f} s > max_seconds = {p.max_seconds:g}"
        return None

    # ------------------------------------------------------------------ analysis
    def analyse(self, rows: list[dict]) -> tuple[list[dict], dict[str, float], str | None]:
        """Richardson per variant and quantity (finest tolerance); the common reference values."""
        p = self.params
        tmin = min(p.tols)
        rich = []
        for v in p.variants:
            series = sorted((r for r in rows if r["variant"] == v.name() and r["tol"] == tmin),
                            key=lambda r: r["refine"])
            if not series:
                continue
            h = [1.0 / r["refine"] for r in series]
            for q in QUANTITIES:
                est = richardson([r[q] for r in series], h, nominal=NOMINAL_ORDER[v.element])
                rich.append({"variant": v.name(), "quantity": q,
                             "levels": " ".join("" if r["level"] is None else str(r["level"])
                                                for r in series).strip(),
                             "refine": " ".join(str(r["refine"]) for r in series),
                             "values": " ".join(f"{r[q]:.10f}" for r in series),
                             "observed_orders": " ".join(f"{o:.3f}" for o in est["orders"]),
                             "order": est["order"], "order_observed": est["observed"],
                             "extrapolated": est["value"], "uncertainty": est["uncertainty"],
                             "finest_error_estimate": abs(est["value"] - series[-1][q]), "note": est["note"]})
        ref_name = None
        if p.reference != "auto":
            ref_name = p.reference
        else:
            # an observed order beats a nominal one: a two-level estimate with an assumed order
            # is not evidence (hex27 on a capped cell does not reach its nominal order)
            best = (True, math.inf)
            for v in p.variants:
                u = [(not r["order_observed"] and r["uncertainty"] > 0, r["uncertainty"]) for r in rich
                     if r["variant"] == v.name() and r["quantity"] == "A"]
                if u and math.isfinite(u[0][1]) and u[0] < best:
                    best, ref_name = u[0], v.name()
        ref = {r["quantity"]: r["extrapolated"] for r in rich if r["variant"] == ref_name}
        return rich, ref, ref_name

    def report(self, rows, skipped, run) -> dict:
        p = self.params
        rich, ref, ref_name = self.analyse(rows)
        for r in rows:
            for q in QUANTITIES:
                r[f"err_{q}"] = abs(r[q] - ref[q]) if q in ref else math.nan
        cheapest = {}
        for target in p.target_A:
            ok = [r for r in rows if r["err_A"] <= target]
            if ok:
                c = min(ok, key=lambda r: r["wall_s"])
                cheapest[f"{target:g}"] = {k: c[k] for k in ("variant", "level", "refine", "tol", "n_unknowns",
                                                             "wall_s", "err_A", "assembly_s",
                                                             "amg_setup_s", "krylov_s",
                                                             "factorisation_s", "linear_solve_s")}
            else:
                cheapest[f"{target:g}"] = None
        if run is not None:
            if rows:
                keys = list(rows[0])
                run.write_csv("convergence.csv", {k: [r[k] for r in rows] for k in keys})
            if rich:
                run.write_csv("richardson.csv", {k: [r[k] for r in rich] for k in rich[0]})
            if skipped:
                run.write_csv("skipped.csv", {k: [s[k] for s in skipped] for k in skipped[0]})
            run.record("convergence", {"reference_variant": ref_name, "reference": ref,
                                       "cheapest": cheapest, "skipped": skipped})
            if p.plot and rows:
                run.save_figure(plot_error_vs_time(rows, ref_name, self._title()), "convergence.png")
        head = {"reference": f"{ref_name}: " + ", ".join(f"{q} = {ref[q]:.9f}" for q in QUANTITIES if q in ref)}
        for r in rich:
            if r["quantity"] == "A":
                head[f"{r['variant']} A"] = (f"order {r['order']:.2f}{'' if r['order_observed'] else ' (nominal)'}, "
                                             f"finest error {r['finest_error_estimate']:.2e}")
        for t, c in cheapest.items():
            head[f"cheapest |dA| <= {t}"] = ("none" if c is None else
                                          f"{c['variant']} {mesh_label(c['level'], c['refine'])} tol {c['tol']:g}: "
                                          f"{c['wall_s']:.1f} s, |dA| = {c['err_A']:.1e}")
        return {"rows": rows, "richardson": rich, "reference_variant": ref_name, "reference": ref,
                "cheapest": cheapest, "skipped": skipped, "headline": head}

    def _title(self) -> str:
        g = self.geometry.params
        try:
            D, L, d, l = g.lengths()
            return f"d = {d:g} nm, l = {l:g} nm, D = {D:g} nm, L = {L:g} nm"
        except Exception:  # noqa: BLE001 - a title only: the geometry's own parameters then
            shown = [(k, getattr(g, k, None)) for k in ("packing", "d", "D", "D_over_d",
                                                         "fiber_fraction", "l", "L", "file")]
            return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                             for k, v in shown if v is not None) or "the case's geometry"


class _NullBar:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def advance(self, *a, **k):
        pass
