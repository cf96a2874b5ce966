"""Scene ``amax-map``: the A_max map over (phi_i, eps_par) (paper Fig. 2; Fig. 3 with PEO).

For every network parameter Nv/V_m listed, the protocol of paper section 3.2 (see
:mod:`gelkit_builtins.theory.amax`) is evaluated on the grid; the grid goes to one tidy
CSV and each Nv/V_m to a heat map with the eps_par = 0 line and the alpha0^(-3/2) contour.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from gelkit.schema import FractionRange, Range, StrictModel
from gelkit.interfaces import mixing_trait
from gelkit_builtins.labels import model_label
from gelkit_builtins.theory.amax import amax_grid


class AmaxMap:
    """A_max map over phi_i and eps_par for several Nv/V_m (paper Fig. 2, Fig. 3)."""

    requires: ClassVar[tuple[str, ...]] = ("model",)

    class Params(StrictModel):
        alpha0: float = Field(0.8, gt=0, le=1)
        """prescribed isotropic contraction ratio of the free gel (Eq. 9)"""
        nv_vm: list[float] = [1e-2, 1e-3, 1e-4]
        """network parameters Nv/V_m, one map each (each > 0)"""
        phi_i: FractionRange = FractionRange(start=0.0025, stop=0.5, num=200)
        """initial polymer fraction of the free gel, 0 < phi_i < 1"""
        eps_par: Range = Range(start=-0.5, stop=1.0, num=200)
        """longitudinal prestrain (Eq. 8), > -1"""
        plot: bool = True
        """write a heat-map PNG per Nv/V_m"""
        compare_constant_chi: bool = False
        """for a phi-dependent model, also compute the constant-chi map on the same grid and
        plot the two side by side (paper Fig. 3)"""

        @field_validator("nv_vm")
        @classmethod
        def _nv_vm(cls, v):
            if not v:
                raise ValueError("nv_vm needs at least one value (e.g. [1e-2, 1e-3, 1e-4])")
            if any(not (0 < x <= 1e3) for x in v):
                raise ValueError(f"every nv_vm must satisfy 0 < nv_vm <= 1e3 (got {v})")
            return v

        @field_validator("eps_par")
        @classmethod
        def _eps(cls, v):
            if min(v.start, v.stop) <= -1:
                raise ValueError(f"eps_par must be > -1 (got start = {v.start}, stop = {v.stop})")
            return v

    def __init__(self, params: Params, model):
        self.params, self.model = params, model

    def compute(self, model=None) -> list[dict]:
        """One result dict of arrays (shape (n_phi, n_eps)) per Nv/V_m."""
        p = self.params
        phi, eps = np.meshgrid(p.phi_i.values(), p.eps_par.values(), indexing="ij")
        return [amax_grid(model or self.model, p.alpha0, n, phi, eps) for n in p.nv_vm]

    def run(self, run) -> dict:
        maps = self.compute()
        ref = None
        if self.params.compare_constant_chi and not mixing_trait(self.model, "chi_bar_is_stimulus"):
            from gelkit_builtins.models.constant_chi import ConstantChi

            ref = self.compute(ConstantChi())
        run.write_csv("amax_map.csv", _tidy(maps))
        if ref is not None:
            run.write_csv("amax_map_constant_chi.csv", _tidy(ref))
        if self.params.plot:
            for k, m in enumerate(maps):
                fig = plot_map(m, model_label(self.model), ref[k] if ref else None)
                run.save_figure(fig, f"amax_nv_vm_{m['nv_vm'].flat[0]:.0e}.png")
        return summarise(maps, ref)


def _tidy(maps: list[dict]) -> dict:
    keys = ["nv_vm", "phi_i", "eps_par", "s_i", "s_f", "phi_f", "lam_par", "phi_ci", "phi_cf",
            "A_max", "bound", "n_roots_i", "n_roots_f", "reason", "note"]
    return {k: np.concatenate([np.asarray(m[k]).ravel() for m in maps]) for k in keys if k in maps[0]}


def _peak(m: dict) -> dict:
    A = np.where(np.isnan(m["A_max"]), -np.inf, m["A_max"])
    k = np.unravel_index(np.argmax(A), A.shape)
    below = m["eps_par"] <= 0
    return {"nv_vm": float(m["nv_vm"].flat[0]), "A_max_peak": float(A[k]),
            "phi_i_at_peak": float(m["phi_i"][k]), "eps_par_at_peak": float(m["eps_par"][k]),
            "bound": float(m["bound"].flat[0]),
            "max_A_max_eps_le_0": float(np.nanmax(np.where(below, m["A_max"], np.nan)))
            if below.any() else None,
            "missing": int((m["reason"] != "").sum()), "flagged": int((m["note"] != "").sum())}


def summarise(maps: list[dict], ref: list[dict] | None = None) -> dict:
    peaks = [_peak(m) for m in maps]
    out = {"peaks": peaks,
           "headline": {f"A_max peak (nv_vm={p['nv_vm']:g})":
                        f"{p['A_max_peak']:.4f} at phi_i={p['phi_i_at_peak']:.4g}, "
                        f"eps_par={p['eps_par_at_peak']:.3g} (bound {p['bound']:.4f})"
                        for p in peaks}}
    if ref is not None:
        out["peaks_constant_chi"] = [_peak(m) for m in ref]
    if len(peaks) == 1:  # scalars at the top level: the columns of a sweep over this scene
        out.update({k: v for k, v in peaks[0].items() if v is not None})
    return out


def plot_map(m: dict, label: str = "model", ref: dict | None = None):
    """Heat map of A_max with the eps_par = 0 line and the alpha0^-3/2 contour; with ``ref``
    (the constant-chi map on the same grid) the two side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(label, m)] + ([("constant chi", ref)] if ref is not None else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.6 * len(panels), 4.2), squeeze=False,
                             layout="constrained")
    for ax, (label, mm) in zip(axes[0], panels):
        phi, eps, A = mm["phi_i"], mm["eps_par"], np.ma.masked_invalid(mm["A_max"])
        pc = ax.pcolormesh(phi, eps, A, shading="auto", cmap="viridis")
        bound = float(mm["bound"].flat[0])
        if np.nanmin(mm["A_max"]) < bound < np.nanmax(mm["A_max"]):
            cs = ax.contour(phi, eps, A.filled(np.nan), levels=[bound], colors="w", linewidths=1.2)
            ax.clabel(cs, fmt={bound: r"$\alpha_0^{-3/2}$"}, fontsize=8)
        ax.axhline(0.0, color="k", ls="--", lw=1)
        ax.set_xlabel(r"$\phi_i$")
        ax.set_ylabel(r"$\varepsilon_\parallel$")
        ax.set_title(f"{label}: Nv/V$_m$ = {float(mm['nv_vm'].flat[0]):g}, "
                     rf"$\alpha_0$ = {float(mm['alpha0'].flat[0]):g}", fontsize=9)
        fig.colorbar(pc, ax=ax, label=r"$A_{\max}$")
    return fig
