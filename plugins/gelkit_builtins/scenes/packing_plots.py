"""Figure and table of a ``cell`` sweep over ``geometry.fiber_fraction`` and ``geometry.packing``
(packed-cell, through fibers): alpha_perp against the fiber volume fraction per packing, and the
packing's effect, hexagonal minus square at equal fiber content, with its mesh error.

With ``geometry.refine`` swept over three values h, h/2, h/4 each point's alpha_perp is
extrapolated (Richardson, observed order) and its error estimate is |finest - extrapolated|;
the hexagonal value is the mean of alpha_x and alpha_y (equal in the exact solution, so their
difference is added to its error). A difference is *resolved* where it exceeds the sum of the two
packings' error estimates.
"""

from __future__ import annotations

import math

X = "geometry.fiber_fraction"
PACK = "geometry.packing"
REF = "geometry.refine"


def _alpha(row: dict) -> float:
    return 0.5 * (row["alpha_x"] + row["alpha_y"])


def packing_table(rows: list[dict]) -> list[dict]:
    """One entry per fiber fraction: alpha_perp and its error per packing, their difference."""
    good = [r for r in rows if r.get("status") == "ok" and "alpha_x" in r]
    series: dict = {}
    for r in good:
        series.setdefault((r[X], r.get(PACK, "square")), []).append(r)
    out: dict = {}
    for (frac, packing), grp in sorted(series.items()):
        grp = sorted(grp, key=lambda r: r.get(REF, 1))
        a = [_alpha(r) for r in grp]
        split = abs(grp[-1]["alpha_x"] - grp[-1]["alpha_y"])
        if len(a) >= 3 and a[-1] != a[-2] and a[-2] != a[-3]:
            ratio = grp[-1].get(REF, 1) / grp[-2].get(REF, 1)
            order = math.log(abs(a[-2] - a[-3]) / abs(a[-1] - a[-2])) / math.log(ratio)
            best = a[-1] + (a[-1] - a[-2]) / (ratio ** order - 1)
            err = abs(a[-1] - best) + split
        elif len(a) == 2:
            order, best, err = None, a[-1], abs(a[-1] - a[-2]) + split
        else:
            order, best, err = None, a[-1], math.nan
        out.setdefault(frac, {})[packing] = {"alpha_perp": best, "error": err, "order": order}
    table = []
    for frac, per in sorted(out.items()):
        row = {"fiber_fraction": frac}
        for packing, v in per.items():
            row.update({f"alpha_perp_{packing}": v["alpha_perp"], f"error_{packing}": v["error"],
                        f"order_{packing}": v["order"]})
        if {"square", "hexagonal"} <= per.keys():
            diff = per["hexagonal"]["alpha_perp"] - per["square"]["alpha_perp"]
            err = per["hexagonal"]["error"] + per["square"]["error"]
            row.update(hex_minus_square=diff, difference_error=err, resolved=bool(abs(diff) > err))
        table.append(row)
    return table


def plot_packing(rows: list[dict], keys: list[str], lower_limit=None):
    """alpha_perp against fiber fraction per packing; hexagonal minus square with error bars.
    ``lower_limit(row)`` gives the uniaxially constrained gel's alpha_perp (a line), or None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = packing_table(rows)
    if not table:
        return None
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.0), constrained_layout=True)
    for i, packing in enumerate(("square", "hexagonal")):
        pts = [t for t in table if f"alpha_perp_{packing}" in t]
        ax.plot([t["fiber_fraction"] for t in pts], [t[f"alpha_perp_{packing}"] for t in pts],
                "o-" if packing == "square" else "s--", ms=4, color=f"C{i}", label=packing)
    good = [r for r in rows if r.get("status") == "ok"]
    lim = lower_limit(good[0]) if good and lower_limit else None
    if lim is not None:
        ax.axhline(lim, color="k", ls=":", lw=1, label=f"uniaxially constrained gel {lim:.5f}")
    ax.set_xlabel("fiber volume fraction")
    ax.set_ylabel(r"$\alpha_\perp$")
    ax.set_title(r"through fibers: $\alpha_\perp$ against fiber content", fontsize=9)
    ax.legend(fontsize=7)
    both = [t for t in table if "hex_minus_square" in t]
    bx.errorbar([t["fiber_fraction"] for t in both], [t["hex_minus_square"] for t in both],
                yerr=[t["difference_error"] for t in both], fmt="o", ms=4, capsize=3)
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_xlabel("fiber volume fraction")
    bx.set_ylabel(r"$\alpha_\perp$(hexagonal) $-$ $\alpha_\perp$(square)")
    bx.set_title("packing effect at equal fiber content (bars: mesh error estimate)", fontsize=9)
    return fig


# ---------------------------------------------------------------- capped fibers

STAGGER = "geometry.stagger"
LL = "geometry.L_over_l"


def _arrangement(row: dict) -> str:
    s = float(row.get(STAGGER, 0.0) or 0.0)
    return f"{row.get(PACK, 'hexagonal')}" + (f", stagger {s:g}" if s else ", aligned")


def _err(grp: list[dict], q: str) -> list[float]:
    """The rows' error estimates of q (err_q; 0 where a row has none, e.g. error_estimate = "none")."""
    out = []
    for r in grp:
        e = r.get(f"err_{q}")
        out.append(float(e) if e is not None and e == e else 0.0)
    return out


