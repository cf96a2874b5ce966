"""Scene ``cell-field``: one ``cell`` run plus a PNG slice of a stress field near the fiber end (Fig. S5).

Runs the ``cell`` scene (same parameters; the VTU/PVD files and NAME.csv are written as usual,
so ParaView shows the whole field) and draws the cell-averaged ``cauchy_stress`` component
``component`` (default zz) of the final state on the symmetry plane y = 0 of the eighth, in the
deformed configuration, zoomed on the fiber end: x from 0 to D'/2, z within ``window`` fiber
diameters of the tip. The fiber outline (cylinder and hemispherical cap) is drawn in white.
Stresses are shown in units of Nv/V_m kT/v (the network modulus scale).

The range of the component over the cells (``sigma_<c>_max_over_nv_vm``, ``..._min_...``)
carries the same per-run estimate as the cell's alpha_perp, alpha_par and A (companion solves on
other members of the mesh family, Richardson extrapolation: :mod:`gelkit_builtins.scenes.estimate`),
with the order of a stress rather than of a cell average: a cell's stress is a displacement
gradient, one order below the interpolation's, so :data:`STRESS_ORDER` is 1 for hex8 (observed
0.9-1.0 for the smallest sigma_zz of a through-fiber cell, refine 2 to 6) and 2 for hex27 (not
measured here). The largest value of a capped cell need not converge (its cell values jump
between refinements), which two meshes cannot detect. The errors are in ``NAME_error.csv`` and
run.json's ``error_estimate`` beside the others.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from gelkit_builtins.scenes.cell import CellContraction, cell_params, path_problems

COMPONENTS = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "xz": (0, 2)}
#: nominal order of the error of a cell-averaged stress extremum, per element (module docstring)
STRESS_ORDER = {"hex8": 1.0, "hex27": 2.0}


def stress_keys(component: str) -> tuple[str, str]:
    """Summary keys of the component's largest and smallest cell value over Nv/V_m."""
    return f"sigma_{component}_max_over_nv_vm", f"sigma_{component}_min_over_nv_vm"


class FieldCell(CellContraction):
    """Scene ``cell``'s solve whose reported quantities include the stress range of one Cauchy
    component over the cells (in Nv/V_m), so that its companion solves estimate that too."""

    def __init__(self, params, model, geometry, solver, component: str = "zz"):
        super().__init__(params, model, geometry, solver)
        self.component = component

    def __repr__(self) -> str:
        return f"FieldCell(component={self.component!r}, geometry={self.geometry!r})"

    def values(self, result) -> dict[str, float]:
        i, j = COMPONENTS[self.component]
        sig = result.fields["cauchy_stress"][:, i, j] / self.params.nv_vm
        hi, lo = stress_keys(self.component)
        return {**super().values(result), hi: float(sig.max()), lo: float(sig.min())}

    def on_geometry(self, geometry) -> FieldCell:
        return FieldCell(self.params, self.model, geometry, type(self.solver)(self.solver.params), self.component)

    def extra_orders(self) -> dict[str, float]:
        element = getattr(getattr(self.geometry, "params", None), "element", "hex8")
        return dict.fromkeys(stress_keys(self.component), STRESS_ORDER.get(element, 1.0))


