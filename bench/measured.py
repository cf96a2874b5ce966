"""Measured numbers of the shipped cases, in one place: run the studies (or read their run
folders) and rewrite the README section between ``<!-- measured:begin -->`` and
``<!-- measured:end -->`` from what was measured, with the machine and the date.

    python bench/measured.py run CASE [CASE ...] [--runs DIR]   # run the shipped case CASE, record, render
        [--grid KEY=V1,V2,...] [--set SECTION.KEY=VALUE] [--only-refine TARGET]   # restricted (recorded)
    python bench/measured.py read CASE [CASE ...] [--runs DIR]  # record existing run folders, render
    python bench/measured.py render                             # rewrite the section from the records
    python bench/measured.py check                              # exit 1 if a section is not the render
    python bench/measured.py run STUDY [--note TEXT] [-- ARGS]  # run a bench study (ARGS restrict it)

CASE is a case file's stem (``fig6_capped_fibers``). ``run`` starts ``gelkit run`` in a child
process into DIR/CASE (default ``runs/measured``) and measures its wall time and the CPU time of
it and its workers (``resource.getrusage(RUSAGE_CHILDREN)``); ``read`` takes an existing run
folder (its run.json, without a CPU time). Either writes the case's record into
``bench/measured.json`` (one record per case: the date, the machine, the load average, the gelkit
commit, the times and the key numbers read from run.json) and renders the README section from
all records, so a case not rerun keeps its own older date. Nothing in the section is typed by
hand: ``check`` (and the test suite) compares it with the render of the records.

A STUDY is a bench script's study (``STUDIES``: the error estimate's honesty, its cost, the
linear solvers' speed, ...): ``run STUDY [-- ARGS]`` starts the script with ``--json`` (and the
arguments ARGS, which restrict it: the record says so, ``--note`` in words), measures it the same
way and records its rows; ``read STUDY`` records an existing ``DIR/STUDY.json``. Studies and the
packing cases are rendered into blocks of their own README sections, between
``<!-- measured:BLOCK:begin -->`` and ``<!-- measured:BLOCK:end -->`` (``BLOCKS``); ``check``
compares every block with its render too."""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "bench" / "measured.json"
README = REPO / "README.md"
BEGIN, END = "<!-- measured:begin -->", "<!-- measured:end -->"
#: quantities whose per-point error estimates the section summarises
QUANTITIES = ("alpha_perp", "alpha_par", "A")


# ----------------------------------------------------------------------------- the section


