"""Scene ``fiber-contrast``: how stiff must an elastic fiber be to give the rigid fiber's anisotropy?

The cell of scene ``cell`` (paper section 4) is solved with the paper's rigid fiber and with an
elastic fiber at every stiffness contrast c = mu_f / mu_gel of ``contrasts`` (mu_gel =
(Nv/V_m) phi_i^(1/3), the gel's small-strain shear modulus in the reference state); the fiber's
material is ``material`` (a solid-material plugin, default the compressible neo-Hookean solid)
and the geometry's other parameters are kept. For each of ``fractions`` a bounded search in
log c then finds the contrast at which A reaches that fraction of its rigid value (A rises
monotonically with c; the search starts from the grid contrasts that bracket the crossing).

Every solve carries the per-run error estimate of scene ``cell`` (companion solves on other
members of the mesh family, Richardson with the formulation's order:
:mod:`gelkit_builtins.scenes.estimate`), and every threshold contrast the error that follows
from it. The errors of one mesh family are correlated, so the threshold's error propagates the
*signed* estimates: c* solves A(c) = f A_rigid; moving A(c*) and A_rigid to their Richardson
limits moves ln c* by (dA(c*) - f dA_rigid) / (dA/d ln c) to first order (dQ = Q_run - Q_exact,
dA/d ln c the secant of the nearest solves on either side of c*), and the search resolves c only
to ``search_rtol`` (relative), which is added.

Writes ``contrast.csv`` (one row per solve: rigid, grid and search points, with ``err_*``, the
estimate's method and its seconds beside the run's), ``thresholds.csv`` (fraction, contrast, A
and their errors) and ``contrast.png`` (alpha_perp, alpha_par and A against c on a log axis
with error bars, the rigid values as lines with their error band, the thresholds marked). In a
sweep over ``geometry.l_over_d`` the figure is the Fig. 7 study at each contrast beside the rigid
curve (:func:`plot_sweep`).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from gelkit.schema import Range
from gelkit_builtins.scenes.cell import CellContraction, cell_params

QUANTITIES = ("alpha_perp", "alpha_par", "A")


def plus_minus(err: float, fmt: str) -> str:
    """" +- err" for the headline, or why there is none."""
    return f" +- {err:{fmt}}" if math.isfinite(err) else " (error not estimated)"


def contrast_key(c: float) -> str:
    """Summary key of A at one grid contrast, e.g. ``A_c1000``."""
    return f"A_c{c:g}"


class FiberContrast:
    """alpha_perp, alpha_par and A against the fiber's stiffness contrast, beside the rigid fiber."""

    requires: ClassVar[tuple[str, ...]] = ("model", "geometry", "solver")
    plot_sweep = staticmethod(lambda rows, keys, refined: plot_sweep(rows, keys, refined))

    class Params(CellContraction.Params):
        """The parameters of scene ``cell``, plus the contrasts to solve and to search for."""

        contrasts: list[float] | Range = Range(start=1.0, stop=1e6, num=7, log=True)
        """stiffness contrasts c = mu_f / mu_gel of the grid: a list or a (log) range"""
        material: dict = {"kind": "neo-hookean"}
        """the fiber's solid material without its contrast, e.g. {kind = "neo-hookean", nu = 0.3}"""
        fractions: list[float] = [0.95, 0.99]
        """for each f, the contrast at which A = f A_rigid is searched (each 0 < f < 1)"""
        search_rtol: float = Field(0.01, gt=0, lt=1)
        """relative tolerance of a searched contrast"""
        plot: bool = True

        @field_validator("contrasts")
        @classmethod
        def _contrasts(cls, v):
            values = v.values() if isinstance(v, Range) else np.asarray(v, dtype=float)
            if len(values) == 0 or np.any(values <= 0):
                raise ValueError(f"contrasts must be positive (got {np.asarray(values).tolist()})")
            return v

        @field_validator("material")
        @classmethod
        def _material(cls, v):
            from gelkit.case import plugin_table

            if "contrast" in v:
                raise ValueError("leave contrast out of material: the scene sets it from contrasts")
            spec = plugin_table("material", {**v, "contrast": 1.0})
            spec.pop("contrast")
            return spec

        @field_validator("fractions")
        @classmethod
        def _fractions(cls, v):
            if any(not 0 < f < 1 for f in v):
                raise ValueError(f"fractions must lie in (0, 1) (got {v})")
            return sorted(v)

    @classmethod
    def check(cls, sections) -> list[str]:
        _n, _c, gp = sections["geometry"]
        if "fiber" not in type(gp).model_fields:
            return ["geometry.kind: scene 'fiber-contrast' needs a geometry with a 'fiber' "
                    "parameter (e.g. fiber-cell)"]
        return []

    def __init__(self, params: "FiberContrast.Params", model, geometry, solver):
        self.params, self.model, self.geometry, self.solver = params, model, geometry, solver
        self.rows: list[dict] = []
        self._cache: dict = {}
        self._signed: dict = {}  # contrast -> signed error estimates (Q_run - Q_exact) of that solve

    def grid(self) -> np.ndarray:
        c = self.params.contrasts
        return np.sort(c.values() if isinstance(c, Range) else np.asarray(c, dtype=float))

    def geometry_with(self, fiber):
        """The case's geometry with another fiber ("rigid" or a material table)."""
        cls = type(self.geometry)
        return cls(cls.Params(**{**self.geometry.params.model_dump(), "fiber": fiber}))

    def solve(self, c: float | None, kind: str, run=None) -> dict:
        """One cell solve at contrast c (None: rigid); its row (cached by c)."""
        if c in self._cache:
            return self._cache[c]
        fiber = "rigid" if c is None else {**self.params.material, "contrast": float(c)}
        cell = CellContraction(cell_params(self.params), self.model, self.geometry_with(fiber), self.solver)
        out = cell.run(None)
        stats = cell.result.stats["iterations"]
        row = {"kind": kind, "contrast": math.inf if c is None else float(c),
               **{q: out[q] for q in QUANTITIES}, **{f"err_{q}": out[f"err_{q}"] for q in QUANTITIES},
               "error_method": out["error_method"], "error_order": out["error_order"],
               "error_note": out["error_note"], "run_s": out["run_s"], "estimate_s": out["estimate_s"],
               "newton_iterations": stats["newton"],
               "krylov_iterations": stats["krylov"], "n_unknowns": out["n_unknowns"]}
        self._signed[c] = dict(cell.estimate.signed)
        self._cache[c] = row
        self.rows.append(row)
        if run is not None:
            rigid = self._cache.get(None)
            run.write_csv("contrast.csv", {k: [r.get(k, "") for r in self.rows] for k in row} |
                          {"A_over_rigid": [r["A"] / rigid["A"] if rigid else "" for r in self.rows],
                           "err_A_over_rigid": [self.ratio_error(r) if rigid else "" for r in self.rows]})
            run.status(contrast=row["contrast"], A=row["A"])
        return row

    def ratio_error(self, row: dict) -> float:
        """Error of A / A_rigid of a row from the signed estimates (correlated on one mesh family):
        |dA - (A / A_rigid) dA_rigid| / A_rigid."""
        c = None if row["kind"] == "rigid" else row["contrast"]
        rigid = self._cache[None]
        dA, dA_rig = self._signed[c].get("A", math.nan), self._signed[None].get("A", math.nan)
        return abs(dA - row["A"] / rigid["A"] * dA_rig) / rigid["A"]

    def search(self, f: float, run=None) -> dict:
        """The contrast where A = f A_rigid: bisection in log c inside the bracketing grid cell."""
        from scipy.optimize import brentq

        target = f * self._cache[None]["A"]
        grid = self.grid()
        A = np.array([self._cache[c]["A"] for c in grid])
        above = np.flatnonzero(A >= target)
        if len(above) == 0 or above[0] == 0:
            where = "above the largest" if len(above) == 0 else "at or below the smallest"
            return {"fraction": f, "contrast": math.nan, "A": math.nan, "err_contrast": math.nan,
                    "err_contrast_mesh": math.nan, "err_A": math.nan, "evaluations": 0,
                    "note": f"A = {f:g} A_rigid lies {where} grid contrast; widen contrasts"}
        lo, hi = math.log(grid[above[0] - 1]), math.log(grid[above[0]])
        n0 = len(self.rows)
        g = lambda x: self.solve(float(math.exp(x)), f"search {f:g}", run)["A"] - target  # noqa: E731
        x = brentq(g, lo, hi, xtol=math.log1p(self.params.search_rtol), rtol=1e-12)
        c = float(math.exp(x))
        row = self.solve(c, f"search {f:g}", run)
        mesh = self.threshold_error(c, f)
        return {"fraction": f, "contrast": c, "A": row["A"],
                "err_contrast": mesh + c * self.params.search_rtol, "err_contrast_mesh": mesh,
                "err_A": row["err_A"], "evaluations": len(self.rows) - n0, "note": ""}

    def threshold_error(self, c: float, f: float) -> float:
        """Discretisation error of the threshold contrast c (where A = f A_rigid) from the signed
        error estimates of A(c) and A_rigid: |dA(c) - f dA_rigid| / |dA/d ln c| times c, with
        dA/d ln c the secant of the nearest solved contrasts below and above c (nan when either
        estimate is missing)."""
        dA, dA_rig = self._signed[c].get("A", math.nan), self._signed[None].get("A", math.nan)
        solved = sorted(k for k in self._cache if k is not None and k != c)
        below, above = [k for k in solved if k < c], [k for k in solved if k > c]
        if not below or not above:
            return math.nan
        a, b = below[-1], above[0]
        slope = (self._cache[b]["A"] - self._cache[a]["A"]) / math.log(b / a)
        return c * abs(dA - f * dA_rig) / abs(slope) if slope != 0 else math.nan

    def run(self, run=None) -> dict:
        p = self.params
        rigid = self.solve(None, "rigid", run)
        for c in self.grid():
            self.solve(float(c), "grid", run)
        found = [self.search(f, run) for f in p.fractions]
        if run is not None and found:
            run.write_csv("thresholds.csv", {k: [t[k] for t in found] for k in found[0]})
        if run is not None and p.plot:
            run.save_figure(plot_contrast(self.rows, found), "contrast.png")
        out = {f"{q}_rigid": rigid[q] for q in QUANTITIES}
        out.update({f"err_{q}_rigid": rigid[f"err_{q}"] for q in QUANTITIES})
        out.update({contrast_key(c): self._cache[float(c)]["A"] for c in self.grid()})
        out.update({"err_" + contrast_key(c): self._cache[float(c)]["err_A"] for c in self.grid()})
        for t in found:
            key = f"contrast_{round(100 * t['fraction'], 6):g}pct"
            out[key], out["err_" + key] = t["contrast"], t["err_contrast"]
        cost = self.estimate_cost()
        out.update(error_method=cost["method"], run_s=cost["run_seconds"], estimate_s=cost["estimate_seconds"])
        out["headline"] = {"A rigid": f"{rigid['A']:.8f}" + plus_minus(rigid["err_A"], ".1e"),
                           **{f"A = {t['fraction']:g} A_rigid at c": f"{t['contrast']:.4g}" + plus_minus(t["err_contrast"], ".2g")
                              for t in found},
                           "error estimate": cost["text"]}
        if run is not None and hasattr(run, "record"):
            run.record("fiber_contrast", {"rows": self.rows, "thresholds": found, "error_estimate": {
                k: v for k, v in cost.items() if k != "text"}})
        self.thresholds = found
        return out

    def estimate_cost(self) -> dict:
        """How the errors were estimated and what that cost beside the runs (wall seconds)."""
        methods = list(dict.fromkeys(r["error_method"] for r in self.rows))
        notes = list(dict.fromkeys(r["error_note"] for r in self.rows if r["error_note"]))
        run_s = float(sum(r["run_s"] for r in self.rows))
        est_s = float(sum(r["estimate_s"] for r in self.rows))
        method = "; ".join(methods) + " (every solve)"
        share = f" = {est_s / run_s:.0%} of the runs" if run_s > 0 else ""
        text = (f"{method}; thresholds from the signed estimates of A(c) and A_rigid; +{est_s:.2f} s"
                f"{share} over {len(self.rows)} solves" + (f"; {'; '.join(notes)}" if notes else ""))
        return {"method": method, "threshold_method": "signed estimates of A(c*) and A_rigid over the "
                "secant dA/d ln c, plus search_rtol", "run_seconds": run_s, "estimate_seconds": est_s,
                "solves": len(self.rows), "notes": notes, "text": text}


