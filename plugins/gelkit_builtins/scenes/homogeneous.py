"""Scene ``homogeneous-gel``: the FE solver on a gel without fiber against Eq. 5, 6, 7 (Fig. S3).

A box of gel with no fiber (the periodic eighth of :func:`gelkit_builtins.fe.box.box_mesh`) is
contracted from chi_i (the free gel at phi_i, Eq. 5) to chi_f (the free gel at phi_i/alpha0^3)
by the ``[solver]`` section's FE solver, once free (alpha_par free) and once for each
longitudinal stretch ``lam_par`` held fixed (relative to the free reference gel at phi_i;
lam_par = 1 + eps_par). Every accepted load step gives one FE point (chi, phi) and the mean
sigma_zz; the paper's check (Fig. S3) is that the points lie on Eq. 5 (free) and Eq. 6
(constrained, lam_molten = phi_i^(-1/3) lam_par) and that sigma_zz is Eq. 7.

Writes ``homogeneous.csv`` (one row per step: path, chi, phi, sigma_zz, the closed forms and
the differences) and ``homogeneous.png`` ((a) chi ~ phi over Eq. 5 and 6, (b) sigma_3 over Eq. 7).
Constant chi only (Eq. 5-7 are its closed forms).
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field

from gelkit.interfaces import mixing_trait
from gelkit.schema import StrictModel


class HomogeneousGel:
    """Free and constrained homogeneous gel by FE, against the closed forms Eq. 5, 6 and 7."""

    requires: ClassVar[tuple[str, ...]] = ("model", "solver")
    outputs: ClassVar[tuple[str, ...]] = ("points", "max_abs_d_chi", "max_abs_d_sigma_over_nv_vm")

    class Params(StrictModel):
        phi_i: float = Field(0.125, gt=0, lt=1)
        """polymer fraction of the free reference gel at chi_i"""
        alpha0: float = Field(0.8, gt=0, lt=1)
        """chi_f is the free gel's chi at phi_i / alpha0^3 (Eq. 9)"""
        nv_vm: float = Field(1e-4, gt=0, le=100)
        """network parameter Nv/V_m"""
        lam_par: list[Annotated[float, Field(ge=0.5, le=2.0)]] = [1.0, 1.25]
        """longitudinal stretches held fixed (relative to the reference gel), one constrained path each"""
        element: Literal["hex8", "hex27"] = "hex8"
        cells: int = Field(2, ge=1, le=8)
        """elements per direction of the box's eighth"""
        size: float = Field(15.0, gt=0, le=1e6)
        """half edge of the box (nm); the answer does not depend on it"""
        plot: bool = True

    @classmethod
    def check(cls, sections) -> list[str]:
        _n, model_cls, _p = sections["model"]
        if not mixing_trait(model_cls, "chi_bar_is_stimulus"):
            return ["model.kind: scene 'homogeneous-gel' compares with the constant-chi closed forms "
                    "Eq. 5-7; use kind = \"constant-chi\""]
        return []

    def __init__(self, params, model, solver):
        self.params, self.model, self.solver = params, model, solver

    def _path(self, lam_par):
        from gelkit.interfaces import CellProblem
        from gelkit_builtins.fe.box import box_mesh
        from gelkit_builtins.theory.flory_rehner import chi_free

        p = self.params
        chi = tuple(float(c) for c in chi_free(np.array([p.phi_i, p.phi_i / p.alpha0 ** 3]), p.nv_vm))
        n = p.cells
        mesh = box_mesh((n, n, n), size=(p.size,) * 3, element=p.element, part="eighth")
        problem = CellProblem(mesh, self.model, p.nv_vm, p.phi_i, chi, lam_par=lam_par,
                              options={"name": "homogeneous", "vtu": False})
        solver = type(self.solver)(self.solver.params)
        seen = []
        solver.add_hook("after_step", lambda rec, u, st: seen.append(
            (rec, st["assembler"].cell_fields(u, rec["stimulus"]))))
        solver.solve(problem)
        rows = []
        for rec, f in seen:
            phi, sig = f["polymer_fraction"], f["cauchy_stress"]
            rows.append({"chi": rec["stimulus"], "phi": float(phi.mean()),
                         "phi_spread": float(phi.max() - phi.min()),
                         "sigma_zz": float(sig[:, 2, 2].mean()),
                         "sigma_xx_max": float(np.abs(sig[:, 0, 0]).max()),
                         "alpha_perp": rec["alpha_perp"], "alpha_par": rec["alpha_par"]})
        return rows

    def run(self, run=None) -> dict:
        from gelkit_builtins.theory.flory_rehner import chi_constrained, chi_free, sigma3

        p = self.params
        table = []
        for lam in [None, *p.lam_par]:
            name = "free" if lam is None else f"lam_par={lam:g}"
            if run is not None:
                run.status(path=name)
            for k, r in enumerate(self._path(lam)):
                if lam is None:
                    chi_eq, sig_eq = float(chi_free(r["phi"], p.nv_vm)), 0.0
                else:
                    lm = p.phi_i ** (-1 / 3) * lam
                    chi_eq = float(chi_constrained(r["phi"], p.nv_vm, lm))
                    sig_eq = float(sigma3(r["phi"], p.nv_vm, lm))
                table.append({"path": name, "lam_par": np.nan if lam is None else lam, "step": k, **r,
                              "chi_eq": chi_eq, "sigma_eq": sig_eq, "d_chi": r["chi"] - chi_eq,
                              "d_sigma_over_nv_vm": (r["sigma_zz"] - sig_eq) / p.nv_vm})
        max_dchi = max(abs(t["d_chi"]) for t in table)
        max_dsig = max(abs(t["d_sigma_over_nv_vm"]) for t in table)
        if run is not None:
            run.write_csv("homogeneous.csv", {k: [t[k] for t in table] for k in table[0]})
            if p.plot:
                run.save_figure(self.figure(table), "homogeneous.png")
        return {"points": len(table), "max_abs_d_chi": max_dchi, "max_abs_d_sigma_over_nv_vm": max_dsig,
                "table": table,
                "headline": {"FE points": str(len(table)),
                             "max |chi_FE - chi(Eq. 5/6)|": f"{max_dchi:.2e}",
                             "max |sigma_zz - Eq. 7| / (Nv/Vm)": f"{max_dsig:.2e}"}}

    def figure(self, table):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from gelkit_builtins.theory.flory_rehner import chi_constrained, chi_free, chi_mixing, sigma3

        p = self.params
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
        # panel (a) shows chi minus its mixing part over Nv/Vm: the elastic part that tells the
        # free and held gels apart (at Nv/Vm = 1e-4 the chi curves themselves lie on top of each other)
        el = lambda phi, chi: (np.asarray(chi) - chi_mixing(np.asarray(phi))) / p.nv_vm  # noqa: E731
        phi_all = [t["phi"] for t in table]
        grid = np.linspace(0.9 * min(phi_all), 1.05 * max(phi_all), 300)
        a.plot(grid, el(grid, chi_free(grid, p.nv_vm)), "k-", lw=1, label="Eq. 5 (free)")
        fe = [t for t in table if t["path"] == "free"]
        a.plot([t["phi"] for t in fe], el([t["phi"] for t in fe], [t["chi"] for t in fe]), "ko", mfc="none", label="FE, free")
        for i, lam in enumerate(p.lam_par):
            lm = p.phi_i ** (-1 / 3) * lam
            c = f"C{i}"
            fe = [t for t in table if t["lam_par"] == lam]
            a.plot(grid, el(grid, chi_constrained(grid, p.nv_vm, lm)), "-", color=c, lw=1,
                   label=f"Eq. 6, lam_par = {lam:g}")
            a.plot([t["phi"] for t in fe], el([t["phi"] for t in fe], [t["chi"] for t in fe]), "s", color=c, mfc="none",
                   label=f"FE, lam_par = {lam:g}")
            b.plot(grid, sigma3(grid, p.nv_vm, lm), "-", color=c, lw=1, label=f"Eq. 7, lam_par = {lam:g}")
            b.plot([t["phi"] for t in fe], [t["sigma_zz"] for t in fe], "s", color=c, mfc="none",
                   label=f"FE sigma_zz, lam_par = {lam:g}")
        a.set_xlabel(r"$\phi$")
        a.set_ylabel(r"$(\chi - \chi_{mix}(\phi))\,/\,(N\nu/V_m)$")
        a.set_title(r"(a) $\chi \sim \phi$, elastic part ($\chi_{mix} = -\ln(1-\phi)/\phi^2 - 1/\phi$)",
                    fontsize=9, loc="left")
        b.set_xlabel(r"$\phi$")
        b.set_ylabel(r"$\sigma_3$ (kT/v)")
        b.set_title("(b) uniaxial stress of the constrained gel", fontsize=9, loc="left")
        for ax in (a, b):
            ax.legend(fontsize=6)
            ax.grid(True, alpha=0.3)
        return fig