def replace_section(text: str, section: str) -> str:
    """``text`` with everything between the markers replaced by ``section`` (markers kept);
    applying it twice gives the same text. Refuses a text without exactly one marker pair."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"the text needs exactly one {BEGIN} ... {END} pair")
    head, rest = text.split(BEGIN)
    _old, tail = rest.split(END)
    return f"{head}{BEGIN}\n{section.strip()}\n{END}{tail}"


def section_of(text: str) -> str:
    """The section between the markers (without them)."""
    return text.split(BEGIN)[1].split(END)[0].strip()


def _f(x, digits: int = 5) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _e(x) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.1e}"


def _time(s) -> str:
    if s is None:
        return "not measured"
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def render(records: dict) -> str:
    """The README section from the records (deterministic: sorted by case): the case records
    that no block of their own renders."""
    out = ["*Written by `python bench/measured.py`; do not edit by hand. Each case says when and "
           "where it was measured; times depend on the machine and its load.*", ""]
    elsewhere = {n for names in BLOCKS.values() for n in names}
    for name in sorted(records):
        if name in elsewhere or "case" not in records[name]:
            continue
        out += render_case(records[name]) + [""]
    missing = [n for n in fe_cases() if n not in records and n not in elsewhere]
    if missing:
        out.append("Not measured by this version (the numbers earlier versions quoted are not carried over): "
                   + ", ".join(f"`{n}.toml`" for n in missing)
                   + "; `python bench/measured.py run CASE` measures one and writes it here.")
    return "\n".join(out).strip()


#: scenes whose cases solve the FE problem (their numbers are measurements, not closed forms)
FE_SCENES = ("cell", "cell-field", "convergence", "fiber-contrast")


def fe_cases() -> list[str]:
    """Stems of the shipped FE cases, sorted."""
    import tomllib

    out = []
    for path in sorted((REPO / "cases").glob("*.toml")):
        if tomllib.loads(path.read_text()).get("scene", {}).get("kind") in FE_SCENES:
            out.append(path.stem)
    return out


def _when(rec: dict) -> str:
    """Date, commit, machine and load of a record."""
    m = rec["machine"]
    return (f"{rec['measured']}, gelkit {rec['commit']}, {m['cpu']} × {m['cores']}, "
            + ("load average not recorded" if m["load"] is None else
               f"load average {m['load'][0]:.1f} → {m['load'][1]:.1f}"
               f"{' (loaded by other jobs)' if max(m['load']) > m['cores'] else ''}"))


def render_case(rec: dict) -> list[str]:
    m = rec["machine"]
    # sweep.workers only changes how the points share the machine (the workers are given below)
    note = "; ".join(p for p in (rec.get("restricted") or "").split("; ") if p and not p.startswith("sweep.workers ="))
    lines = [f"**`{rec['case']}.toml`** ({rec['title']})"
             + (f", restricted to {note}" if note else "")
             + f", {rec['measured']}, gelkit {rec['commit']}, "
             f"{m['cpu']} × {m['cores']}, "
             + ("load average not recorded" if m["load"] is None else
                f"load average {m['load'][0]:.1f} → {m['load'][1]:.1f}"
                f"{' (loaded by other jobs)' if max(m['load']) > m['cores'] else ''}")
             + ": "
             f"wall {_time(rec['wall_s'])}, CPU {_time(rec['cpu_s'])}"
             + (f", {rec['workers']} worker{'s' if rec['workers'] != 1 else ''}" if rec.get("workers") else "")
             + (f" (resumed: {rec['reused_points']} points were run by an earlier, interrupted run and "
                "are not in these times)" if rec.get("reused_points") else "")
             + f"; status {rec['status']}."]
    n = rec["numbers"]
    if "points" in n:
        est = n["estimated"]
        lines.append(f"- {n['points']} points, {n['failed']} failed; error estimate on "
                     f"{est} of {n['points'] - n['failed']} converged points"
                     + (f" ({', '.join(sorted(n['methods']))})" if n["methods"] else "")
                     + "; largest estimated error per point: "
                     + ", ".join(f"{k} {_e(n['max_err'][k])}" for q in QUANTITIES
                                 for k in (q, q + "_rigid") if k in n["max_err"])
                     + (f" ({next(q for q in n['max_err'] if q.startswith('A'))}: at {n['max_err_A_at']})" if n.get("max_err_A_at") else "")
                     + (f"; estimate cost {n['estimate_share']:.0%} of the runs" if n.get("estimate_share") is not None else "")
                     + (f"; the grid points' own wall times add up to {_time(n['points_wall_s'])}" if n.get("points_wall_s") else "")
                     + ".")
    if n.get("single"):
        one = n["single"]
        lines.append(f"- {one.get('n_unknowns')} unknowns; "
                     + ", ".join(f"{q} = {_f(one[q], 6)} ± {_e(one.get('err_' + q))}" for q in QUANTITIES if q in one)
                     + f" ({one.get('error_method', 'not estimated')}); stability {one.get('stability_verdict', '–')}"
                     + (f"; sigma_zz/(Nv/Vm) from {one['sigma_zz_min_over_nv_vm']:.4g} to {one['sigma_zz_max_over_nv_vm']:.4g}"
                        if _num(one.get("sigma_zz_max_over_nv_vm")) is not None else "") + ".")
    if n.get("rows"):
        keys = n["row_keys"]
        lines += ["", "| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
        lines += ["| " + " | ".join(_cell(r, k) for k in keys) + " |" for r in n["rows"]]
    if n.get("refined"):
        lines += ["", "| extremum | of | at | ± | value | ± | evaluations | converged |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for f in n["refined"]:
            lines.append(f"| {f['extremum']} | {f['group'] or '–'} | {_f(f['x'], 4)} | {_e(f['err_x'])} | "
                         f"{_f(f['value'], 6)} | {_e(f['err_value'])} | {f['evaluations']} | "
                         f"{'on the boundary' if f['on_boundary'] else f['converged']} |")
    if n.get("failed_points"):
        lines += ["", "Failed points: " + "; ".join(n["failed_points"]) + "."]
    for note in n.get("notes", []):
        lines += ["", note]
    if n.get("table"):
        keys = n.get("table_keys") or list(n["table"][0])
        lines += ["", "| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
        lines += ["| " + " | ".join(_cell(r, k) for k in keys) + " |" for r in n["table"]]
    return lines


def _cell(row: dict, key: str) -> str:
    v = row.get(key)
    if isinstance(v, str):   # a CSV value: a number prints like one
        try:
            v = int(v) if v.strip().lstrip("-").isdigit() else float(v)
        except ValueError:
            pass
    if key.startswith("err_") or key == "uncertainty":
        return _e(v) if isinstance(v, (int, float)) else "–"
    if key == "extrapolated" and isinstance(v, float):   # a Richardson value: its digits matter
        return f"{v:.9g}"
    if key == "order" and isinstance(v, float):
        return f"{v:.3g}"
    return _f(v, 6) if isinstance(v, float) else ("–" if v is None else str(v))


# ----------------------------------------------------------------------------- key numbers


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def numbers(info: dict, folder: Path) -> dict:
    """The key numbers of a run from its run.json (``info``) and folder."""
    s = info.get("summary") or {}
    case = info.get("case") or {}
    out: dict = {}
    if "rows" in s and case.get("sweep"):
        out.update(sweep_numbers(s, case))
    elif _num(s.get("A")) is not None and "A_rigid" not in s:   # one cell run (cell, cell-field)
        out["single"] = {k: s.get(k) for k in ("alpha_perp", "err_alpha_perp", "alpha_par", "err_alpha_par", "A",
                                               "err_A", "error_method", "n_unknowns", "stability_verdict",
                                               "sigma_zz_min_over_nv_vm", "sigma_zz_max_over_nv_vm") if k in s}
    thresholds = folder / "thresholds.csv"
    if thresholds.is_file():
        import csv

        reader = csv.DictReader(open(thresholds))
        out["table"] = [dict(r) for r in reader]
        out["table_keys"] = list(reader.fieldnames or [])
    if "richardson" in s:
        out["table_keys"] = ["variant", "quantity", "extrapolated", "uncertainty", "order", "order_observed"]
        out["table"] = [{k: r.get(k) for k in out["table_keys"]} for r in s["richardson"] if r.get("quantity") == "A"]
    if info.get("case_name") == "packing_through_fibers" and "rows" in s:
        out["packing_rows"] = packing_rows(s)
    elif info.get("case_name", "").startswith("packing_") and "rows" in s:   # capped packings: every point
        swept = list((case.get("sweep") or {}).get("parameters", {}))
        keys = swept + [k for q in ("A", "alpha_par", "alpha_x", "alpha_y", "A_y")
                        for k in (q, "err_" + ("alpha_perp" if q == "alpha_x" else q))]
        out["points_keys"] = keys
        out["points_table"] = [{k: r.get(k) for k in keys} for r in s["rows"] if r.get("status") == "ok"]
    out["notes"] = paper_notes(info.get("case_name", ""), out)
    if _num(s.get("A_rigid")) is not None:   # fiber-contrast: how A(c) approaches the rigid fiber's A
        cs = sorted((float(k[3:]), v) for k, v in s.items() if k.startswith("A_c") and _num(v) is not None)
        tail = cs[-3:]
        out["notes"].append(f"A_rigid = {s['A_rigid']:.6f}; c (A_rigid − A(c)) at c = "
                            + ", ".join(f"{c:g}: {c * (s['A_rigid'] - a):.3g}" for c, a in tail)
                            + " (constant where A approaches A_rigid like 1/c).")
    return out


def sweep_numbers(s: dict, case: dict) -> dict:
    swept = list((case.get("sweep") or {}).get("parameters", {}))
    refine = (case.get("sweep") or {}).get("refine") or []
    refine = [refine] if isinstance(refine, dict) else refine
    ok = [r for r in s["rows"] if r.get("status") == "ok"]
    # a fiber-contrast sweep reports the rigid fiber's quantities (A_rigid, ...) and A per contrast
    sfx = "_rigid" if ok and "A_rigid" in ok[0] and "A" not in ok[0] else ""
    max_err = {}
    for q in QUANTITIES:
        errs = [_num(r.get(f"err_{q}{sfx}")) for r in ok]
        errs = [e for e in errs if e is not None]
        if errs:
            max_err[q + sfx] = max(errs)
    err_A = f"err_A{sfx}"
    worst = max((r for r in ok if _num(r.get(err_A)) is not None), key=lambda r: r[err_A], default=None)
    run = sum(_num(r.get("run_s")) or 0.0 for r in ok)
    est_s = sum(_num(r.get("estimate_s")) or 0.0 for r in ok)
    out = {"points": len(s["rows"]), "failed": len(s["rows"]) - len(ok), "points_wall_s": run + est_s,
           "estimated": sum(_num(r.get(err_A)) is not None for r in ok),
           "methods": sorted({str(r.get("error_method")) for r in ok if r.get("error_method")}),
           "max_err": max_err,
           "max_err_A_at": None if worst is None else ", ".join(f"{k.split('.')[-1]} = {_f(worst[k])}" for k in swept),
           "estimate_share": est_s / run if run > 0 else None,
           "refined": [refined_row(f, swept, refine) for f in s.get("refined", [])],
           "failed_points": [", ".join(f"{k.split('.')[-1]} = {_f(r.get(k))}" for k in swept)
                             + f": {str(r.get('error', '?')).split(';')[0][:160]}"
                             for r in s["rows"] if r.get("status") != "ok"][:5]}
    if ok and (len(swept) == 1 and len(ok) <= 16 or len(swept) == 2 and len(ok) <= 24):   # its curves in full
        keys = swept[::-1] + [k for q in QUANTITIES for k in (q, f"err_{q}") if q in ok[0]]
        # a fiber-contrast sweep: the rigid fiber's values with their errors, A per contrast
        keys += [k for k in ok[0] if re.fullmatch(r"(err_)?((alpha_perp|alpha_par|A)_rigid|A_c[0-9e.+]+)", k)]
        out["row_keys"] = keys
        out["rows"] = [{k: r.get(k) for k in keys} for r in sorted(ok, key=lambda r: [str(r[x]) if isinstance(
            r[x], str) else r[x] for x in swept[::-1]])]
    return out


def refined_row(f: dict, swept: list[str], refine: list[dict]) -> dict:
    """One extremum of refined.csv: the searched field from the case's [[sweep.refine]]."""
    kind, target = f["extremum"].split(" ", 1)
    spec = next((r for r in refine if r.get("maximize" if kind == "max" else "minimize") == target), {})
    x_key = spec.get("over") or next(k for k in swept if f"err_{k}" in f)
    group = {k: f[k] for k in swept if k in f and k != x_key}
    return {"extremum": f["extremum"], "group": ", ".join(f"{k.split('.')[-1]} = {_f(v)}" for k, v in group.items()),
            "over": x_key, "x": _num(f.get(x_key)), "err_x": _num(f.get(f"err_{x_key}")),
            "value": _num(f.get(target)), "err_value": _num(f.get(f"err_{target}")),
            "evaluations": f.get("evaluations"), "on_boundary": bool(f.get("on_boundary")),
            "converged": f.get("converged")}


