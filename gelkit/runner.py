"""Run a case: validate it, lock and prepare the folder, run the scene (or the sweep), write
run.json with what happened (ok, partial, failed, interrupted)."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

from gelkit import registry
from gelkit.case import SWEEP_KEY, Case, read_toml, validate_case
from gelkit.errors import CaseError, GelkitError, Interrupted, OutputError, PluginError, Stop
from gelkit.output import RUN_FILE, RunContext, checked_summary, prepare_out_dir


def load_case(path: str | Path) -> Case:
    """Read and fully validate a case file; raises CaseError listing every problem."""
    return case_of(read_toml(path), str(path))


def case_of(data: dict, file: str) -> Case:
    """Validate a parsed case. For a sweep, every point is validated and the first point's
    case is returned."""
    return _validated(data, file)[0]


def _validated(data: dict, file: str):
    """(case, spec, points): the case; for a sweep also its spec and every point validated,
    [(point, Case)], else None, None."""
    if SWEEP_KEY in data:
        from gelkit import sweep

        spec = sweep.parse_spec(data, file)
        points = sweep.validate_points(data, file, sweep.expand(spec))
        return points[0][1], spec, points
    return validate_case(data, file), None, None


def run_case(case_file: str | Path, out: str | Path | None = None, quiet: bool = True) -> dict:
    """Validate ``case_file`` (CaseError before anything is written), lock and prepare the
    output folder, then run it.

    Returns the run.json content plus ``out``. A failing scene still writes run.json with
    status "failed" and the error, keeping whatever files it finished; SIGTERM or Ctrl-C ends
    the run with status "interrupted" (:class:`gelkit.errors.Interrupted`). A sweep whose points
    failed returns with status "partial" (some failed) or "failed" (all), ``error`` saying which.
    """
    from gelkit.lock import FolderLock

    case_file = Path(case_file)
    data = read_toml(case_file)
    case, spec, points = _validated(data, str(case_file))  # every point of a sweep, once
    out = Path(out) if out is not None else Path("runs") / case_file.stem
    is_sweep = SWEEP_KEY in data
    scene = case.build()  # plugins start (and a model is probed) before anything is written
    if is_sweep:  # an unreachable Dask scheduler is refused before any folder is touched
        from gelkit.sweep.executors import check_scheduler

        check_scheduler(spec, str(case_file))
    if out.exists() and not out.is_dir():
        raise CaseError(f"--out: {out} exists and is not a folder; choose another output folder",
                        file=str(case_file))
    with FolderLock.acquire(out.resolve(), str(case_file)) as lock:
        jobs = None
        if is_sweep:  # point folders that hold a user's files refuse the sweep before any change
            from gelkit.sweep.run import sweep_jobs

            jobs = sweep_jobs(data, str(case_file), lock.folder, points)
        folder = prepare_out_dir(lock.folder, str(case_file), keep=("points",) if is_sweep else ())
        resolved = case.resolved() | ({SWEEP_KEY: data[SWEEP_KEY]} if is_sweep else {})
        run = RunContext(folder, case=resolved, case_file=str(case_file), quiet=quiet)
        if lock.note():
            print(f"note: {lock.note()}", file=sys.stderr)
            run.record("lock_taken_over", lock.took_over)
        used = _plugins_used(case)
        with StopOnSignals() as guard:
            info = _run_recorded(run, used, lambda: checked_summary(
                _sweep(data, case, case_file, folder, run, quiet, jobs) if is_sweep
                else scene.run(run), case.sections["scene"][0]), guard)
    info["out"] = str(out)
    return info


def _run_recorded(run: RunContext, used: list[dict], body, guard) -> dict:
    """Run ``body`` between a "running" and a final run.json whatever happens; returns the
    final record."""
    try:
        run.start(plugins=used)
        summary = body()
        guard.disarm()
    except Stop as stop:
        name = signal.Signals(stop.signum).name
        exc = Interrupted(f"run interrupted by {name} after {time.perf_counter() - run.t0:.1f} s; "
                          "its finished files are kept; run the same command again to rerun it",
                          stop.signum)
        _finish_or_tell(run, "interrupted", str(exc), used, exc)
        raise exc from None
    except GelkitError as exc:
        _finish_or_tell(run, "interrupted" if isinstance(exc, Interrupted) else "failed", str(exc),
                        used, exc)
        raise
    except Exception as exc:  # a plugin's bug: one paragraph for the user, the traceback recorded
        trace = "".join(traceback.format_exception(exc))
        err = PluginError(f"the run failed with an unexpected error in a plugin or in gelkit: "
                          f"{type(exc).__name__}: {exc} (the traceback is in run.json)")
        _finish_or_tell(run, "failed", trace, used, err)
        raise err from exc
    status, error = "ok", None
    failed = summary.get("failed") if isinstance(summary.get("failed"), list) else []
    if failed:  # a sweep: what was lost, said in the status and the error
        status = "failed" if len(failed) == summary.get("points") else "partial"
        error = summary.get("failure") or f"{len(failed)} of {summary.get('points')} points failed"
    info = run.finish(summary, status=status, error=error, plugins=used)
    if run.record_error:
        raise OutputError(f"the run finished but its record could not be written: "
                          f"{run.record_error}")
    return info


def _finish_or_tell(run, status, error, used, exc: BaseException) -> None:
    """Write the final record; if it cannot be written, say so in the error the user sees."""
    run.finish({}, status=status, error=error, plugins=used)
    if run.record_error:
        exc.add_note(f"(run.json could not be written: {run.record_error}; "
                     + ("a short record says the run did not complete)" if (run.out / RUN_FILE).exists()
                        else "no record is left in the folder)"))


class StopOnSignals:
    """While a single run's scene works (main thread only), SIGTERM and SIGINT raise
    :class:`gelkit.errors.Stop` once; the previous handlers come back on exit. After ``disarm``
    (the scene is done, its record is being written) a signal no longer stops the run."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.old, self.signum, self.armed = {}, 0, True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, _frame):
        if not self.signum:
            self.signum = signum
            if self.armed:
                raise Stop(signum)

    def disarm(self):
        self.armed = False

    def __exit__(self, *exc):
        for s, handler in self.old.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        return False


def _sweep(data, case, case_file, out, run, quiet, jobs) -> dict:
    from gelkit import sweep

    summary = sweep.run_sweep(data, str(case_file), out, run, quiet=quiet, jobs=jobs)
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
                     "origin": registry.origin(ep) if ep and ep.dist else "in-process"})
    return rows
