"""Paper-style figures of sweeps of the ``cell`` scene (Figs. 5, 6, 7, S4, S6).

:func:`plot_sweep` (the ``plot_sweep`` hook of :mod:`gelkit.runner`) picks the layout from the
swept fields:

* ``geometry.l_over_d`` swept: Fig. 7, A against l/d with alpha_perp and alpha_par in an inset;
* ``geometry.D_over_d`` swept with ``geometry.L_over_l`` (or ``scene.nv_vm``) of more than one
  value, or any point with alpha_par != 1: Fig. 6 / S6, three panels alpha_perp, alpha_par, A
  against D/d, one line per value of the other field (L/l = 1 dashed), the refined extrema
  (``refined.csv``: the maximum of A, the minimum of alpha_perp, ...) as stars on their panels,
  the uniaxially constrained lower limit on the alpha_perp panel;
* ``geometry.D_over_d`` swept, through fibers only: Fig. 5 / S4, alpha_perp against D/d with the
  lower limit alpha_perp = sqrt(phi'_i / phi'_f) (Eq. 6 at the initial and final chi with the
  longitudinal stretch held; phi'_i = phi_i without prestretch) drawn as a line per group.

The lower limit needs phi_i, Nv/V_m and eps_par. They are taken from the swept fields when
swept, else the paper's values (phi_i = 0.125, Nv/V_m = 1e-4, eps_par = 0) are checked against
each row's initial and final stimulus (chi_i = Eq. 5 at phi_i); when they do not match, the
line is left out and the legend says so. Anything else falls back to the generic sweep plot.
"""

from __future__ import annotations

import math

import numpy as np

PAPER = {"phi_i": 0.125, "nv_vm": 1e-4, "eps_par": 0.0, "alpha0": 0.8}
X_D = "geometry.D_over_d"
X_L = "geometry.l_over_d"


def _ok(rows):
    return [r for r in rows if r.get("status") == "ok" and isinstance(r.get("A"), (int, float))]


def _groups(rows, key):
    out: dict = {}
    for r in rows:
        out.setdefault(r.get(key) if key else None, []).append(r)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] is None, kv[0] if kv[0] is not None else 0)))


