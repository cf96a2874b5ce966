"""Scenes for phi-dependent chi (any model): ``chi-curves`` and ``t-phi`` (paper section 3.3, Fig. S2).

``chi-curves``: chi_eff(phi) and chi_bar(phi) in both forms (osmotic, the default of gelkit, and
the paper's printed Eq. 14) at several stimulus values.

``t-phi``: the stimulus ~ phi relations of the free gel (Eq. 5 with chi_bar) and of gels held at
fixed lam_par (Eq. 6 with chi_bar), every root reported; the contracting branch of the free gel
is marked and its non-monotonic stretches flagged (paper Fig. S2 for PEO, where s is T).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from gelkit import thermo
from gelkit.interfaces import mixing_trait
from gelkit.schema import FractionRange, Fractions, StrictModel
from gelkit_builtins.labels import model_label, stimulus_label, stimulus_unit, stimulus_value
from gelkit_builtins.theory import generic


class ChiCurves:
    """chi_eff and chi_bar (both forms) against phi at several stimulus values."""

    requires: ClassVar[tuple[str, ...]] = ("model",)

    class Params(StrictModel):
        stimulus: list[float] = [280.0, 300.0, 340.0, 370.0, 400.0]
        """stimulus values, one curve each, in the model's stimulus (T in kelvin for PEO, chi itself for constant chi)"""
        phi: FractionRange = FractionRange(start=0.005, stop=0.8, num=300)
        """polymer fractions, 0 < phi < 1"""
        plot: bool = True
        """write chi_curves.png"""

        @field_validator("stimulus")
        @classmethod
        def _s(cls, v):
            if not v:
                raise ValueError("stimulus needs at least one value (e.g. [300, 340, 370])")
            return v

    outputs: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def check(cls, sections) -> list[str]:
        """Every stimulus inside the model's domain (its ``stimulus_bounds``)."""
        p, model_cls = sections["scene"][2], sections["model"][1]
        lo, hi = getattr(model_cls, "stimulus_bounds", (-float("inf"), float("inf")))
        out = [s for s in p.stimulus if not lo <= s <= hi]
        name = getattr(model_cls, "stimulus", "stimulus")
        return [f"scene.stimulus: {name} = {', '.join(f'{s:g}' for s in out)} outside the model's "
                f"range {lo:g} <= {name} <= {hi:g}"] if out else []

    @classmethod
    def estimate(cls, sections):
        from gelkit.sizes import grid

        p = sections["scene"][2]
        return grid(p.phi.num * len(p.stimulus), 1_000, f"phi.num {p.phi.num} x {len(p.stimulus)} "
                    "stimulus values", "lower scene.phi.num or list fewer stimulus values")

    def __init__(self, params: Params, model):
        self.params, self.model = params, model

    def compute(self) -> dict:
        p, m = self.params, self.model
        phi = p.phi.values()
        S, PHI = np.meshgrid(np.asarray(p.stimulus, float), phi, indexing="ij")
        return {"stimulus": S.ravel(), "phi": PHI.ravel(),
                "chi_eff": thermo.chi_eff(m, PHI, S).ravel(),
                "chi_bar_osmotic": thermo.chi_bar(m, PHI, S, "osmotic").ravel(),
                "chi_bar_printed": thermo.chi_bar(m, PHI, S, "printed").ravel()}

    def run(self, run) -> dict:
        cols = self.compute()
        run.write_csv("chi_curves.csv", cols)
        if self.params.plot:
            run.save_figure(self.plot(cols), "chi_curves.png")
        out = {}
        for s in self.params.stimulus:
            k = cols["stimulus"] == s
            j = np.argmin(np.abs(cols["phi"][k] - 0.5))
            out[f"{s:g}"] = {"chi_eff_at_phi_min": float(cols["chi_eff"][k][0]),
                             "chi_bar_at_phi_min": float(cols["chi_bar_osmotic"][k][0]),
                             "max_abs_form_difference": float(np.nanmax(np.abs(
                                 cols["chi_bar_osmotic"][k] - cols["chi_bar_printed"][k]))),
                             "form_difference_near_half": float(
                                 cols["chi_bar_osmotic"][k][j] - cols["chi_bar_printed"][k][j])}
        return {"curves": out, "headline": {
            f"chi_bar(phi={cols['phi'][0]:.3g}) at {self.model.stimulus}={s}": f"{v['chi_bar_at_phi_min']:.6f}"
            for s, v in out.items()}}

    def plot(self, cols):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
        for s in self.params.stimulus:
            k = cols["stimulus"] == s
            (ln,) = axes[0].plot(cols["phi"][k], cols["chi_eff"][k], label=stimulus_value(self.model, s))
            axes[1].plot(cols["phi"][k], cols["chi_bar_osmotic"][k], color=ln.get_color())
            axes[1].plot(cols["phi"][k], cols["chi_bar_printed"][k], color=ln.get_color(), ls=":")
        axes[0].set_ylabel(r"$\chi_{\rm eff}$")
        axes[1].set_ylabel(r"$\bar\chi$ (solid: osmotic; dotted: printed Eq. 14)")
        for ax in axes:
            ax.set_xlabel(r"$\phi$")
        axes[0].legend(fontsize=8)
        fig.suptitle(rf"{model_label(self.model)}: $\chi_{{\rm eff}}$ and $\bar\chi$ against $\phi$", fontsize=9)
        fig.tight_layout()
        return fig