def paper_notes(name: str, n: dict) -> list[str]:
    """Sentences computed from the numbers, beside what the paper says (the README's comparison
    with the paper cites them)."""
    notes = []
    ext = [f for f in n.get("refined", []) if not f["on_boundary"]]
    amax = [f for f in ext if f["extremum"] == "max A"]
    if len(amax) >= 2:
        xs = [f["x"] for f in amax]
        errs = [f["err_x"] or 0.0 for f in amax]
        lo, hi = xs.index(min(xs)), xs.index(max(xs))
        spread = xs[hi] - xs[lo]
        over = amax[0]["over"] or ""
        x_name = "D/d" if over.endswith("D_over_d") else over.split(".")[-1].replace("_", " ")
        notes.append(f"Maximum of A over {x_name} at {x_name} = {min(xs):.3f} – {max(xs):.3f} "
                     f"({', '.join(f['group'] for f in amax)}): spread {spread:.3f} against the "
                     f"location errors {errs[lo]:.2g} and {errs[hi]:.2g} of its ends, "
                     f"{'within' if spread <= errs[lo] + errs[hi] else 'beyond'} them.")
    if name == "packing_capped_fraction" and len(amax) >= 2:
        notes.append(arrangement_notes(amax))
    if name == "fig6_capped_fibers" and len(amax) >= 2:
        by_l = sorted(amax, key=lambda f: -float(f["group"].split("=")[1]))   # L/l falling
        steps = [(b["x"] - a["x"], (a["err_x"] or 0.0) + (b["err_x"] or 0.0)) for a, b in zip(by_l, by_l[1:])]
        out = sum(d > e for d, e in steps)
        notes.append(f"As L/l falls ({' → '.join(f['group'].split('= ')[1] for f in by_l)}) the maximum "
                     f"of A moves by {', '.join(f'{d:+.3f} ± {e:.2g}' for d, e in steps)} in D/d: "
                     f"{out} of {len(steps)} steps move out beyond their errors (paper Fig. 6d: it moves out).")
        apmin = sorted((f for f in ext if f["extremum"] == "min alpha_perp"),
                       key=lambda f: -float(f["group"].split("=")[1]))
        if len(apmin) >= 2:
            notes.append(f"Minimum of alpha_perp as L/l falls: D/d = "
                         f"{' → '.join(f'{f[chr(120)]:.3f}' for f in apmin)} (paper Fig. 6b: it moves out).")
        vals = [f["value"] for f in by_l]
        notes.append(f"Largest A as L/l falls: {' → '.join(f'{v:.4f}' for v in vals)} "
                     f"({'rises at every step' if all(b > a for a, b in zip(vals, vals[1:])) else 'not monotone'}).")
    rows = n.get("rows") or []
    if name == "fig7_aspect_ratio" and rows:
        A = [r["A"] for r in rows]
        first, last = rows[0], rows[-1]
        paper50 = "paper: ~0.96" if last["geometry.l_over_d"] == 50 else "the paper's ~0.96 is at l/d = 50"
        notes.append(f"alpha_par = {first['alpha_par']:.4f} at l/d = {first['geometry.l_over_d']:g}"
                     + (" (paper: slightly above alpha0 = 0.8)" if first["geometry.l_over_d"] == 5 else "")
                     + f" and {last['alpha_par']:.4f} at l/d = {last['geometry.l_over_d']:g} ({paper50}); "
                     f"A from {A[0]:.4f} to {A[-1]:.4f}, "
                     f"{'rising at every step' if all(b > a for a, b in zip(A, A[1:])) else 'not monotone'} in l/d "
                     "(the paper's text says A decreases with l/d; its Fig. 7 shows it rising).")
    if name == "fig5_through_fiber" and rows:
        notes.append(f"alpha_perp falls from {rows[0]['alpha_perp']:.5f} (D/d = {rows[0]['geometry.D_over_d']:g}) "
                     f"to {rows[-1]['alpha_perp']:.5f} (D/d = {rows[-1]['geometry.D_over_d']:g}), towards the "
                     f"constrained limit 0.71614; " + (lambda d: "alpha_par = 1 exactly at every point." if d == 0
                                                              else f"|alpha_par - 1| <= {d:.0e}.")(
                         max(abs(r["alpha_par"] - 1) for r in rows)))
    return notes


def arrangement_notes(amax: list[dict]) -> str:
    """The maxima of A of arrangements that differ in one of packing and stagger: the change of
    the value and of its location, each against the sum of both ends' errors."""
    def parse(group):
        return dict(kv.split(" = ") for kv in group.split(", "))

    at = {tuple(sorted(parse(f["group"]).items())): f for f in amax}
    out = []
    for key, a in at.items():
        g = dict(key)
        for field, src, dst in (("stagger", "0", "0.5"), ("packing", "square", "hexagonal")):
            if g.get(field) != src:
                continue
            b = at.get(tuple(sorted({**g, field: dst}.items())))
            if b is None:
                continue
            rest = ", ".join(f"{k} {v}" for k, v in g.items() if k != field)
            out.append(f"{rest}, {field} {src} → {dst}: the maximum of A changes by "
                       f"{_change(a, b, 'value', 'err_value')} and moves by "
                       f"{_change(a, b, 'x', 'err_x', ' in fiber fraction')}")
    return "; ".join(out) + "."


def _change(a: dict, b: dict, key: str, err_key: str, unit: str = "") -> str:
    """b[key] - a[key] ± the sum of both errors (then ``unit``), and whether the change exceeds
    that sum."""
    d, e = b[key] - a[key], (a.get(err_key) or 0.0) + (b.get(err_key) or 0.0)
    return f"{d:+.4f} ± {e:.4f}{unit} ({'resolved' if abs(d) > e else 'not resolved'})"


# ----------------------------------------------------------------------------- bench studies


#: bench studies: name -> (what it measures, script, its arguments); ``run STUDY`` adds --json
STUDIES = {
    "error_honesty": ("estimate / true error of the per-run error estimate on the validation cells",
                      "bench/bench_error_estimate.py", ("honesty",)),
    "error_tol": ("how far the quantities move between Newton tolerance tol and 1e-13",
                  "bench/bench_error_estimate.py", ("tol",)),
    "error_cost": ("cost of the per-run error estimate on the shipped cases' discretisations",
                   "bench/bench_error_estimate.py", ("cost",)),
    "linear_speed": ("error against CPU time per mesh and linear solver, Fig. 7 and Fig. 5 cells",
                     "bench/bench_fe.py", ()),
    "linear_auto": ("direct against AMG-CG on whole runs (where linear = \"auto\" switches)",
                    "bench/bench_auto.py", ()),
    "amg_scaling": ("AMG-CG against problem size, one tangent of the Fig. 7 cell, hex8 Q1/P0, the default and "
                    "precision = \"single\"",
                    "bench/bench_amg_scaling.py", ("--refine", "1", "2", "3", "6", "11")),
    "stability_cost": ("cost of the per-step stability check: CPU time with it on over off, tangents assembled "
                       "and reused", "bench/bench_stability.py", ()),
    "stepping": ("Newton's stepping on extreme cells: the energy line search against the residual rule",
                 "bench/bench_stepping.py", ("--element", "hex8", "--variants", "residual,energy", "--repeat", "5")),
    "startup": ("what a user waits for on the D/d = 3 point of fig5_through_fiber.toml: the whole process, "
                "its imports, the solve reduced and in 3-D", "bench/bench_startup.py", ("--repeat", "3")),
    "unstable_paths": ("the known unstable paths of full hex27 on the Fig. 5 cell (D/d = 3): onsets per mesh, "
                       "mixed element, z-invariant reduction, the perturbed branch", "bench/bench_unstable_paths.py",
                       ("--levels", "0", "1", "2")),
}
#: README blocks besides the main section: block -> the records it renders (studies or cases)
BLOCKS = {
    "error-estimate": ["error_honesty", "error_cost", "error_tol"],
    "linear-solvers": ["linear_speed", "linear_auto", "amg_scaling"],
    "packing": ["packing_through_fibers", "packing_stagger", "packing_capped_fraction"],
    "stability": ["stability_cost", "unstable_paths"],
    "stepping": ["stepping"],
    "startup": ["startup"],
}


