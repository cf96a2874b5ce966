"""Running a sweep: the grid points, then the refine searches, then sweep.csv and refined.csv.

Each point's result is written as soon as it finishes (gelkit.sweep.store), so an interrupted
sweep loses nothing and a rerun skips finished points whose inputs are unchanged.
"""

from __future__ import annotations

import math
import os
import signal
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from gelkit.case import estimate, validate_case
from gelkit.errors import CaseError
from gelkit.sweep.executors import Executor, Stop, StopOnSignal, SweepInterrupted, THREAD_VARS
from gelkit.sweep.search import extremum_errors, find_extremum
from gelkit.sweep.spec import apply, expand, parse_spec, point_hash, validate_points
from gelkit.sweep.store import POINTS, REFINE, finished, set_aside


def _wait(futures: list, executor: Executor, progress) -> None:
    """Wait for futures, updating the progress bar as points finish or report steps."""
    import time

    pending = set(range(len(futures)))
    while pending:
        for i in list(pending):
            if futures[i].done():
                pending.discard(i)
                progress.advance(1)
        for name, info in executor.poll_status():
            progress.advance(0, description=f"point {name}: " + ", ".join(
                f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items()))
        if pending:
            time.sleep(0.05)


def scalars(summary: dict) -> dict[str, Any]:
    """The scalar entries of a scene summary (the CSV columns of a sweep)."""
    return {k: v for k, v in summary.items()
            if isinstance(v, (int, float, str, bool)) and not isinstance(v, dict)}


def sweep_jobs(data: dict, case_file: str, out: Path, cases: list | None = None) -> list[tuple]:
    """The grid points as (point, raw case, folder, input hash), every point validated (``cases``:
    the [(point, Case)] of a validation already made); a point folder to be run again that holds
    files gelkit did not write refuses the sweep here, before anything is written (CaseError
    naming them)."""
    if cases is None:
        cases = validate_points(data, case_file, expand(parse_spec(data, case_file)))
    jobs = []
    for i, (point, case) in enumerate(cases):
        h = point_hash(case.resolved())
        jobs.append((point, apply(data, point), Path(out) / POINTS / f"{i:04d}-{h}", h))
    _check_point_folders(jobs, case_file)
    return jobs


def run_sweep(data: dict, case_file: str, out: Path, run, quiet: bool = True,
              jobs: list[tuple] | None = None) -> dict:
    """Run every point (skipping finished ones), refine, write sweep.csv and a figure.
    ``jobs``: :func:`sweep_jobs` of this sweep, if the caller has them already."""
    spec = parse_spec(data, case_file)
    jobs = sweep_jobs(data, case_file, out) if jobs is None else jobs
    pdir = run.mkdir(POINTS)
    set_aside(pdir, {j[2].name for j in jobs}, run, refine=False)
    try:
        rows, refined, used = _run_all(spec, data, case_file, jobs, pdir, run)
    except Stop as stop:
        raise _interrupted(stop.signum, jobs, pdir) from None
    set_aside(pdir, used, run, refine=True)
    return write_sweep_outputs(run, spec, rows, refined)


def _check_point_folders(jobs, case_file: str) -> None:
    """A point folder to be run again that holds files gelkit did not write refuses the sweep
    (CaseError naming them), so no point fails on it later."""
    from gelkit.lock import describe_holder, held_by
    from gelkit.output import plan_clear

    problems = []
    for _p, _raw, folder, h in jobs:
        if folder.is_dir() and finished(folder, h) is None:
            holder = held_by(folder)
            if holder is not None:
                problems.append(f"sweep point folder {folder.name}: {folder} is in use by another "
                                f"gelkit run ({describe_holder(holder)}); wait for it to finish "
                                "or choose another output folder")
                continue
            plan = plan_clear(folder)
            if plan.foreign:
                problems += plan.problem(None, f"sweep point folder {folder.name}").problems
    if problems:
        raise CaseError(problems, file=case_file)