def _finite(v) -> float | None:
    """v as a finite float, None for a missing, empty or nan entry."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def errorbars(ax, x, grp, q, color, **kw) -> None:
    """Error bars of quantity ``q`` from the rows' estimates ``err_<q>`` (nothing drawn where the
    runs were not estimated)."""
    err = np.array([_finite(r.get(f"err_{q}")) or math.nan for r in grp])
    ok = np.isfinite(err)
    if ok.any():
        ax.errorbar(np.asarray(x, dtype=float)[ok], np.array([r[q] for r in grp])[ok], yerr=err[ok],
                    fmt="none", ecolor=color, elinewidth=0.8, capsize=2, **kw)


def lower_limit(row: dict) -> float | None:
    """Uniaxially constrained lower limit of alpha_perp for a row's parameters (None if unknown).

    The closed form (Eq. 5 with the length held) holds for a model whose chi_bar is the stimulus
    (constant chi): the row says so in ``chi_bar_is_stimulus``, which the ``cell`` scene records
    from its model. Parameters the sweep does not vary are the scene's defaults (the paper's);
    a row whose initial stimulus is not chi_free(phi_i) of those was run with others, and gets
    no line."""
    from gelkit_builtins.theory.flory_rehner import chi_free, phi_constrained_roots

    if row.get("chi_bar_is_stimulus") is not True:
        return None
    phi_i = float(row.get("scene.phi_i", PAPER["phi_i"]))
    nv = float(row.get("scene.nv_vm", PAPER["nv_vm"]))
    eps = float(row.get("scene.eps_par", PAPER["eps_par"]))
    chi_i, chi_f = row.get("stimulus_i"), row.get("stimulus_f")
    if chi_i is None or chi_f is None:
        return None
    if not math.isclose(float(chi_free(phi_i, nv)), float(chi_i), rel_tol=0, abs_tol=1e-9):
        return None  # phi_i or nv_vm set in the case, not swept: not known here
    lam = phi_i ** (-1 / 3) * (1 + eps)
    phi_ci = phi_i if eps == 0 else float(phi_constrained_roots(chi_i, nv, lam)[..., 0])
    phi_cf = float(phi_constrained_roots(chi_f, nv, lam)[..., 0])
    return math.sqrt(phi_ci / phi_cf)


def _label(key, value):
    names = {"geometry.L_over_l": "L/l", "scene.nv_vm": "Nv/Vm", "scene.eps_par": "eps_par",
             "geometry.l_over_d": "l/d", "geometry.D_over_d": "D/d", "scene.alpha0": "alpha0"}
    if key is None:
        return None
    return f"{names.get(key, key)} = {value:g}" if isinstance(value, (int, float)) else f"{key} = {value}"


def plot_sweep(rows: list[dict], keys: list[str], refined: list[dict]):
    """The figure of a ``cell`` sweep, its layout chosen from the swept fields (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    good = _ok(rows)
    if not good:
        return None
    if "geometry.stagger" in keys and "geometry.fiber_fraction" not in keys:   # packed-cell, capped
        from gelkit_builtins.scenes.packing_plots import plot_stagger

        return plot_stagger(good, keys)
    if "geometry.fiber_fraction" in keys and any(abs(r["alpha_par"] - 1.0) > 1e-9 for r in good):
        from gelkit_builtins.scenes.packing_plots import plot_capped_fraction

        return plot_capped_fraction(good, keys, refined)
    if "geometry.fiber_fraction" in keys:       # packed-cell: square against hexagonal
        from gelkit_builtins.scenes.packing_plots import plot_packing

        return plot_packing(good, keys, lower_limit)
    if X_L in keys:
        return _fig7(good, keys)
    if X_D in keys:
        others = [k for k in keys if k != X_D]
        group = others[0] if others else None
        through = all(abs(r["alpha_par"] - 1.0) < 1e-9 for r in good)
        if through and (group is None or group in ("scene.eps_par", "scene.phi_i", "scene.nv_vm")):
            return _fig5(good, group)
        return _fig6(good, group, refined)
    from gelkit.runner import sweep_plot

    return sweep_plot(rows, keys, refined)


def _fig5(rows, group):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.0), constrained_layout=True)
    for i, (g, grp) in enumerate(_groups(rows, group).items()):
        grp = sorted(grp, key=lambda r: r[X_D])
        x = [r[X_D] for r in grp]
        ax.plot(x, [r["alpha_perp"] for r in grp], "o-", color=f"C{i}", ms=4,
                label="FE" + (f", {_label(group, g)}" if group else ""))
        errorbars(ax, x, grp, "alpha_perp", f"C{i}")
        lim = lower_limit(grp[0])
        if lim is not None:
            ax.axhline(lim, color=f"C{i}", ls="--", lw=1,
                       label=f"lower limit {lim:.5f} (uniaxially constrained)")
        else:
            ax.plot([], [], " ", label="lower limit: parameters unknown")
    ax.set_xlabel("D/d")
    ax.set_ylabel(r"$\alpha_\perp$")
    ax.set_title(r"through fiber (L/l = 1): $\alpha_\perp$ against D/d", fontsize=9)
    ax.legend(fontsize=7)
    return fig


def _extremum(f: dict) -> tuple[str, str]:
    """("max", "A") or ("min", "alpha_perp") of a refined.csv row (before [[sweep.refine]] the
    file had no ``extremum`` column and held maxima of A only)."""
    kind, _, q = str(f.get("extremum", "max A")).partition(" ")
    return kind, q