def markers(block: str) -> tuple[str, str]:
    return f"<!-- measured:{block}:begin -->", f"<!-- measured:{block}:end -->"


def replace_block(text: str, block: str, body: str) -> str:
    """``text`` with block ``block`` replaced by ``body`` (exactly one marker pair needed)."""
    b, e = markers(block)
    if text.count(b) != 1 or text.count(e) != 1 or text.index(b) > text.index(e):
        raise ValueError(f"the text needs exactly one {b} ... {e} pair")
    head, rest = text.split(b)
    _old, tail = rest.split(e)
    return f"{head}{b}\n{body.strip()}\n{e}{tail}"


def block_of(text: str, block: str) -> str:
    b, e = markers(block)
    return text.split(b)[1].split(e)[0].strip()


def render_block(block: str, records: dict) -> str:
    """Block ``block`` from the records; a record not measured says how to produce it."""
    out = ["*Written by `python bench/measured.py`; do not edit by hand.*"]
    for name in BLOCKS[block]:
        rec = records.get(name)
        out.append("")
        if rec is None:
            what = STUDIES[name][0] if name in STUDIES else f"`cases/{name}.toml`"
            out.append(f"**{what}**: not measured by this version; `python bench/measured.py run {name}` "
                       "measures it and writes it here.")
            continue
        out += (render_study(rec) if "study" in rec else RENDER_CASE_BLOCK.get(name, render_case)(rec))
    return "\n".join(out).strip()


def render_study(rec: dict) -> list[str]:
    head = (f"**{rec['title']}** (`python bench/measured.py run {rec['study']}`: `{rec['script']}"
            f"{' ' + shlex.join(rec['args']) if rec['args'] else ''}`)"
            + (f", restricted: {rec['restricted']}" if rec.get("restricted") else "")
            + f", {_when(rec)}: wall {_time(rec['wall_s'])}, CPU {_time(rec['cpu_s'])}, one process, one thread"
            + (f"; the script exited {rec['returncode']}" if rec.get("returncode") else "") + ".")
    return [head, ""] + STUDY_RENDER[rec["study"]](rec["rows"])


def _range(xs) -> str:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return "–" if not xs else f"{min(xs):.2f}–{max(xs):.2f}"


_FORM = {("hex8", "mixed"): "hex8 Q1/P0", ("hex27", "mixed"): "hex27 Q2/P1", ("hex27", "full"): "hex27 full",
         ("hex8", "full"): "hex8 full"}