def _run_all(spec, data, case_file, jobs, pdir, run) -> tuple[list[dict], list[dict], set[str]]:
    """The grid points, then refine, with SIGTERM/SIGINT stopping everything; the executor is
    closed on the way out. Returns the rows, the extrema and the refine folders used."""
    with StopOnSignal() as guard:
        executor = guard.executor = Executor(spec)
        _record_executor(run, executor)
        try:
            records = _run_jobs(jobs, executor, case_file, run, len(jobs))
        finally:
            if executor.lost:
                run.record("sweep_workers_lost", executor.lost)
        rows = [{"point": j[2].name, **j[0], "status": r["status"], "error": r["error"] or "",
                 **scalars(r["summary"])} for j, r in zip(jobs, records)]
        if not spec.refine:
            return rows, [], set()
        try:
            return rows, *refine(spec, data, case_file, rows, executor, pdir, run)
        finally:
            if executor.lost:
                run.record("sweep_workers_lost", executor.lost)


def _record_executor(run, executor: Executor) -> None:
    info: dict[str, Any] = {"executor": executor.kind}
    if executor.kind == "processes":
        info |= {"workers": executor.workers, "thread_env": {v: os.environ.get(v) for v in THREAD_VARS}}
        run.log(f"{executor.workers} worker processes; BLAS/OpenMP threads per worker: "
                + ", ".join(f"{k}={v}" for k, v in info["thread_env"].items()))
    run.record("sweep_executor", info)


def _interrupted(signum: int, jobs: list, pdir: Path) -> SweepInterrupted:
    done = sum(finished(folder, h) is not None for _p, _raw, folder, h in jobs)
    return SweepInterrupted(f"sweep interrupted by {signal.Signals(signum).name}: {done} of "
                            f"{len(jobs)} points finished (kept in {pdir}); run the same command "
                            "again to resume", signum)


def _run_jobs(jobs, executor, case_file, run, total) -> list[dict]:
    records: list[dict | None] = [finished(folder, h) for _p, _raw, folder, h in jobs]
    todo = [k for k, r in enumerate(records) if r is None]
    skipped = total - len(todo)
    if skipped:
        run.log(f"resuming: {skipped} of {total} points already finished with the same inputs")
    run.record("sweep_points", {"total": total, "skipped": skipped, "run": len(todo)})
    todo = largest_first(todo, [jobs[k][1] for k in todo], case_file)
    with run.progress(total, "sweep") as bar:
        bar.advance(skipped)
        futures = [executor.submit(jobs[k][1], case_file, jobs[k][2]) for k in todo]
        _wait(futures, executor, bar)
    for k, fut in zip(todo, futures):
        exc = fut.exception()
        records[k] = fut.result() if exc is None else {
            "status": "failed", "error": f"{type(exc).__name__}: {exc}", "summary": {}}
    return records


def largest_first(todo: list[int], raws: list[dict], case_file: str) -> list[int]:
    """The points ``todo`` (their raw cases ``raws``) in the order they are handed to the
    workers: largest estimated solve first (:func:`gelkit.case.estimate`, unknowns, else
    bytes), so that the last points to start are small ones and no worker is left alone with a
    long point at the end; points without an estimate keep their place after the estimated
    ones, and equal sizes keep the grid's order. Results are written per point folder, so
    sweep.csv keeps the grid's order whatever the order of the runs."""
    def size(raw) -> float:
        try:
            est = estimate(validate_case(raw, case_file).sections)
        except CaseError:
            return -1.0
        if est is None:
            return -1.0
        return float(est.unknowns if est.unknowns is not None else est.bytes)

    sizes = [size(raw) for raw in raws]
    return [k for _s, _i, k in sorted(zip((-s for s in sizes), range(len(todo)), todo))]