def _fig6(rows, group, refined):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.0), constrained_layout=True)
    groups = _groups(rows, group)
    panels = ("alpha_perp", "alpha_par", "A")
    refined = refined or []
    for i, (g, grp) in enumerate(groups.items()):
        grp = sorted(grp, key=lambda r: r[X_D])
        x = np.array([r[X_D] for r in grp])
        through = all(abs(r["alpha_par"] - 1.0) < 1e-9 for r in grp)
        ls = "--" if through else "-"
        lab = _label(group, g)
        for ax, q in zip(axes, panels):
            ax.plot(x, [r[q] for r in grp], ls, marker="o", ms=3, color=f"C{i}", label=lab)
            errorbars(ax, x, grp, q, f"C{i}")
        for f in refined:
            q = _extremum(f)[1]
            if (f.get(group) if group else None) != g or q not in panels or f.get("on_boundary", False):
                continue
            ax = axes[panels.index(q)]
            ax.plot([f[X_D]], [f[q]], "*", ms=11, color=f"C{i}", mec="k", mew=0.5)
            xe, ye = _finite(f.get(f"err_{X_D}")), _finite(f.get(f"err_{q}"))
            if xe is not None or ye is not None:  # the extremum's own errors (refined.csv)
                ax.errorbar([f[X_D]], [f[q]], xerr=xe, yerr=ye, fmt="none", ecolor="k",
                            elinewidth=0.8, capsize=2)
            if q == "A":  # the alpha_perp minima sit too close together for labels (refined.csv)
                ax.annotate(f"{f[q]:.4f} @ {f[X_D]:.2f}", (f[X_D], f[q]), fontsize=6,
                            xytext=(3, 4), textcoords="offset points")
    lim = lower_limit(rows[0]) if group != "scene.nv_vm" else None
    if lim is not None:
        axes[0].axhline(lim, color="k", ls=":", lw=1, label=f"lower limit {lim:.4f}")
    names = {"alpha_perp": r"$\alpha_\perp$", "alpha_par": r"$\alpha_\parallel$",
             "A": r"$A = \alpha_\parallel/\alpha_\perp$"}
    for ax, q, tag in zip(axes, panels, "bcd"):
        ax.set_xlabel("D/d")
        ax.set_ylabel(names[q])
        ax.set_title(f"({tag})", fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    for kind, q in dict.fromkeys(_extremum(f) for f in refined):
        if q in panels:
            what = "maximum" if kind == "max" else "minimum"
            axes[panels.index(q)].plot([], [], "*", color="0.4", label=f"refined {what}")
            axes[panels.index(q)].legend(fontsize=7)
    return fig


def _fig7(rows, keys):
    import matplotlib.pyplot as plt

    others = [k for k in keys if k != X_L]
    group = others[0] if others else None
    fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
    ins = ax.inset_axes([0.5, 0.2, 0.47, 0.36])     # high enough for its l/d label above the axis
    for i, (g, grp) in enumerate(_groups(rows, group).items()):
        grp = sorted(grp, key=lambda r: r[X_L])
        x = [r[X_L] for r in grp]
        ax.plot(x, [r["A"] for r in grp], "o-", ms=4, color=f"C{i}" if group else "k",
                label=_label(group, g) if group else None)
        errorbars(ax, x, grp, "A", f"C{i}" if group else "k")
        ins.plot(x, [r["alpha_perp"] for r in grp], "o-", ms=2.5, color="tab:green",
                 label=r"$\alpha_\perp$" if i == 0 else None)
        ins.plot(x, [r["alpha_par"] for r in grp], "s-", ms=2.5, color="tab:red",
                 label=r"$\alpha_\parallel$" if i == 0 else None)
    ins.axhline(PAPER["alpha0"], color="0.5", ls=":", lw=0.8)
    ins.set_xlabel("l/d", fontsize=7, labelpad=1)
    ins.set_ylabel(r"$\alpha$", fontsize=7, labelpad=1)
    ins.tick_params(labelsize=6)
    ins.legend(fontsize=6, loc="center right", framealpha=0.8)
    ax.set_xlabel("l/d")
    ax.set_ylabel(r"$A = \alpha_\parallel/\alpha_\perp$")
    ax.set_title("A against the fiber aspect ratio l/d", fontsize=9)
    if group:
        ax.legend(fontsize=7, loc="lower left")
    return fig


def replot(folder: str) -> str:
    """Redraw ``sweep.png`` of a finished ``cell`` sweep from its sweep.csv and refined.csv. The
    new figure is entered in the folder's manifest, so a rerun still replaces it."""
    import csv
    import json
    from pathlib import Path

    import matplotlib.pyplot as plt

    folder = Path(folder)

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return {"True": True, "False": False}.get(v, v)

    rows = [{k: (v if k in ("point", "status", "error") else num(v)) for k, v in r.items()}
            for r in csv.DictReader(open(folder / "sweep.csv"))]
    refined = ([{k: num(v) for k, v in r.items()} for r in csv.DictReader(open(folder / "refined.csv"))]
               if (folder / "refined.csv").exists() else [])
    info = json.loads((folder / "run.json").read_text())
    keys = list(info["case"]["sweep"]["parameters"])
    fig = plot_sweep(rows, keys, refined)
    from gelkit.output import amending, atomic_path

    with amending(folder) as root, atomic_path(root / "sweep.png") as tmp:  # stays gelkit's file
        fig.savefig(tmp, dpi=150, bbox_inches="tight", format="png")
    plt.close(fig)
    return str(folder / "sweep.png")


if __name__ == "__main__":  # python -m gelkit_builtins.scenes.cell_plots RUN_FOLDER ...
    import sys

    for f in sys.argv[1:]:
        print(replot(f))


def plot_error_vs_time(rows: list[dict], ref_name: str | None, title: str = ""):
    """Error of alpha_perp, alpha_par and A against wall time, log-log; one line per variant and
    tolerance, each point labelled with its level (or xm for a subdivision factor m). A quantity
    that is the same on every mesh (alpha_par = 1 of a through fiber) gets no panel; the title
    says so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r["variant"] for r in rows))
    tols = sorted({r["tol"] for r in rows})
    styles = ["-", "--", ":", "-."]
    markers = ["o", "s", "^", "D", "v", "P"]

    def points(q, v, tol):
        sel = sorted((r for r in rows if r["variant"] == v and r["tol"] == tol), key=lambda r: r["refine"])
        return [(r["wall_s"], r[f"err_{q}"], str(r["level"]) if r["level"] is not None else f"x{r['refine']}")
                for r in sel if math.isfinite(r[f"err_{q}"]) and r[f"err_{q}"] > 0]

    all_q = ("alpha_perp", "alpha_par", "A")
    shown = [q for q in all_q if any(points(q, v, t) for v in variants for t in tols)] or list(all_q)
    exact = [q for q in all_q if q not in shown]
    fig, axes = plt.subplots(1, len(shown), figsize=(4.5 * len(shown), 4.0), constrained_layout=True,
                             squeeze=False)
    for ax, q in zip(axes[0], shown):
        for i, v in enumerate(variants):
            for j, tol in enumerate(tols):
                pts = points(q, v, tol)
                if not pts:
                    continue
                x, y, _lv = zip(*pts)
                ax.loglog(x, y, styles[j % 4], marker=markers[i % 6], color=f"C{i}", ms=4,
                          label=f"{v}" + (f", tol {tol:g}" if len(tols) > 1 else ""))
                for xx, yy, ll in pts:
                    ax.annotate(ll, (xx, yy), fontsize=6, xytext=(2, 2), textcoords="offset points")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel(f"|{q} - {q}_ref|")
        ax.set_title(q)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=6)
    note = f"; exact on every mesh: {', '.join(exact)}" if exact else ""
    fig.suptitle(f"error against run time ({title}); reference: Richardson of {ref_name}{note}", fontsize=9)
    return fig
