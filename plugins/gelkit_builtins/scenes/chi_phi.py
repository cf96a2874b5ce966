"""Scene ``chi-phi``: equilibrium chi ~ phi of free and uniaxially constrained gels (Fig. 1b).

The free curve is Eq. 5; each constrained curve (Eq. 6) holds lam_par = phi_c^(-1/3) fixed and
meets the free curve at phi = phi_c, where its longitudinal stress (Eq. 7) vanishes.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from gelkit.interfaces import mixing_trait
from gelkit.schema import FractionRange, Fractions, StrictModel
from gelkit_builtins.theory import flory_rehner as fr


class ChiPhiCurves:
    """chi ~ phi of free (Eq. 5) and constrained (Eq. 6) gels, with sigma_3 (Eq. 7)."""

    requires: ClassVar[tuple[str, ...]] = ("model",)

    class Params(StrictModel):
        nv_vm: float = Field(1e-3, gt=0, le=1e3)
        """network parameter Nv/V_m"""
        phi_c: Fractions = [0.125]
        """volume fractions where each constrained curve meets the free one, lam_par = phi_c^(-1/3)"""
        phi: FractionRange = FractionRange(start=0.02, stop=0.6, num=400)
        """polymer fractions to evaluate, 0 < phi < 1"""
        plot: bool = True
        """write chi_phi.png"""

    outputs: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def estimate(cls, sections):
        from gelkit.sizes import grid

        p = sections["scene"][2]
        return grid(p.phi.num * (1 + 2 * len(p.phi_c)), 1_000, f"phi.num {p.phi.num} x "
                    f"{1 + 2 * len(p.phi_c)} curves", "lower scene.phi.num or list fewer phi_c")

    @classmethod
    def check(cls, sections) -> list[str]:
        kind, model_cls, _ = sections["model"]
        if not mixing_trait(model_cls, "chi_bar_is_stimulus"):
            return [f"model.kind: scene 'chi-phi' draws chi ~ phi for a constant-chi model, not "
                    f"{kind!r}; for a phi-dependent model use scene 't-phi' (stimulus ~ phi)"]
        return []

    def __init__(self, params: Params, model):
        self.params, self.model = params, model

    def compute(self) -> dict:
        p = self.params
        phi = p.phi.values()
        cols = {"phi": phi, "chi_free": fr.chi_free(phi, p.nv_vm)}
        for pc in p.phi_c:
            lam = pc ** (-1 / 3)
            cols[f"chi_constrained_phi_c={pc:g}"] = fr.chi_constrained(phi, p.nv_vm, lam)
            cols[f"sigma3_phi_c={pc:g}"] = fr.sigma3(phi, p.nv_vm, lam)
        return cols

    def run(self, run) -> dict:
        cols = self.compute()
        run.write_csv("chi_phi.csv", cols)
        if self.params.plot:
            run.save_figure(self.plot(cols), "chi_phi.png")
        p = self.params
        chi_c = {f"{pc:g}": float(fr.chi_free(pc, p.nv_vm)) for pc in p.phi_c}
        return {"chi_at_phi_c": chi_c,
                "headline": {f"chi at phi_c={k}": f"{v:.10f}" for k, v in chi_c.items()}}

    def plot(self, cols: dict):
        """chi ~ phi; the elastic part (chi - chi_mix)/(Nv/V_m), where the curves separate
        visibly; and sigma_3 of Eq. 7, zero at phi_c."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = self.params.nv_vm
        fig, (ax, ax1, ax2) = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
        phi = cols["phi"]
        mix = fr.chi_mixing(phi)
        for a, y in ((ax, cols["chi_free"]), (ax1, (cols["chi_free"] - mix) / n)):
            a.plot(phi, y, "k-", lw=2, label="free (Eq. 5)")
        ax2.axhline(0, color="k", lw=0.8)
        for k, pc in enumerate(self.params.phi_c):
            c, key = f"C{k}", f"chi_constrained_phi_c={pc:g}"
            ax.plot(phi, cols[key], color=c, label=rf"held at $\phi_c$ = {pc:g} (Eq. 6)")
            ax1.plot(phi, (cols[key] - mix) / n, color=c)
            ax1.plot([pc], [(fr.chi_free(pc, n) - fr.chi_mixing(pc)) / n], "o", color=c)
            ax2.plot(phi, cols[f"sigma3_phi_c={pc:g}"], color=c)
            ax2.plot([pc], [0.0], "o", color=c)
        ax.set_ylabel(r"$\chi$")
        ax1.set_ylabel(r"$(\chi - \chi_{\rm mix}) / (Nv/V_m)$, elastic part")
        lo = min((fr.chi_free(pc, n) - fr.chi_mixing(pc)) / n for pc in self.params.phi_c)
        ax1.set_ylim(2.5 * lo, -0.5 * lo)   # the window around the meeting points
        ax2.set_ylabel(r"$\sigma_3$ (kT/v), Eq. 7")
        for a in (ax, ax1, ax2):
            a.set_xlabel(r"$\phi$")
        ax.set_title(f"Nv/V$_m$ = {n:g}", fontsize=9)
        ax.legend(fontsize=8)
        return fig
