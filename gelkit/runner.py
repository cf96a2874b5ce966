"""Run a case: validate it, prepare the folder, run the scene (or the sweep), write run.json."""

from __future__ import annotations

import math
import traceback
from pathlib import Path

from gelkit import registry
from gelkit.case import SWEEP_KEY, Case, read_toml, validate_case
from gelkit.errors import GelkitError
from gelkit.output import RunContext, prepare_out_dir


def load_case(path: str | Path) -> Case:
    """Read and fully validate a case file; raises CaseError listing every problem."""
    return case_of(read_toml(path), str(path))


def case_of(data: dict, file: str) -> Case:
    """Validate a parsed case. For a sweep, every point is validated and the first point's
    case is returned."""
    if SWEEP_KEY in data:
        from gelkit import sweep

        spec = sweep.parse_spec(data, file)
        return sweep.validate_points(data, file, sweep.expand(spec))[0][1]
    return validate_case(data, file)


def run_case(case_file: str | Path, out: str | Path | None = None, quiet: bool = True) -> dict:
    """Validate ``case_file`` (CaseError before anything is written), then run it.

    Returns the run.json content plus ``out``. A failing scene still writes run.json with
    status "failed" and the error, keeping whatever files it finished; an interrupted sweep
    (SIGTERM, Ctrl-C) writes status "interrupted".
    """
    case_file = Path(case_file)
    data = read_toml(case_file)
    case = case_of(data, str(case_file))  # every point of a sweep is validated here
    out = Path(out) if out is not None else Path("runs") / case_file.stem
    is_sweep = SWEEP_KEY in data
    scene = case.build()  # plugins start (and a model is probed) before anything is written
    prepare_out_dir(out, str(case_file), keep=("points",) if is_sweep else ())
    resolved = case.resolved() | ({SWEEP_KEY: data[SWEEP_KEY]} if is_sweep else {})
    run = RunContext(out, case=resolved, case_file=str(case_file), quiet=quiet)
    used = _plugins_used(case)
    run.start(plugins=used)
    try:
        if is_sweep:
            summary = _sweep(data, case, case_file, out, run, quiet)
        else:
            summary = scene.run(run) or {}
    except GelkitError as exc:
        status = "interrupted" if hasattr(exc, "signum") else "failed"
        run.finish({}, status=status, error=str(exc), plugins=used)
        raise
    except Exception as exc:
        run.finish({}, status="failed", error="".join(traceback.format_exception(exc)), plugins=used)
        raise
    info = run.finish(summary, plugins=used)
    info["out"] = str(out)
    return info


def _sweep(data, case, case_file, out, run, quiet) -> dict:
    from gelkit import sweep

    summary = sweep.run_sweep(data, str(case_file), out, run, quiet=quiet)
    scene_cls = case.sections["scene"][1]
    plot = getattr(scene_cls, "plot_sweep", None) or sweep_plot
    fig = plot(summary["rows"], list(data[SWEEP_KEY]["parameters"]), summary["refined"])
    if fig is not None:
        run.save_figure(fig, "sweep.png")
    return summary


def sweep_plot(rows: list[dict], keys: list[str], refined: list[dict]):
    """Generic sweep figure: each numeric output against the first swept field, one line per
    value of the second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = keys[0]
    outputs = [k for k in rows[0] if k not in keys and k not in ("point", "status", "error")
               and not k.startswith("err_") and isinstance(rows[0][k], (int, float)) and not isinstance(rows[0][k], bool)][:4]
    if not outputs:
        return None
    fig, axes = plt.subplots(1, len(outputs), figsize=(4.2 * len(outputs), 3.6), squeeze=False)
    groups: dict = {}
    for row in rows:
        groups.setdefault(row.get(keys[1]) if len(keys) > 1 else None, []).append(row)
    for ax, key in zip(axes[0], outputs):
        for g, grow in groups.items():
            grow = sorted((r for r in grow if r["status"] == "ok"), key=lambda r: r[x])
            line, = ax.plot([r[x] for r in grow], [r[key] for r in grow], "o-", ms=3,
                            label=f"{keys[1]} = {g}" if g is not None else None)
            err = [(r[x], r[key], r.get(f"err_{key}")) for r in grow]  # a scene's error estimates
            err = [e for e in err if isinstance(e[2], (int, float)) and math.isfinite(e[2])]
            if err:
                ax.errorbar(*zip(*err), fmt="none", ecolor=line.get_color(), elinewidth=0.8, capsize=2)
        ax.set_xlabel(x)
        ax.set_ylabel(key)
        if len(groups) > 1:
            ax.legend(fontsize=7)
    return fig


def _plugins_used(case) -> list[dict]:
    rows = []
    for sec, (name, cls, _p) in case.sections.items():
        ep = registry.entry_points_of(sec).get(name)
        rows.append({"section": sec, "name": name, "class": f"{cls.__module__}.{cls.__qualname__}",
                     "origin": f"{ep.dist.name} {ep.dist.version}" if ep and ep.dist else "in-process"})
    return rows
