"""Scene ``cell``: contraction of the fiber-reinforced unit cell by FE (paper section 4, Figs. 5-7).

The stimulus runs from s_i, where the free gel has phi_i, to s_f, where it has
phi_f = phi_i / alpha0^3 (Eq. 9): chi_free (Eq. 5) for constant chi, the generic free-gel
inversion (:func:`gelkit_builtins.theory.generic.free_stimulus`) for any other model (the PEO
model's stimulus is T). The reference state of the FE model is the free gel at phi_i. An
optional prestrain eps_par (Eq. 8, relative to the free gel at s_i) holds the cell's length
along the fiber at (1 + eps_par) times the free length (Fig. S4).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from gelkit.interfaces import CellProblem, mixing_trait
from gelkit.schema import FileStem, StrictModel
from gelkit_builtins.scenes import cell_plots


def cell_params(params) -> "CellContraction.Params":
    """The ``cell`` part of the parameters of a scene that extends it (cell-field, convergence)."""
    return CellContraction.Params(**{k: getattr(params, k) for k in CellContraction.Params.model_fields})


class CellContraction:
    """Solve the cell from the initial to the final stimulus; report alpha_perp, alpha_par, A."""

    requires: ClassVar[tuple[str, ...]] = ("model", "geometry", "solver")
    plot_sweep = staticmethod(cell_plots.plot_sweep)

    class Params(StrictModel):
        phi_i: float = Field(0.125, gt=0, lt=1)
        """initial polymer fraction (free gel; reference state of the FE model)"""
        alpha0: float = Field(0.8, gt=0, lt=1)
        """isotropic contraction ratio of the free gel, phi_f = phi_i / alpha0^3 (Eq. 9)"""
        nv_vm: float = Field(1e-4, gt=0)
        """network parameter Nv/V_m"""
        eps_par: float | None = Field(None, gt=-1)
        """prestrain along the fiber relative to the free gel at the initial stimulus (Eq. 8);
        None leaves the macroscopic stretch along the fiber free"""
        name: FileStem = "cell"
        """base name of the output files (NAME.csv, NAME.pvd, NAME/NAME_0000.vtu, ...); letters,
        digits, '_', '.', '-' only"""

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
            try:
                from gelkit_builtins.theory.generic import free_stimulus
            except ImportError as e:  # pragma: no cover
                raise NotImplementedError("a model with phi-dependent chi needs "
                                          "gelkit_builtins.theory.generic.free_stimulus") from e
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
                           options={"name": p.name})

    def run(self, run=None) -> dict:
        problem = self.problem()
        result = self.solver.solve(problem, run)
        last = result.steps[-1]
        mesh = result.stats.get("mesh", {})
        out = {"alpha_perp": last["alpha_perp"], "alpha_par": last["alpha_par"], "A": last["A"],
               "mean_phi": last["mean_phi"], "stimulus_i": problem.stimulus_path[0],
               "stimulus_f": problem.stimulus_path[1], "n_steps": len(result.steps) - 1,
               "n_unknowns": mesh.get("n_unknowns"),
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
        from gelkit_builtins.scenes.measured_errors import error_note

        out["A_error_estimate"] = out["headline"]["A error estimate"] = error_note(self.geometry, self.solver)
        if run is not None and hasattr(run, "record"):
            run.record("cell", {k: v for k, v in out.items() if k != "headline"})
        self.result = result
        return out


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