class TPhiCurves:
    """Stimulus ~ phi of the free gel and of gels held at fixed lam_par (paper Fig. S2)."""

    requires: ClassVar[tuple[str, ...]] = ("model",)

    class Params(StrictModel):
        nv_vm: float = Field(0.002, gt=0, le=1e3)
        """network parameter Nv/V_m"""
        phi: FractionRange = FractionRange(start=0.02, stop=0.6, num=200)
        """polymer fractions, 0 < phi < 1"""
        phi_c: Fractions = [0.05, 0.1, 0.2]
        """each held gel has lam_par = phi_c^(-1/3): it meets the free curve at phi = phi_c"""
        plot: bool = True
        """write t_phi.png"""

    outputs: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def estimate(cls, sections):
        from gelkit.sizes import grid

        p = sections["scene"][2]
        # the generic stimulus inversion keeps every root per phi: ~8 kB per phi and curve (PEO)
        return grid(p.phi.num * (1 + len(p.phi_c)), 8_000, f"phi.num {p.phi.num} x "
                    f"{1 + len(p.phi_c)} curves", "lower scene.phi.num or list fewer phi_c")

    def __init__(self, params: Params, model):
        self.params, self.model = params, model

    def compute(self) -> dict:
        p, m = self.params, self.model
        phi = p.phi.values()
        free = generic.free_stimulus(m, p.nv_vm, phi)
        cols = {"phi": phi, "s_free": free["s"], "free_n_roots": free["n_roots"],
                "free_monotonic": free["monotonic"]}
        for k in range(free["roots"].shape[-1]):
            cols[f"s_free_root{k}"] = free["roots"][..., k]
        held = {}
        for pc in p.phi_c:
            lam = pc ** (-1 / 3)
            h = generic.constrained_stimulus(m, p.nv_vm, lam, phi)
            held[pc] = h
            cols[f"s_held_phi_c={pc:g}"] = h["s"]
            for k in range(h["roots"].shape[-1]):
                cols[f"s_held_phi_c={pc:g}_root{k}"] = h["roots"][..., k]
        return cols, free, held

    def run(self, run) -> dict:
        cols, free, held = self.compute()
        run.write_csv("t_phi.csv", cols)
        phi = cols["phi"]
        stretches = _runs(phi, ~free["monotonic"] & np.isfinite(free["s"]))
        if stretches:
            run.log(f"free {self.model.stimulus}(phi) not monotonic on " +
                    ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in stretches))
        if self.params.plot:
            run.save_figure(self.plot(cols, free, held, stretches), "t_phi.png")
        two = phi[free["n_roots"] > 1]
        found = np.isfinite(free["s"])
        where = f"free {self.model.stimulus} at phi={phi[0]:.4g} .. {phi[-1]:.4g}"
        if found.any():
            unit = f" {stimulus_unit(self.model)}" if stimulus_unit(self.model) else ""
            s_range, shown = [float(free["s"][found].min()), float(free["s"][found].max())], (
                f"{free['s'][0]:.6g} .. {free['s'][-1]:.6g}{unit}")
        else:  # e.g. Nv/Vm so large that the free gel would need a stimulus out of bounds
            s_range, shown = [None, None], f"none: {free['reason'][0]} at any phi of the range"
            run.log(f"no free swollen state at phi = {phi[0]:.4g} .. {phi[-1]:.4g} "
                    f"(Nv/Vm = {self.params.nv_vm:g}): {free['reason'][0]}; only the held "
                    "curves are drawn")
        return {"free": {"s_min": s_range[0], "s_max": s_range[1], "n_phi_with_free_state": int(found.sum()),
                         "non_monotonic_stretches": stretches,
                         "phi_with_two_or_more_roots": [float(two.min()), float(two.max())] if two.size else None},
                "headline": {where: shown, "non-monotonic stretches": str(stretches or "none")}}

    def plot(self, cols, free, held, stretches):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        phi = cols["phi"]
        for k in range(free["roots"].shape[-1]):
            ax.plot(phi, free["roots"][..., k], color="0.6", lw=0.8, ls="--",
                    label="free, other roots" if k == 0 else None)
        ax.plot(phi, free["s"], color="C0", lw=2, label="free (contracting branch)")
        for (a, b) in stretches:
            ax.axvspan(a, b, color="r", alpha=0.15)
        for i, (pc, h) in enumerate(held.items()):
            ax.plot(phi, h["s"], color=f"C{i + 1}", label=rf"held, $\phi_c$ = {pc:g}")
        ax.set_xlabel(r"$\phi$")
        ax.set_ylabel(stimulus_label(self.model))
        unit = stimulus_unit(self.model)
        for value, what in mixing_trait(self.model, "stimulus_marks"):
            ax.axhline(value, color="k", lw=0.6, ls=":", label=f"{value:g}{' ' + unit if unit else ''}: {what}")
        ax.set_title(f"{model_label(self.model)}: Nv/V$_m$ = {self.params.nv_vm:g}", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig


def _runs(x, mask):
    """[(x_start, x_end)] of the consecutive True stretches of mask."""
    out, start, prev = [], None, None
    for xi, mi in zip(x, mask):
        if mi and start is None:
            start = xi
        if not mi and start is not None:
            out.append((float(start), float(prev)))
            start = None
        prev = xi
    if start is not None:
        out.append((float(start), float(prev)))
    return out
