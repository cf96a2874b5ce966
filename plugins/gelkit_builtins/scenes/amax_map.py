"""Scene ``amax-map``: the A_max map over (phi_i, eps_par) (paper Fig. 2; Fig. 3 with PEO).

For every network parameter Nv/V_m listed, the protocol of paper section 3.2 (see
:mod:`gelkit_builtins.theory.amax`) is evaluated on the grid; the grid goes to one tidy
CSV and each Nv/V_m to a heat map with the eps_par = 0 line and the alpha0^(-3/2) contour.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from gelkit.errors import ComputationError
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
            if min(v.start, v.stop) <= -1 or max(v.start, v.stop) > 1e3:
                raise ValueError(f"eps_par must satisfy -1 < eps_par <= 1000 (got start = {v.start}, "
                                 f"stop = {v.stop})")
            return v

    #: summary keys a sweep can refine (one Nv/V_m per map)
    outputs: ClassVar[tuple[str, ...]] = ("A_max_peak", "phi_i_at_peak", "eps_par_at_peak", "bound",
                                          "max_A_max_eps_le_0", "missing", "flagged")
    #: peak bytes per grid point (tracemalloc, 60 x 60 grid with the CSV): constant chi ~0.4 kB,
    #: the PEO model ~10 kB (its bond-fraction solves)
    BYTES_PER_POINT = {"closed form": 1_000, "generic": 12_000}

    @classmethod
    def estimate(cls, sections):
        from gelkit.sizes import grid

        p, model_cls = sections["scene"][2], sections["model"][1]
        per = cls.BYTES_PER_POINT["closed form" if mixing_trait(model_cls, "chi_bar_is_stimulus")
                                  else "generic"]
        maps = len(p.nv_vm) * (2 if p.compare_constant_chi else 1)
        return grid(maps * p.phi_i.num * p.eps_par.num, per,
                    f"{maps} map(s) x phi_i.num {p.phi_i.num} x eps_par.num {p.eps_par.num}",
                    "lower scene.phi_i.num or scene.eps_par.num, or list fewer nv_vm")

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
        if all(np.isnan(m["A_max"]).all() for m in maps):
            raise ComputationError("amax-map: no point of the map could be computed ("
                                   + "; ".join(_reasons(m) for m in maps)
                                   + "); amax_map.csv gives the reason per point. Choose phi_i, "
                                   "eps_par or alpha0 where the gel can contract")
        if self.params.plot:
            for k, m in enumerate(maps):
                if np.isnan(m["A_max"]).all():
                    continue  # nothing to draw; the summary says why
                fig = plot_map(m, model_label(self.model), ref[k] if ref else None)
                run.save_figure(fig, f"amax_nv_vm_{m['nv_vm'].flat[0]:.0e}.png")
        return summarise(maps, ref)


def _tidy(maps: list[dict]) -> dict:
    keys = ["nv_vm", "phi_i", "eps_par", "s_i", "s_f", "phi_f", "lam_par", "phi_ci", "phi_cf",
            "A_max", "bound", "n_roots_i", "n_roots_f", "reason", "note"]
    return {k: np.concatenate([np.asarray(m[k]).ravel() for m in maps]) for k in keys if k in maps[0]}


def _reasons(m: dict) -> str:
    """'nv_vm = 0.01: 9 of 9 missing, 9 phi_f = ...' (each reason with its count)."""
    reasons, counts = np.unique(m["reason"][m["reason"] != ""], return_counts=True)
    return (f"nv_vm = {float(m['nv_vm'].flat[0]):g}: {int((m['reason'] != '').sum())} of "
            f"{m['reason'].size} missing, " + ", ".join(f"{c} {r!r}" for r, c in zip(reasons, counts)))


def _peak(m: dict) -> dict:
    """The largest A_max of one map and where it is; None values where no point was computed."""
    ok = ~np.isnan(m["A_max"])
    below = (m["eps_par"] <= 0) & ok
    peak = {"nv_vm": float(m["nv_vm"].flat[0]), "A_max_peak": None, "phi_i_at_peak": None,
            "eps_par_at_peak": None, "bound": float(m["bound"].flat[0]),
            "max_A_max_eps_le_0": float(m["A_max"][below].max()) if below.any() else None,
            "missing": int((m["reason"] != "").sum()), "flagged": int((m["note"] != "").sum())}
    if ok.any():
        k = np.unravel_index(np.argmax(np.where(ok, m["A_max"], -np.inf)), ok.shape)
        peak |= {"A_max_peak": float(m["A_max"][k]), "phi_i_at_peak": float(m["phi_i"][k]),
                 "eps_par_at_peak": float(m["eps_par"][k])}
    else:
        peak["no_point_computed"] = _reasons(m)
    return peak


def _headline(p: dict) -> str:
    if p["A_max_peak"] is None:
        return f"no point computed ({p['no_point_computed']})"
    return (f"{p['A_max_peak']:.4f} at phi_i={p['phi_i_at_peak']:.4g}, "
            f"eps_par={p['eps_par_at_peak']:.3g} (bound {p['bound']:.4f})")


def summarise(maps: list[dict], ref: list[dict] | None = None) -> dict:
    peaks = [_peak(m) for m in maps]
    out = {"peaks": peaks,
           "headline": {f"A_max peak (nv_vm={p['nv_vm']:g})": _headline(p) for p in peaks}}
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