def render_honesty(rows: list[dict]) -> list[str]:
    out = ["| cell (d = 10 nm) | discretisation | run refine | companions | estimate / true error "
           "(α⊥, α∥, A) | at order p − 1 / p + 1 (A) | companion CPU / run CPU | true error from |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        rat = ", ".join(f"{q} {v:.2f}" for q, v in r["ratio"].items())
        alt = f"{r['ratio_lower'].get('A', math.nan):.2f} / {r['ratio_higher'].get('A', math.nan):.2f}"
        ref = (f"{_FORM[r['element'], r['formulation']]} refine {' '.join(map(str, r['reference']))}"
               + ("" if all(r["reference_ok"].values()) else " (not much finer than the error: "
                  + ", ".join(q for q, ok in r["reference_ok"].items() if not ok) + ")"))
        out.append(f"| {r['cell']} | {_FORM[r['element'], r['formulation']]} (p = {r['nominal']:g}) | {r['refine']} | "
                   f"{' '.join(map(str, r['companions']))} | {rat} | {alt} | {r['companion_cpu_over_run']:.2f} | {ref} |")
    capped = lambda r: "l/d=" in r["cell"]  # noqa: E731
    is_full = lambda r: (r["element"], r["formulation"]) == ("hex27", "full")  # noqa: E731
    main = [r for r in rows if not is_full(r)]
    full = [r for r in rows if is_full(r) and capped(r)]
    vals = lambda rs, key="ratio": [v for r in rs for v in r[key].values()]  # noqa: E731
    allv = vals(rows)
    out += ["", "With two companions the order observed on the three meshes is used when it lies within a "
            "factor 2 of the nominal one, so the other orders change nothing there.", "",
            f"{len(allv)} ratios, {sum(1 / 3 <= v <= 3 for v in allv)} of them within a factor of 3. "
            f"hex8 Q1/P0 and hex27 Q2/P1: {len(vals(main))} ratios in {_range(vals(main))} (through fibers "
            f"{_range(vals([r for r in main if not capped(r)]))}, capped cells {_range(vals([r for r in main if capped(r)]))}). "
            f"hex27 full integration: through fibers {_range(vals([r for r in rows if is_full(r) and not capped(r)]))}; "
            f"capped cells {len(vals(full))} ratios in {_range(vals(full))}, which the nominal order one lower "
            f"would make {_range(vals(full, 'ratio_lower'))} and one higher {_range(vals(full, 'ratio_higher'))}.",
            "", "Observed orders of the references (A, every consecutive triple): "
            + "; ".join(f"{r['cell']} {_FORM[r['element'], r['formulation']]} "
                        + ", ".join(f"{o:.2f}" for o in r["observed_orders"])
                        for r in rows if r["refine"] == 1 and r["observed_orders"]) + "."]
    return out


def render_tol(rows: list[dict]) -> list[str]:
    cells = sorted({r["cell"] for r in rows})
    tols = sorted({r["tol"] for r in rows}, reverse=True)
    by = {(r["cell"], r["tol"]): r["max_dQ_over_tol"] for r in rows}
    out = ["| hex8 Q1/P0 refine 2, largest abs(dQ) / tol against tol = 1e-13 | "
           + " | ".join(f"tol {t:g}" for t in tols) + " |", "| --- |" + " ---: |" * len(tols)]
    out += [f"| {c} | " + " | ".join(f"{by.get((c, t), math.nan):.1e}" for t in tols) + " |" for c in cells]
    return out + ["", f"Largest: {max(by.values()):.2g} × tol."]


def render_cost(rows: list[dict]) -> list[str]:
    out = ["| cell and mesh | unknowns | estimate / run (wall, same process) | estimated abs(dA) | companions |",
           "| --- | ---: | ---: | ---: | --- |"]
    out += [f"| {r['cell']} | {r['unknowns']} | {r['estimate_over_run']:.2f} | {_e(r['err_A'])} | {r['method']} |"
            for r in rows]
    return out


def render_linear_speed(rows: list[dict]) -> list[str]:
    import collections

    out = []
    by_case = collections.defaultdict(list)
    for r in rows:
        by_case[r["case"]].append(r)
    names = {"capped_ld20": "Fig. 7 cell (l/d = 20, L/l = 2, D = 40 nm), hex27 Q2/P1",
             "through_Dd3": "Fig. 5 cell (D/d = 3), hex27 full"}
    for case, rs in by_case.items():
        today = {r["today_of"]: r for r in rs if "today" in r["label"]}
        out += [f"| {names.get(case, case)} | unknowns | abs(dA) | CPU s | process wall s | peak MB | Newton / CG | "
                "CPU / default on the same mesh |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for r in sorted(rs, key=lambda r: (r.get("unknowns", 0), r.get("cpu", 0.0))):
            if "failed" in r:
                out.append(f"| {r['label']} | failed: {r['failed']} | | | | | | |")
                continue
            t = today.get(r["today_of"])
            ratio = r["cpu"] / t["cpu"] if t and "failed" not in t else math.nan
            label = re.sub(r"today \(auto(?:: (\w+))?, VTU every step\)",
                           lambda m: "default (linear = \"auto\"" + (f" → {m[1]}" if m[1] else "")
                           + ", a VTU file per step)", r["label"])
            out.append(f"| {label}{' (front)' if r.get('front') else ''} | {r['unknowns']} | {r['dA']:.1e} | "
                       f"{r['cpu']:.1f} | {r['process']:.1f} | {r['MB']:.0f} | {r['newton']} / {r['krylov']} | {ratio:.2f} |")
        out.append("")
    out.append("abs(dA) is against the Richardson value of A of each cell (`bench/bench_fe.py`); "
               "\"front\": no other row has both a smaller error and less CPU time; every row is its own process "
               "(imports and mesh included), single-threaded; its wall time is the CPU time only on a quiet machine.")
    return out


def render_auto(rows: list[dict]) -> list[str]:
    out = ["| cell | element | mesh | unknowns | direct CPU s | AMG CPU s | direct / AMG | abs(A_direct − A_AMG) |",
           "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    out += [f"| {r['case']} | {r['element']} | {json.dumps(r['mesh'])} | {r['unknowns']} | {r['direct_cpu']:.1f} | "
            f"{r['amg_cpu']:.1f} | {r['direct_over_amg']:.2f} | {r['dA']:.1e} |" for r in rows]
    return out


def render_scaling(rows: list[dict]) -> list[str]:
    """bench_amg_scaling.py: one table row per size (and variant, where the study ran several:
    bench_amg_scaling.py --variant), then per variant the growth from the smallest to the largest
    size and the scaling aims on the last three sizes."""
    names = list(dict.fromkeys(r["variant"] for r in rows if "variant" in r))
    head = "| variant " if names else ""
    out = [f"{head}| refine | unknowns | CG iterations (to 1e-8) | levels | operator complexity | V-cycle CPU ns per unknown | "
           "hierarchy kB per unknown | peak kB per unknown | finest nonzeros per row | Gauss–Seidel ns per nonzero |",
           ("| --- " if names else "") + "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    out += [(f"| {r['variant']} " if names else "") +
            f"| {r.get('refine', r.get('level'))} | {r['unknowns']} | {r['iterations']} | {r['n_levels']} | "
            f"{r['complexity']:.2f} | {r['ns_per_unknown_vcycle']:.0f} | {r['hierarchy_B_per_unknown'] / 1e3:.1f} | "
            f"{r['peak_B_per_unknown'] / 1e3:.1f} | {r['fine_nnz_per_row']:.0f} | {r['fine_smoother_ns_per_nnz']:.1f} |"
            for r in rows]
    if names:
        opts = "; ".join(f"{n}: {json.dumps(next(r.get('options', {}) for r in rows if r.get('variant') == n))}"
                         for n in names)
        out += ["", f"Variants (AMGSolver options over the default): {opts}; each size ran every variant in turn."]
        first = names[0]
        for name in names[1:]:
            pairs = [(a, b) for a in rows if a.get("variant") == first for b in rows
                     if b.get("variant") == name and b.get("unknowns") == a["unknowns"]]
            if pairs:
                cyc = ", ".join(f"{b['ns_per_unknown_vcycle'] / a['ns_per_unknown_vcycle']:.2f}" for a, b in pairs)
                its = ", ".join(f"{b['iterations']}/{a['iterations']}" for a, b in pairs)
                out[-1] += f" {name} over {first}, size by size: V-cycle CPU × {cyc}, CG iterations {its}."
    for name in names or [None]:
        mine = [r for r in rows if r.get("variant") == name]
        if len(mine) < 2:
            continue
        a, b = mine[0], mine[-1]
        peak = ("the peak memory of each size is its peak resident memory above the process's at its start"
                if all(r.get("peak_of") == "size" for r in mine) else
                "all sizes run in one process: the peak memory per unknown is the process's peak so far over that "
                "size's unknowns")
        out += ["", f"{f'{name}: f' if name else 'F'}rom {a['unknowns']} to {b['unknowns']} unknowns: CG iterations × "
                f"{b['iterations'] / a['iterations']:.2f}, V-cycle CPU per unknown × "
                f"{b['ns_per_unknown_vcycle'] / a['ns_per_unknown_vcycle']:.2f} ({peak})."]
        if len(mine) >= 3:
            out[-1] += " " + scaling_target(mine[-3:])
    return out


def scaling_target(rows: list[dict]) -> str:
    """The AMG scaling target on three sizes (smallest first): CG iterations within ±30 % and
    V-cycle CPU per unknown within 1.5× of the smallest's, memory per unknown reported."""
    n = [r["unknowns"] for r in rows]
    it = [r["iterations"] / rows[0]["iterations"] for r in rows]
    cyc = [r["ns_per_unknown_vcycle"] / rows[0]["ns_per_unknown_vcycle"] for r in rows]
    met = {True: "met", False: "not met"}

    def join(xs, fmt):
        return ", ".join(format(x, fmt) for x in xs)

    apart = " and ".join(f"× {q / p:.1f}" for p, q in zip(n, n[1:]))
    peak = join([r["peak_B_per_unknown"] / 1e3 for r in rows], ".1f")
    hier = join([r["hierarchy_B_per_unknown"] / 1e3 for r in rows], ".1f")
    return (f"Over the last three sizes ({join(n, 'd')} unknowns, {apart} apart), against the smallest: CG "
            f"iterations × {join(it[1:], '.2f')} (aim within ±30 %: {met[all(0.7 <= x <= 1.3 for x in it)]}), "
            f"V-cycle CPU per unknown × {join(cyc[1:], '.2f')} (aim within 1.5×: "
            f"{met[all(1 / 1.5 <= x <= 1.5 for x in cyc)]}); peak memory {peak} kB per unknown, of it the "
            f"hierarchy {hier} kB.")


def render_stability_cost(rows: dict) -> list[str]:
    """bench_stability.py: per variant (this tree, and an older commit with --before) and cell,
    the fastest CPU time with the check off and on, and the tangents the check assembled or reused."""
    out = []
    for variant, cells in rows.items():
        out += [f"| {'this version' if variant == 'now' else variant}: cell (direct solver) | CPU off s | CPU on s | "
                "on / off | tangents per run, off → on | check assembled | check reused Newton's tangent | "
                "factorisation reused |", "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |"]
        for name, r in cells.items():
            c = r["on"].get("stability_cost") or {}
            out.append(f"| {name} | {r['off']['cpu']:.2f} | {r['on']['cpu']:.2f} | {r['on']['cpu'] / r['off']['cpu']:.2f} | "
                       f"{r['off']['tangents']} → {r['on']['tangents']} | {c.get('tangents_assembled', '–')} | "
                       f"{c.get('tangents_reused', '–')} | {c.get('factorisations_reused', '–')} |")
        ratios = [r["on"]["cpu"] / r["off"]["cpu"] for r in cells.values()]
        costs = [r["on"].get("stability_cost") or {} for r in cells.values()]
        checks = sum(c.get("tangents_assembled", 0) + c.get("tangents_reused", 0) for c in costs)
        same = sum(r["off"]["tangents"] == r["on"]["tangents"] for r in cells.values())
        out += ["", f"CPU with the check over without: {min(ratios):.2f}–{max(ratios):.2f}; the run with the check "
                f"assembles as many tangents as the run without in {same} of {len(cells)} cells; "
                f"{sum(c.get('factorisations_reused', 0) for c in costs)} of {checks} checks reuse Newton's "
                "factorisation (fastest of the repeats each; CPU of the solve in one process).", ""]
    return out[:-1]


def _setup(case: dict) -> str:
    g, s = case["geometry"], case["solver"]
    kind = "through" if "L" in g else "capped"
    geo = ", ".join(f"{k} = {v:g}" for k, v in g.items() if k not in ("element", "level", "d") and isinstance(v, float))
    sol = ", ".join(f"{k} = {v}" for k, v in s.items())
    return f"{kind} fiber, {geo}, alpha0 = {case['alpha0']:g}, {g['element']} level {g['level']}; {sol}"


def render_stepping(rows: dict) -> list[str]:
    """bench_stepping.py: per case and variant the iteration counts and the CPU time over the
    first variant's (same invocation)."""
    out = ["| case | variant | unknowns | steps | Newton | line-search cuts | Krylov | cut-backs | CPU s | "
           "CPU / first variant | A |", "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    notes = []
    order = ["residual", "energy", "energy+stability"]   # bench_stepping's VARIANTS (the records sort keys)
    for name, case in rows.items():
        vs = dict(sorted(case["rows"].items(), key=lambda kv: (order.index(kv[0]) if kv[0] in order else len(order),
                                                                kv[0])))
        base = next(iter(vs.values()))["time"]
        for v, r in vs.items():
            n = {k: "–" if r.get(k) is None else r[k] for k in ("newton", "line_search_cuts", "krylov", "cutbacks")}
            out.append(f"| {name} | {v}{' (failed)' if r.get('error') else ''} | {r.get('n_unknowns') or '–'} | "
                       f"{r['steps']} | {n['newton']} | {n['line_search_cuts']} | {n['krylov']} | {n['cutbacks']} | "
                       f"{r['time']:.2f} | {r['time'] / base:.2f} | {_f(r.get('A'), 10)} |")
        notes.append(f"`{name}`: {_setup(case)}")
        if "energy" in vs and "residual" in vs and not vs["energy"].get("error") and not vs["residual"].get("error"):
            e, r = vs["energy"], vs["residual"]
            dA = abs(e["A"] - r["A"]) if e.get("A") is not None and r.get("A") is not None else None
            notes[-1] += (f". Energy rule against residual rule: Newton {r['newton']} → {e['newton']}, cuts "
                          f"{r['line_search_cuts']} → {e['line_search_cuts']}, cut-backs {r['cutbacks']} → {e['cutbacks']}, "
                          f"CPU × {e['time'] / r['time']:.2f}" + (f", abs(ΔA) {dA:.1e}" if dA is not None else ""))
    return out + [""] + [f"- {t}." for t in notes]


_STARTUP = {"shipped": "the point as shipped (VTU per step, error estimate)", "no_vtu": 'output_steps = "none"',
            "no_estimate": 'error_estimate = "none"', "bare": "both", "shipped_3d": 'as shipped, reduction = "none" (3-D)',
            "baseline": "as shipped, on the --baseline tree", "version": "`gelkit --version`",
            "imports": "the imports alone", "python": "an empty interpreter"}


def render_startup(data: dict) -> list[str]:
    """bench_startup.py: each variant's process (mean wall, mean and fastest CPU, CPU over
    shipped's), then the solves alone reduced and in 3-D."""
    v = {k: data["variants"][k] for k in [*_STARTUP, *sorted(data["variants"])] if k in data["variants"]}
    ref = v["shipped"]["cpu_mean"]
    out = [f"| process (runs per variant: {data['repeat']}, round-robin) | wall mean s | CPU mean s | CPU min s | CPU / shipped |",
           "| --- | ---: | ---: | ---: | ---: |"]
    out += [f"| {name}: {_STARTUP.get(name, name)} | {r['wall_mean']:.2f} | {r['cpu_mean']:.2f} | {r['cpu_min']:.2f} | "
            f"{r['cpu_mean'] / ref:.2f} |" for name, r in v.items()]
    out += ["", f"The imports are {v['imports']['cpu_mean'] / ref:.2f} of the shipped point's CPU time; the "
            f"rest ({ref - v['imports']['cpu_mean']:.2f} s) is mesh, solves, error estimate and output. "
            + (f"Solved in 3-D the point costs {v['shipped_3d']['cpu_mean'] / ref:.2f} × the reduced one."
               if "shipped_3d" in v else "")
            + (" Every process reads its modules' bytecode from a cache filled by an untimed first run, "
               "as an installed gelkit does." if data.get("bytecode_cache") else "")]
    sv = data.get("solves") or []
    if sv:
        out += ["", "| solve alone (estimate off, no output) | solved as | unknowns | CPU s (fastest) | α⊥ |",
                "| --- | --- | ---: | ---: | ---: |"]
        out += [f"| level {r['level']}, reduction = \"{r['reduction']}\" | "
                f"{'3-D' if r['solved_as'] == 'none' else r['solved_as']} | {r['unknowns']} | "
                f"{r['cpu']:.2f} | {r['alpha_perp']:.9f} |" for r in sv]
        by = {(r["level"], r["reduction"]): r for r in sv}
        out += ["", "Reduced over 3-D CPU time: " + "; ".join(
            f"level {lv} {by[lv, 'auto']['cpu'] / by[lv, 'none']['cpu']:.2f} "
            f"(abs(Δα⊥) {abs(by[lv, 'auto']['alpha_perp'] - by[lv, 'none']['alpha_perp']):.1e})"
            for lv in sorted({r['level'] for r in sv}) if (lv, "auto") in by and (lv, "none") in by) + "."]
    return out


def render_unstable(rows: list[dict]) -> list[str]:
    """bench_unstable_paths.py: the onset per path, element, problem and level; the perturbed runs'
    branch, d2W/dJ2 at the perturbed states and mesh-dependence verdict."""
    out = ["| path | element | problem | level | unknowns | stability | last stable χ | first unstable χ | "
           "negative eigenvalues | α⊥ at the end | CPU s |", "| --- | --- | --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        if r["on_unstable"] != "warn":
            continue
        lost = r["chi_unstable"] is not None
        out.append(f"| {r['path']} | hex27 {'full' if r['formulation'] == 'full' else 'Q2/P1'} | "
                   f"{'3-D' if r['solved_as'] == 'none' else r['solved_as']} | "
                   f"{r['level']} | {r['unknowns']} | {'loses stability' if lost else 'stable along the whole path'} | "
                   f"{_f(r['chi_stable'], 6) if lost else '–'} | {_f(r['chi_unstable'], 6) if lost else '–'} | "
                   f"{r['negative'] if lost else '–'} | {r['alpha_perp']:.7f} | {r['cpu']:.1f} |")
    out += ["", "| perturb run (hex27 full, 3-D, level 0) | perturbed states (χ) | d2W/dJ2 at their Gauss points | "
            "non-convex / non-elliptic points | followed branch below the unstable state (relative energy) | "
            "α⊥ at the end ± estimate | lower-energy branch |", "| --- | --- | --- | --- | ---: | ---: | --- |"]
    for r in rows:
        if r["on_unstable"] != "perturb":
            continue
        p, m, b, md = r.get("perturbed") or {}, r.get("material") or {}, r.get("branch") or {}, r.get("mesh_dependence") or {}
        out.append(f"| {r['path']} | {p.get('reports', 0)} ({_f(p.get('chi_first'), 5)} – {_f(p.get('chi_last'), 5)}) | "
                   f"{_e(m.get('min_d2W_dJ2'))} – {_e(m.get('max_d2W_dJ2'))} ({m.get('gauss_points', 0)} points) | "
                   f"{m.get('nonconvex_points', '–')} / {m.get('nonelliptic_points', '–')} | "
                   f"{_e(b.get('relative')) if b else 'none followed'} | "
                   f"{r['alpha_perp']:.7f} ± {_e(r['err_alpha_perp'])} | {md.get('verdict', '–')}: "
                   f"{'; '.join(md.get('reasons') or md.get('evidence') or [])} |")
    moves = []
    for path in dict.fromkeys(r["path"] for r in rows):
        on = [(r["level"], r["chi_unstable"]) for r in rows if r["path"] == path and r["on_unstable"] == "warn"
              and r["formulation"] == "full" and r["solved_as"] == "none"]
        if len(on) >= 2:
            moves.append(f"{path}: " + ", ".join(f"level {lv} {_f(c, 6) if c is not None else 'stable'}" for lv, c in on))
    if moves:
        out += ["", "First unstable χ of full hex27 in 3-D per level: " + "; ".join(moves) + "."]
    ends = []
    for r in rows:   # the perturbed branch's final alpha_perp against the finest mixed run's
        mixed = [m for m in rows if m["path"] == r["path"] and m["formulation"] == "mixed" and m["on_unstable"] == "warn"]
        if r["on_unstable"] != "perturb" or not mixed or not _num(r.get("err_alpha_perp")):
            continue
        m = max(mixed, key=lambda m: m["unknowns"])
        d = abs(r["alpha_perp"] - m["alpha_perp"])
        ends.append(f"{r['path']}: abs(α⊥ − α⊥ of hex27 Q2/P1 level {m['level']}) = {d:.1e}, "
                    f"{'within' if d <= r['err_alpha_perp'] else 'beyond'} the perturb run's estimate "
                    f"{r['err_alpha_perp']:.1e}")
    if ends:
        out += ["", "The perturbed branch's end: " + "; ".join(ends) + "."]
    return out


STUDY_RENDER = {"amg_scaling": render_scaling, "error_honesty": render_honesty, "error_tol": render_tol, "error_cost": render_cost,
                "linear_speed": render_linear_speed, "linear_auto": render_auto,
                "stability_cost": render_stability_cost, "stepping": render_stepping, "startup": render_startup,
                "unstable_paths": render_unstable}


def render_packing_through(rec: dict) -> list[str]:
    """Square against hexagonal through-fiber packing: alpha_perp of each (fraction, packing)
    extrapolated over its refines (Richardson, observed order), and hexagonal minus square with
    the sum of both uncertainties."""
    lines = render_case(rec)[:1]
    rows = rec["numbers"].get("packing_rows") or []
    if not rows:
        return lines + ["", "(the record has no per-point rows)"]
    lines += ["", "| fiber fraction | α⊥ square | α⊥ hexagonal | hexagonal − square | ± (sum of both) | resolved | "
              "observed order (square, hexagonal) |", "| ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['fraction']:g} | {r['square']:.6f} | {r['hexagonal']:.6f} | {r['diff']:.1e} | "
                     f"{r['err']:.1e} | {'yes' if abs(r['diff']) > r['err'] else 'no'} | "
                     f"{_f(r['order_square'], 3)}, {_f(r['order_hexagonal'], 3)} |")
    return lines


def render_packing_capped(rec: dict) -> list[str]:
    """Capped fibers in packings: every point, then the stagger's and the packing's effect on A
    (differences of points of one run) against the sum of both points' error estimates."""
    lines = render_case(rec)
    pts = rec["numbers"].get("points_table") or []
    if not pts or "geometry.stagger" not in pts[0] or "geometry.fiber_fraction" in pts[0] and len(
            {p["geometry.fiber_fraction"] for p in pts}) > 1:
        return lines
    keys = rec["numbers"].get("points_keys") or list(pts[0])
    head = {"err_alpha_perp": "err_alpha_x"}   # alpha_perp is alpha_x (README: packing)
    lines += ["", "| " + " | ".join(head.get(k, k.split(".")[-1]) for k in keys) + " |", "|" + " --- |" * len(keys)]
    lines += ["| " + " | ".join(_cell(r, k) for k in keys) + " |" for r in pts]
    at = {(p["geometry.stagger"], p.get("geometry.L_over_l"), p["geometry.packing"]): p for p in pts}

    def diff(a, b):
        if a is None or b is None or a.get("err_A") is None or b.get("err_A") is None:
            return None
        return _change(a, b, "A", "err_A")

    ss = sorted({k[0] for k in at})
    out = []
    for L in sorted({k[1] for k in at if k[1] is not None}):
        for pk in ("square", "hexagonal"):
            d = diff(at.get((ss[0], L, pk)), at.get((ss[-1], L, pk)))
            if d and len(ss) > 1:
                out.append(f"L/l = {L:g}, {pk}: stagger {ss[0]:g} → {ss[-1]:g} changes A by {d}")
            curve = [at[(st, L, pk)] for st in ss if (st, L, pk) in at]
            if len(curve) > 2:
                best = max(curve, key=lambda p: p["A"])
                ahead = [p for p in curve if p is not best and best["A"] - p["A"] <= (best.get("err_A") or 0.0)
                         + (p.get("err_A") or 0.0)]
                near = ", ".join(f"{p['geometry.stagger']:g}" for p in ahead)
                out.append(f"L/l = {L:g}, {pk}: largest A {best['A']:.4f} at stagger {best['geometry.stagger']:g}"
                           + (f", within the errors of stagger {near}" if ahead else
                              ", beyond the errors of every other stagger"))
        for st in ss:
            d = diff(at.get((st, L, "square")), at.get((st, L, "hexagonal")))
            if d:
                out.append(f"L/l = {L:g}, stagger {st:g}: hexagonal − square A = {d}")
    return lines + ([""] + ["; ".join(out) + "."] if out else [])


RENDER_CASE_BLOCK = {"packing_through_fibers": render_packing_through, "packing_stagger": render_packing_capped,
                     "packing_capped_fraction": render_packing_capped}


def packing_rows(s: dict) -> list[dict]:
    """Per fiber fraction: each packing's alpha_perp extrapolated over its refines."""
    from gelkit_builtins.richardson import richardson

    ok = [r for r in s["rows"] if r.get("status") == "ok"]
    out = []
    for frac in sorted({r["geometry.fiber_fraction"] for r in ok}):
        ext = {}
        for pk in ("square", "hexagonal"):
            rs = sorted((r for r in ok if r["geometry.fiber_fraction"] == frac and r["geometry.packing"] == pk),
                        key=lambda r: r["geometry.refine"])
            if len(rs) < 2:
                break
            ext[pk] = richardson([r["alpha_perp"] for r in rs], [1 / r["geometry.refine"] for r in rs], nominal=2.0)
        if len(ext) == 2:
            out.append({"fraction": frac, "square": ext["square"]["value"], "hexagonal": ext["hexagonal"]["value"],
                        "diff": ext["hexagonal"]["value"] - ext["square"]["value"],
                        "err": ext["square"]["uncertainty"] + ext["hexagonal"]["uncertainty"],
                        "order_square": ext["square"]["order"], "order_hexagonal": ext["hexagonal"]["order"]})
    return out


def run_study(name: str, runs: Path, extra: list[str], note: str = "") -> dict:
    """Run bench study ``name`` (``STUDIES``) with ``--json`` into DIR/name.json and record it."""
    if name not in STUDIES:
        sys.exit(f"measured.py: no study {name!r}; the studies are {', '.join(sorted(STUDIES))}")
    _title, script, args = STUDIES[name]
    runs.mkdir(parents=True, exist_ok=True)
    out = runs / f"{name}.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "plugins")])}
    load0, at = os.getloadavg()[0], commit()
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run([sys.executable, str(REPO / script), *args, *extra, "--json", str(out)], cwd=REPO, env=env)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    times = {"wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
             "load": [load0, os.getloadavg()[0]], "commit": at, "restricted": note or " ".join(extra),
             "returncode": proc.returncode, "argv": [*args, *extra]}
    (runs / f"{name}.times.json").write_text(json.dumps(times))
    return study_record(name, runs)


def study_record(name: str, runs: Path) -> dict:
    """The record of study ``name`` from DIR/name.json and the times ``run`` kept beside it."""
    title, script, args = STUDIES[name]
    data, times = runs / f"{name}.json", runs / f"{name}.times.json"
    if not data.is_file():
        sys.exit(f"measured.py: {name}: no {data} (the study wrote no rows)")
    t = json.loads(times.read_text()) if times.is_file() else {}
    argv = list(t.get("argv", args))
    if argv and argv[0].endswith(".py"):   # started by hand: the script's own path
        argv = argv[1:]
    if "--json" in argv:
        i = argv.index("--json")
        argv = argv[:i] + argv[i + 2:]
    return {"study": name, "title": title, "script": script, "args": argv,
            "measured": time.strftime("%Y-%m-%d", time.gmtime(data.stat().st_mtime)),
            "machine": machine(tuple(t["load"]) if t.get("load") else None), "commit": t.get("commit") or commit(),
            "wall_s": t.get("wall_s"), "cpu_s": t.get("cpu_s"), "restricted": t.get("restricted", ""),
            "returncode": t.get("returncode", 0), "rows": json.loads(data.read_text())}


# ----------------------------------------------------------------------------- records


def machine(load: tuple[float, float] | None) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": " ".join(cpu.split()), "cores": os.cpu_count(),
            "load": None if load is None else [round(x, 1) for x in load],
            "python": platform.python_version()}


def commit() -> str:
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        # the records and the README are this script's output (an earlier run rewrote them), not code
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)bench/measured.json", ":(exclude)README.md"],
                               capture_output=True, text=True).stdout.strip()
        return head + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record(name: str, folder: Path, wall_s=None, cpu_s=None, load=None) -> dict:
    """The record of the run in ``folder``; times measured by ``run`` (kept beside the folder)
    are used when not given."""
    info = json.loads((folder / "run.json").read_text())
    at, note, reused = None, "", 0
    times = folder.with_name(f"{name}.times.json")
    if wall_s is None and times.is_file():
        t = json.loads(times.read_text())
        wall_s, cpu_s, load, at = t["wall_s"], t["cpu_s"], tuple(t["load"]), t.get("commit")
        note = t.get("restricted", "")
        reused = t.get("reused_points", 0)
    info["case_name"] = name
    case = info.get("case") or {}
    return {"case": name, "title": case.get("title", name), "measured": (info.get("finished") or info.get("started") or "")[:10],
            "machine": machine(load), "commit": at or commit(), "status": info.get("status"),
            "wall_s": wall_s if wall_s is not None else _num(info.get("wall_time_s")), "cpu_s": cpu_s,
            "workers": (case.get("sweep") or {}).get("workers"), "restricted": note, "reused_points": reused,
            "numbers": numbers(info, folder)}


def restricted(text: str, grid: list[str], only_refine: list[str], settings: list[str] = ()) -> tuple[str, str]:
    """The case text with other sweep grids (``KEY=V1,V2,...``), other settings
    (``SECTION.KEY=VALUE``, TOML values) and only the refine searches of the targets
    ``only_refine``, and a note saying what was changed ("" for none)."""
    notes = []
    for g in grid:
        key, values = g.split("=", 1)
        pat = re.compile(rf'^"{re.escape(key)}"\s*=\s*\[[^\]]*\]', re.M)
        if not pat.search(text):
            sys.exit(f"measured.py: --grid {key}: the case has no sweep parameter {key}")
        text = pat.sub(f'"{key}" = [{values}]', text)
        notes.append(f"{key.split('.')[-1]} = {values.replace(',', ', ')}")
    for kv in settings:
        key, value = kv.split("=", 1)
        section, name = key.rsplit(".", 1)
        head = re.search(rf"(?m)^\[{re.escape(section)}\]\n", text)
        if head is None:
            sys.exit(f"measured.py: --set {key}: the case has no [{section}] section")
        body = re.compile(rf"(?m)^{re.escape(name)}\s*=.*\n")
        end = re.compile(r"(?m)^\[").search(text, head.end())
        stop = end.start() if end else len(text)
        seg = text[head.end():stop]
        seg = body.sub(f"{name} = {value}\n", seg) if body.search(seg) else seg.rstrip("\n") + f"\n{name} = {value}\n\n"
        text = text[:head.end()] + seg + text[stop:]
        notes.append(f"{key} = {value}")
    if only_refine:
        head, *blocks = re.split(r"(?m)^(?=\[\[?sweep\.refine\]\]?)", text)
        keep = [b for b in blocks if re.search(r'(?m)^(?:maximize|minimize)\s*=\s*"([^"]+)"', b).group(1) in only_refine]
        text = head + "".join(keep)
        notes.append("refine searches of " + ", ".join(only_refine) + " only")
    return text, "; ".join(notes)


def run(name: str, runs: Path, grid=(), only_refine=(), settings=()) -> dict:
    case = REPO / "cases" / f"{name}.toml"
    if not case.is_file():
        sys.exit(f"measured.py: no case file {case}")
    runs.mkdir(parents=True, exist_ok=True)
    text, note = restricted(case.read_text(), list(grid), list(only_refine), list(settings))
    if note:   # a restricted study: its own case file beside the run folder
        case = runs / f"{name}.toml"
        case.write_text(text)
    folder = runs / name
    reused = 0   # points an earlier, interrupted run finished: this run's times leave them out
    for rj in (folder / "points").glob("*/run.json"):
        try:
            reused += json.loads(rj.read_text()).get("status") == "ok"
        except (OSError, ValueError):
            pass
    gelkit = Path(sys.executable).with_name("gelkit")
    load0, at = os.getloadavg()[0], commit()   # the code that runs
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run([str(gelkit), "run", str(case), "--out", str(folder), "--quiet"])
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if not (folder / "run.json").is_file():
        sys.exit(f"measured.py: {name}: gelkit exited {proc.returncode} without a run.json")
    times = {"wall_s": wall, "cpu_s": cpu, "load": [load0, os.getloadavg()[0]], "commit": at,
             "restricted": note, "reused_points": reused}
    (runs / f"{name}.times.json").write_text(json.dumps(times))   # for a later `read`
    return record(name, folder)


def load_records() -> dict:
    return json.loads(RECORDS.read_text()) if RECORDS.is_file() else {}


def write(records: dict) -> None:
    RECORDS.write_text(json.dumps(records, indent=1, sort_keys=True) + "\n")
    README.write_text(rendered(README.read_text(), records))


def rendered(text: str, records: dict) -> str:
    """``text`` (the README) with the main section and every block rewritten from the records."""
    text = replace_section(text, render(records))
    for block in BLOCKS:
        text = replace_block(text, block, render_block(block, records))
    return text


def differences(text: str, records: dict) -> list[str]:
    """The sections of ``text`` that are not the render of the records (markers missing count)."""
    bad = [] if section_of(text) == render(records).strip() else ["measured"]
    for block in BLOCKS:
        b, e = markers(block)
        if text.count(b) != 1 or text.count(e) != 1 or block_of(text, block) != render_block(block, records):
            bad.append(f"measured:{block}")
    return bad


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["run", "read", "render", "check"])
    ap.add_argument("cases", nargs="*", help="case stems or bench studies (" + ", ".join(STUDIES) + ")")
    ap.add_argument("--runs", type=Path, default=REPO / "runs" / "measured")
    ap.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="run with this sweep grid instead of the case's (the record says so)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="settings",
                    help="run with this setting (a TOML value) instead of the case's (recorded)")
    ap.add_argument("--only-refine", action="append", default=[], metavar="TARGET",
                    help="keep only the case's refine searches of TARGET (e.g. A)")
    ap.add_argument("--note", default="", help="a study run with arguments: what they restrict, in words")
    a = ap.parse_args(argv)
    records = load_records()
    if a.action == "check":
        bad = differences(README.read_text(), records)
        print("README sections match bench/measured.json" if not bad else
              f"README {', '.join(bad)} differ from the render of bench/measured.json: run "
              "`python bench/measured.py render`")
        return 0 if not bad else 1
    for name in a.cases:
        if name in STUDIES:
            rec = run_study(name, a.runs, extra, a.note) if a.action == "run" else study_record(name, a.runs)
        else:
            rec = run(name, a.runs, a.grid, a.only_refine, a.settings) if a.action == "run" else record(name, a.runs / name)
        print(f"{name}: wall {_time(rec['wall_s'])}, CPU {_time(rec['cpu_s'])}", flush=True)
        stopped = rec.get("returncode", 0) < 0 or rec.get("status") in ("running", "interrupted")
        if stopped:   # killed or interrupted: its times and numbers are not the case's; keep the old record
            how = f"status {rec['status']}" if rec.get("status") else f"exit {rec.get('returncode')}"
            print(f"measured.py: {name} was stopped ({how}); its record is not written", file=sys.stderr)
            continue
        records = load_records() | {name: rec}   # another measured.py may have written meanwhile
        write(records)
    write(records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