class CellField:
    """A cell run with a PNG slice of sigma_zz (or another component) at the fiber end."""

    requires: ClassVar[tuple[str, ...]] = ("model", "geometry", "solver")
    outputs: ClassVar[tuple[str, ...]] = CellContraction.outputs + tuple(
        f"{e}sigma_{c}_{m}_over_nv_vm" for c in COMPONENTS for m in ("max", "min") for e in ("", "err_"))

    class Params(CellContraction.Params):
        """The parameters of scene ``cell``, plus the slice."""

        component: Literal["xx", "yy", "zz", "xz"] = "zz"
        """Cauchy stress component of the slice"""
        window: float = Field(3.0, gt=0, le=1e3)
        """half height of the slice window around the fiber tip, in fiber diameters"""

    @classmethod
    def check(cls, sections) -> list[str]:
        return path_problems(sections)

    def __init__(self, params, model, geometry, solver):
        self.params, self.model, self.geometry, self.solver = params, model, geometry, solver

    def run(self, run=None) -> dict:
        p = self.params
        cell = FieldCell(cell_params(p), self.model, self.geometry, self.solver, p.component)
        out = cell.run(run)
        est = cell.estimate
        mesh = self.geometry.build()
        res = cell.result
        i, j = COMPONENTS[p.component]
        sig = res.fields["cauchy_stress"][:, i, j] / p.nv_vm
        x = mesh.points + res.fields["displacement"]
        polys, vals = slice_y0(mesh, x, sig)
        info = mesh.info
        stats = {"max": float(sig.max()), "min": float(sig.min())}
        if len(polys):
            stats.update(slice_max=float(np.max(vals)), slice_min=float(np.min(vals)))
        if run is not None and len(polys):
            run.save_figure(self.figure(polys, vals, info, out), f"{p.name}_sigma_{p.component}.png")
        out = dict(out)
        hi, lo = stress_keys(p.component)
        out.update({hi: stats["max"], lo: stats["min"],
                    "err_" + hi: est.errors.get(hi, math.nan), "err_" + lo: est.errors.get(lo, math.nan)})

        def pm(key):
            e = out["err_" + key]
            return f"{out[key]:.4g}" + (f" +- {e:.1e}" if math.isfinite(e) else " (error not estimated)")

        out["headline"] = dict(out.get("headline", {}),
                               **{f"sigma_{p.component}/(Nv/Vm) range": f"{pm(lo)} .. {pm(hi)}"})
        return out

    def figure(self, polys, vals, info, out):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import PolyCollection

        p = self.params
        d, l, L, D = info.get("d", 10.0), info.get("l", 10.0), info.get("L", 10.0), info.get("D", 10.0)
        ap, apar = out["alpha_perp"], out["alpha_par"]
        zt = l / 2                       # tip (the fiber is rigid: it does not move or deform)
        zlo, zhi = max(0.0, zt - p.window * d), min(L / 2 * apar, zt + p.window * d)
        keep = (polys[..., 1].max(axis=1) >= zlo) & (polys[..., 1].min(axis=1) <= zhi)
        fig, ax = plt.subplots(figsize=(4.6, 5.6), constrained_layout=True)
        v = vals[keep]
        lim = np.abs(v).max() if v.size else 1.0
        pc = PolyCollection(polys[keep], array=v, cmap="RdBu_r", edgecolors="face",
                            linewidths=0.2)
        pc.set_clim(-lim, lim)
        ax.add_collection(pc)
        r = d / 2
        zc = (l - d) / 2 if info.get("fiber") == "capped" else L / 2
        th = np.linspace(0, np.pi / 2, 50)
        fx = np.r_[0, r, r, r * np.cos(th), 0] if info.get("fiber") == "capped" else np.r_[0, r, r, 0]
        fz = np.r_[0, 0, zc, zc + r * np.sin(th), zc + r] if info.get("fiber") == "capped" else np.r_[0, 0, zc, zc]
        ax.fill(fx, fz, color="w", ec="k", lw=0.8)
        ax.set_xlim(0, D / 2 * ap)
        ax.set_ylim(zlo, zhi)
        ax.set_aspect("equal")
        ax.set_xlabel("x (nm, deformed)")
        ax.set_ylabel("z (nm, deformed)")
        fig.colorbar(pc, ax=ax, label=rf"$\sigma_{{{p.component}}}$ / (Nv/V$_m$ kT/v)")
        ax.set_title(f"slice y = 0 near the fiber end\nA = {out['A']:.5f}", fontsize=8)
        return fig


def slice_y0(mesh, x, values, tol: float = 1e-9):
    """Faces of the cells on the plane y = 0 as (n, 4, 2) (x, z) quadrilaterals in deformed
    coordinates ``x`` (corners in counter-clockwise order) and the cells' values (n,)."""
    corners = mesh.cells[:, :8]
    y0 = np.abs(mesh.points[corners, 1]) <= tol * max(1.0, float(np.abs(mesh.points).max()))
    on = np.flatnonzero(y0.sum(axis=1) == 4)
    nodes = corners[on][y0[on]].reshape(-1, 4)          # the four corners of each cell on y = 0
    P = x[nodes][..., [0, 2]]
    d = P - P.mean(axis=1, keepdims=True)
    order = np.argsort(np.arctan2(d[..., 1], d[..., 0]), axis=1)
    return np.take_along_axis(P, order[..., None], axis=1), np.asarray(values)[on]