def refine(spec, data, case_file, rows, executor, pdir, run) -> tuple[list[dict], set[str]]:
    """Bounded scalar search (:func:`gelkit.sweep.search.find_extremum`) around the best grid
    point of each group of the other fields, for every [[sweep.refine]] at once. Returns the
    extrema (``extremum`` = "max A", ...) and the names of the point folders it used."""

    used: set[str] = set()
    # one entry per point folder: its record, or the future of its run. Searches side by side
    # may ask for the same point at once (one output's maximum and another's minimum on one
    # bracket); the second waits for the first's run instead of running it again into the same folder.
    shared: dict[str, object] = {}
    value_errors: dict[tuple[str, str], float] = {}
    lock = threading.Lock()

    def evaluate(point, target):
        raw = apply(data, point)
        h = point_hash(validate_case(raw, case_file).resolved())
        folder = pdir / f"{REFINE}{h}"  # by inputs alone, so that a rerun finds it
        with lock:  # a serial executor runs the point inside submit: searches then take turns
            used.add(folder.name)
            if folder.name not in shared:
                shared[folder.name] = finished(folder, h) or executor.submit(raw, case_file, folder)
            entry = shared[folder.name]
        rec = entry if isinstance(entry, dict) else entry.result()
        val = rec["summary"].get(target) if rec["status"] == "ok" else None
        err = rec["summary"].get(f"err_{target}") if val is not None else None
        if isinstance(err, (int, float)):  # null in a record: the error was not measured
            with lock:
                value_errors[(target, folder.name)] = float(err)
        return None if val is None else float(val), folder.name

    def search(r, group, group_rows):
        target = r.maximize or r.minimize
        good = sorted((g for g in group_rows if g["status"] == "ok" and target in g),
                      key=lambda g: g[r.over])
        errs = {g[r.over]: g[f"err_{target}"] for g in good if f"err_{target}" in g}

        def f(x):
            val, name = evaluate(group | {r.over: x}, target)
            if (target, name) in value_errors:
                errs[float(x)] = value_errors[(target, name)]
            return val

        found = find_extremum([g[r.over] for g in good], [g[target] for g in good], f,
                              maximize=bool(r.maximize), xtol=r.xtol, max_evals=r.max_evals)
        if found is None:
            return None
        row = {"extremum": r.label, **group, "on_boundary": found.on_boundary, r.over: found.x,
               target: found.value, "evaluations": found.evaluations}
        if errs:  # the scene estimates its errors: the extremum's value and location carry them
            row[f"err_{target}"], row[f"err_{r.over}"] = extremum_errors(found, errs, r.xtol)
        return row if found.converged is None else row | {"converged": found.converged}

    tasks = []
    for r in spec.refine:
        others = [k for k in spec.parameters if k != r.over]
        groups: dict[tuple, list[dict]] = {}
        for row in rows:
            groups.setdefault(tuple(row[k] for k in others), []).append(row)
        tasks += [(r, dict(zip(others, key)), grp) for key, grp in groups.items()]
    with ThreadPoolExecutor(max_workers=max(1, len(tasks))) as pool:
        found = list(pool.map(lambda t: search(*t), tasks))
    return [f for f in found if f is not None], used


def write_sweep_outputs(run, spec, rows, refined) -> dict:
    from gelkit.output import csv_text

    keys = list(dict.fromkeys(k for row in rows for k in row))
    run.write_text("sweep.csv", csv_text({k: [row.get(k, "") for row in rows] for k in keys}))
    if refined:
        rk = list(dict.fromkeys(k for f in refined for k in f))
        run.write_text("refined.csv", csv_text({k: [f.get(k, "") for f in refined] for k in rk}))
    failed = [row["point"] for row in rows if row["status"] != "ok"]
    failure = None
    if failed:
        first = next(row for row in rows if row["status"] != "ok")
        failure = (f"{len(failed)} of {len(rows)} sweep points failed (first: {first['point']}: "
                   f"{first['error']}); their rows in sweep.csv say why; run the same command "
                   "again to retry them")
    return {"points": len(rows), "failed": failed, "failure": failure, "refined": refined, "rows": rows,
            "headline": {"points": f"{len(rows)} ({len(failed)} failed)"}
            | {f"extremum {i}": extremum_text(f) for i, f in enumerate(refined)}}


def extremum_text(found: dict) -> str:
    """One headline line of a refined extremum (a row of refined.csv). A value that is not a
    finite number says why: an extremum on the boundary of the swept range has no bracket, so no
    location error ("on the boundary of the range"); other missing errors were not estimated."""
    def text(k, v):
        if isinstance(v, float) and not math.isfinite(v):
            if k.startswith("err_") and found.get("on_boundary"):
                return f"{k}=none (on the boundary of the range: no bracket, not refined)"
            return f"{k}=not estimated"
        return f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}"

    return ", ".join(text(k, v) for k, v in found.items())