def plot_contrast(rows: list[dict], thresholds: list[dict]):
    """alpha_perp, alpha_par and A against c (log axis), rigid values as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rigid = next(r for r in rows if r["kind"] == "rigid")
    pts = sorted((r for r in rows if r["kind"] != "rigid"), key=lambda r: r["contrast"])
    c = np.array([r["contrast"] for r in pts])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    fig.subplots_adjust(wspace=0.3)
    labels = {"alpha_perp": "alpha_perp", "alpha_par": "alpha_par", "A": "A"}
    for ax, q in zip(axes, QUANTITIES):
        err = np.array([r.get(f"err_{q}", np.nan) for r in pts], dtype=float)
        ax.errorbar(c, [r[q] for r in pts], yerr=np.where(np.isfinite(err), err, 0.0), fmt="o-", ms=3,
                    capsize=2, label="elastic fiber (error bars: estimate)")
        ax.set_xscale("log")
        ax.axhline(rigid[q], color="k", ls="--", lw=1, label="rigid fiber")
        e_rig = rigid.get(f"err_{q}", np.nan)
        if np.isfinite(e_rig) and e_rig > 0:
            ax.axhspan(rigid[q] - e_rig, rigid[q] + e_rig, color="k", alpha=0.12, lw=0)
        ax.set_xlabel("stiffness contrast c = mu_f / mu_gel")
        ax.set_ylabel(labels[q])
    for t in thresholds:
        if math.isfinite(t["contrast"]):
            axes[2].plot(t["contrast"], t["A"], "r*", ms=9)
            axes[2].annotate(f"{100 * t['fraction']:g}%: c = {t['contrast']:.3g}", (t["contrast"], t["A"]),
                             textcoords="offset points", xytext=(6, -12), fontsize=8)
    axes[0].legend(fontsize=8)
    return fig


def plot_sweep(rows: list[dict], keys: list[str], refined: list[dict]):
    """A sweep of this scene over ``geometry.l_over_d`` (Fig. 7 at finite contrasts): A against
    l/d, one line per contrast, the rigid fiber's curve in black; else the generic sweep plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = sorted((r for r in rows if r.get("status") == "ok"), key=lambda r: r.get("geometry.l_over_d", 0))
    if "geometry.l_over_d" not in keys or not good:
        from gelkit.runner import sweep_plot

        return sweep_plot(rows, keys, refined)
    x = [r["geometry.l_over_d"] for r in good]
    fig, ax = plt.subplots(figsize=(5.5, 4), constrained_layout=True)

    def err(key):
        e = np.array([r.get("err_" + key, np.nan) for r in good], dtype=float)
        return np.where(np.isfinite(e), e, 0.0)

    ax.errorbar(x, [r["A_rigid"] for r in good], yerr=err("A_rigid"), fmt="k-o", ms=3, capsize=2,
                label="rigid fiber")
    cols = sorted((k for k in good[0] if k.startswith("A_c")), key=lambda k: float(k[3:]))
    for k in cols:
        ax.errorbar(x, [r[k] for r in good], yerr=err(k), fmt="o--", ms=3, capsize=2, label=f"c = {float(k[3:]):g}")
    ax.set_xlabel("l/d")
    ax.set_ylabel("A")
    ax.legend(fontsize=8)
    return fig