def plot_stagger(rows: list[dict], keys: list[str]):
    """A (A = alpha_par / alpha_x solid, A_y = alpha_par / alpha_y dotted), the in-plane
    contractions alpha_x, alpha_y and alpha_par against the stagger s, one curve per packing and
    L/l, with each point's error estimate as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if r.get("status") == "ok" and STAGGER in r]
    if not good:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 4.0), constrained_layout=True)
    groups: dict = {}
    for r in good:
        groups.setdefault((r.get(PACK, "hexagonal"), r.get(LL)), []).append(r)
    for i, ((packing, ll), grp) in enumerate(sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0))):
        grp = sorted(grp, key=lambda r: r[STAGGER])
        s = [r[STAGGER] for r in grp]
        style = dict(color=f"C{i}", ms=4, label=f"{packing}, L/l = {ll:g}" if ll else packing)
        bars = dict(capsize=2)
        axes[0].errorbar(s, [r["A"] for r in grp], yerr=_err(grp, "A"), fmt="o-", **bars, **style)
        if "A_y" in grp[0]:
            axes[0].errorbar(s, [r["A_y"] for r in grp], yerr=_err(grp, "A_y"), fmt="s:", ms=3,
                             color=f"C{i}", **bars)
        axes[1].errorbar(s, [r["alpha_x"] for r in grp], yerr=_err(grp, "alpha_perp"), fmt="o-", **bars, **style)
        axes[1].errorbar(s, [r["alpha_y"] for r in grp], yerr=_err(grp, "alpha_y"), fmt="s:", ms=3,
                         color=f"C{i}", **bars)
        axes[2].errorbar(s, [r["alpha_par"] for r in grp], yerr=_err(grp, "alpha_par"), fmt="o-", **bars, **style)
    for ax, label in zip(axes, ("A",
                                r"$\alpha_x$ (solid), $\alpha_y$ (dotted)", r"$\alpha_\parallel$")):
        ax.set_xlabel("stagger s (fraction of L)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    axes[0].set_title("A = $\\alpha_\\parallel/\\alpha_x$ (solid), $A_y = \\alpha_\\parallel/\\alpha_y$ (dotted)\n"
                      "against the stagger of the fiber ends (bars: error estimate)", fontsize=9)
    return fig


def plot_capped_fraction(rows: list[dict], keys: list[str], refined: list[dict]):
    """A against the fiber fraction per arrangement (packing, stagger) with the rows' error
    estimates as bars, and the refined maxima of A as stars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if r.get("status") == "ok" and X in r]
    if not good:
        return None
    fig, ax = plt.subplots(figsize=(6.2, 4.4), constrained_layout=True)
    groups: dict = {}
    for r in good:
        groups.setdefault(_arrangement(r), []).append(r)
    colour = {}
    for i, (name, grp) in enumerate(sorted(groups.items())):
        grp = sorted(grp, key=lambda r: r[X])
        colour[name] = f"C{i}"
        err = [r.get("err_A") if r.get("err_A") is not None else 0.0 for r in grp]
        ax.errorbar([r[X] for r in grp], [r["A"] for r in grp], yerr=err, fmt="o-", ms=4,
                    capsize=2, color=colour[name], label=name)
    for best in refined or []:
        if str(best.get("extremum", "max A")) == "max A" and X in best and "A" in best:
            name = _arrangement(best)
            ax.plot(best[X], best["A"], "*", ms=11, color=colour.get(name, "k"), mec="k")
    ax.set_xscale("log")
    ax.set_xlabel("fiber volume fraction")
    ax.set_ylabel("A")
    ax.set_title("capped fibers: A against fiber content (stars: refined maxima)", fontsize=9)
    ax.legend(fontsize=7)
    return fig
