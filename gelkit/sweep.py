"""Parameter sweeps: any case field over lists or ranges, products or zips, in parallel.

A ``[sweep]`` section names dotted case fields (``"geometry.D_over_d"``) and their values.
Every point is validated before anything runs. Points run in worker processes (default: one
per core) or on a Dask cluster; each point's result is written as soon as it finishes, in
``points/<index>-<hash>/``, so an interrupted sweep loses nothing and a rerun skips finished
points whose inputs (the hash of the point's resolved case) are unchanged. Folders of points
whose inputs changed are moved to ``points/stale/``, never deleted.
``[sweep.refine]`` then maximises (or minimises) one output over one swept field by a bounded
scalar search in each group of the other fields, starting from the best grid point; its points
are ``points/refine-<hash>/`` and are reused by a rerun too. Several searches (the maximum of A
and the minimum of alpha_perp, say) are ``[[sweep.refine]]`` tables; they run side by side.

SIGTERM or Ctrl-C (SIGINT) while a sweep runs terminates its worker processes and the status
queue's Manager and ends the run with :class:`SweepInterrupted` (one line: how many points
finished; a rerun resumes). Worker processes ignore SIGINT: Ctrl-C reaches the whole process
group, and the parent decides.

Worker processes get ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` =
cores // workers (1 at the default of one worker per core), so the workers' BLAS threads do not
oversubscribe the cores. They are set in this process's environment while the pool exists (a
spawned worker has them from its first instruction, before numpy is imported) and removed
afterwards. If the environment already sets any of the three, none is set: the user's choice wins.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import threading
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

from gelkit.errors import CaseError, GelkitError
from gelkit.schema import Range, StrictModel

POINTS = "points"
RESULT = "result.json"
STALE = "stale"
REFINE = "refine-"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class SweepInterrupted(GelkitError):
    """SIGTERM or SIGINT stopped a sweep; its finished points are kept and a rerun resumes.
    ``signum`` is the signal (the CLI exits with 128 + signum, the shell's convention)."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class _Stop(BaseException):
    """Unwinds a sweep after SIGTERM or SIGINT. A BaseException, like KeyboardInterrupt, so that
    no ``except Exception`` in a scene (serial executor) swallows it; run_sweep turns it into
    SweepInterrupted."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class Refine(StrictModel):
    """Bounded scalar search for the extremum of one output over one swept field."""

    over: str
    """the swept field to search along, e.g. "geometry.D_over_d" """
    maximize: str | None = None
    """output to maximise (a key of the scene's summary, e.g. "A")"""
    minimize: str | None = None
    """output to minimise"""
    xtol: float = Field(1e-2, gt=0)
    """absolute tolerance on the field value"""
    max_evals: int = Field(12, ge=1, le=200)
    """evaluations per group at most"""

    @property
    def label(self) -> str:
        """"max A" or "min alpha_perp": the ``extremum`` column of refined.csv."""
        return f"max {self.maximize}" if self.maximize else f"min {self.minimize}"


class SweepSpec(StrictModel):
    """The ``[sweep]`` section."""

    parameters: dict[str, list[Any] | Range]
    """dotted case field -> list of values or {start, stop, num[, log]}"""
    mode: Literal["product", "zip"] = "product"
    """product: every combination; zip: the i-th value of every field together"""
    executor: Literal["processes", "serial", "dask"] = "processes"
    """where points run: local worker processes, this process, or a Dask cluster"""
    workers: int | None = Field(None, ge=1)
    """local worker processes (default: the cores this process may use); each gets cores // workers
    BLAS/OpenMP threads unless OMP_NUM_THREADS, OPENBLAS_NUM_THREADS or MKL_NUM_THREADS is set"""
    scheduler: str | None = None
    """Dask scheduler address (tcp://host:port); none starts a LocalCluster"""
    refine: list[Refine] = []
    """bounded searches: one table [sweep.refine] or several [[sweep.refine]]"""

    @field_validator("refine", mode="before")
    @classmethod
    def _one_or_several(cls, v):
        return [v] if isinstance(v, dict) else v

    @field_validator("parameters")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise ValueError("parameters needs at least one field, e.g. \"geometry.D_over_d\" = [2, 3]")
        for key, vals in v.items():
            if key.count(".") < 1 or key.split(".")[0] not in ("scene", "model", "geometry", "solver"):
                raise ValueError(f"{key!r} must be a dotted field of a section: scene.*, model.*, "
                                 "geometry.* or solver.*")
            if isinstance(vals, list) and not vals:
                raise ValueError(f"{key!r} has an empty list of values")
        return v


def expand(spec: SweepSpec) -> list[dict[str, Any]]:
    """The points of a sweep as ``{dotted field: value}`` dicts, in order."""
    keys = list(spec.parameters)
    values = [v.values().tolist() if isinstance(v, Range) else list(v)
              for v in spec.parameters.values()]
    if spec.mode == "zip":
        lengths = {len(v) for v in values}
        if len(lengths) > 1:
            raise CaseError("sweep.mode: zip needs equally long value lists (got "
                            + ", ".join(f"{k}: {len(v)}" for k, v in zip(keys, values)) + ")")
        combos = zip(*values)
    else:
        combos = itertools.product(*values)
    return [dict(zip(keys, c)) for c in combos]


def apply(data: dict, point: dict[str, Any]) -> dict:
    """A copy of the raw case dict with the point's dotted fields set (the sweep removed)."""
    out = copy.deepcopy({k: v for k, v in data.items() if k != "sweep"})
    for key, value in point.items():
        node = out
        *path, last = key.split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def point_hash(resolved: dict) -> str:
    """Hash of a point's inputs: its resolved plugin sections (not the title or file name)."""
    inputs = {k: v for k, v in resolved.items() if k not in ("title", "description")}
    return hashlib.sha1(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()[:10]


def parse_spec(data: dict, file: str) -> SweepSpec:
    from gelkit.case import format_validation_error

    raw = data["sweep"]
    if not isinstance(raw, dict):
        raise CaseError(f"sweep: must be a table [sweep] (got {raw!r})", file=file)
    try:
        spec = SweepSpec(**raw)
    except ValidationError as exc:
        raise CaseError(format_validation_error(exc, SweepSpec, "sweep"), file=file) from None
    for r in spec.refine:
        if r.over not in spec.parameters:
            raise CaseError(f"sweep.refine.over: {r.over!r} is not a swept field; swept: "
                            + ", ".join(spec.parameters), file=file)
        if (r.maximize is None) == (r.minimize is None):
            raise CaseError("sweep.refine: give exactly one of maximize or minimize", file=file)
    return spec


def validate_points(data: dict, file: str, points: list[dict]) -> list[tuple[dict, Any]]:
    """Validate every point's case before anything runs; all problems at once."""
    from gelkit.case import validate_case

    cases, seen = [], {}  # problem text -> the points that have it, in order
    for i, point in enumerate(points):
        try:
            cases.append((point, validate_case(apply(data, point), file)))
        except CaseError as exc:
            for p in exc.problems:
                seen.setdefault(p.removeprefix(file + ": "), []).append(i)
    if seen:
        raise CaseError([f"{p} [{_which_points(at, points)}]" for p, at in seen.items()], file=file)
    return cases


def _which_points(at: list[int], points: list[dict]) -> str:
    """'sweep point 3: x = 1.0' for one point; one line for a problem that many points share."""
    if len(at) == 1:
        return f"sweep point {at[0]}: " + ", ".join(f"{k} = {v!r}" for k, v in points[at[0]].items())
    if len(at) == len(points):
        return f"every sweep point ({len(at)})"
    shown = ", ".join(map(str, at[:6])) + (f", ... ({len(at)} of {len(points)})" if len(at) > 6 else "")
    return f"sweep points {shown}"


# ------------------------------------------------------------------------ running points

def run_point(raw: dict, file: str, folder: str, status_queue=None) -> dict:
    """Run one point's case into ``folder`` (in a worker); returns its result record."""
    from gelkit.case import validate_case
    from gelkit.output import RunContext, atomic_write, json_default, prepare_out_dir

    case = validate_case(raw, file)
    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    prepare_out_dir(folder, file)
    cb = (lambda info: status_queue.put((folder.name, info))) if status_queue is not None else None
    run = RunContext(folder, case=case.resolved(), case_file=file, quiet=True, status_callback=cb)
    record = {"hash": point_hash(case.resolved()), "status": "ok", "error": None, "summary": {}}
    try:
        record["summary"] = case.build().run(run) or {}
    except GelkitError as exc:
        record.update(status="failed", error=str(exc))
    run.finish(record["summary"], status=record["status"], error=record["error"])
    atomic_write(folder / RESULT, json.dumps(record, default=json_default) + "\n")
    return record


def finished(folder: Path, h: str) -> dict | None:
    """The stored result of a point if it finished with the same inputs."""
    f = folder / RESULT
    if not f.is_file():
        return None
    try:
        rec = json.loads(f.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return rec if rec.get("hash") == h and rec.get("status") == "ok" else None


def usable_cores() -> int:
    """CPUs this process may run on (its affinity mask, e.g. under taskset or a batch scheduler's
    cgroup), falling back to the machine's count where the platform has no affinity call."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def worker_thread_env(workers: int) -> dict[str, str]:
    """BLAS/OpenMP thread variables for ``workers`` worker processes: cores // workers threads
    each (at least 1), so together they use at most the cores. Nothing when the environment
    already sets any of them (then the user decides, oversubscription included)."""
    if any(os.environ.get(v) for v in THREAD_VARS):
        return {}
    return dict.fromkeys(THREAD_VARS, str(max(1, usable_cores() // workers)))


def _init_worker() -> None:
    """Worker start-up: Ctrl-C reaches the whole process group; the parent alone handles it
    (and terminates the workers), so a worker does not die halfway through a point on its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Executor:
    """Submits run_point calls to local processes, this process, or Dask."""

    def __init__(self, spec: SweepSpec):
        self.kind, self.client, self.pool, self.queue, self.manager = spec.executor, None, None, None, None
        self.workers, self.thread_env, self.stopped = spec.workers or usable_cores(), {}, 0
        if self.kind == "processes":
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            self.manager = ctx.Manager()
            self.queue = self.manager.Queue()
            # workers are spawned lazily (on submit) and inherit the environment when they start
            self.thread_env = worker_thread_env(self.workers)
            os.environ.update(self.thread_env)
            self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                            initializer=_init_worker)
        elif self.kind == "dask":
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError:
                raise CaseError("sweep.executor: 'dask' needs dask.distributed; install the extra: "
                                "pip install -e \".[dask]\"") from None
            if spec.scheduler:
                self.client = Client(spec.scheduler)
            else:
                self.client = Client(LocalCluster(n_workers=self.workers,
                                                  threads_per_worker=1, processes=True))

    def submit(self, raw: dict, file: str, folder: Path) -> Future:
        if self.stopped:
            raise _Stop(self.stopped)
        if self.kind == "processes":
            return self.pool.submit(run_point, raw, file, str(folder), self.queue)
        if self.kind == "dask":
            return self.client.submit(run_point, raw, file, str(folder), pure=False)
        fut: Future = Future()
        try:
            fut.set_result(run_point(raw, file, str(folder)))
        except _Stop:
            raise
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            fut.set_exception(exc)
        return fut

    def poll_status(self) -> list:
        out = []
        while self.queue is not None and not self.queue.empty():
            out.append(self.queue.get_nowait())
        return out

    def stop(self, signum: int) -> None:
        """No more points; terminate the worker processes now. Safe in a signal handler: takes
        no lock (the pool sees its workers die, fails their futures and is joined by close)."""
        self.stopped = signum
        workers = getattr(self.pool, "_processes", None) or {}  # CPython's pid -> Process map
        for proc in list(workers.values()):
            proc.terminate()

    def close(self):
        """Shut everything down (pool, Manager, Dask); may be called again."""
        pool, manager, client = self.pool, self.manager, self.client
        self.pool = self.manager = self.client = self.queue = None
        try:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
            if manager is not None:
                manager.shutdown()
            if client is not None:
                cluster = client.cluster if hasattr(client, "cluster") else None
                client.close()
                if cluster is not None:
                    cluster.close()
        finally:
            for var in self.thread_env:
                os.environ.pop(var, None)
            self.thread_env = {}


class _StopOnSignal:
    """While a sweep runs (in the main thread), SIGTERM and SIGINT stop its executor (set as
    ``.executor`` once made) and raise _Stop. On exit the executor is closed and the previous
    handlers come back; a signal during closing only stops the workers and is raised after."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.executor: Executor | None = None
        self.signum, self.closing, self.old = 0, False, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, _frame):
        if self.executor is not None:
            self.executor.stop(signum)
        if not self.signum:
            self.signum = signum
            if not self.closing:
                raise _Stop(signum)

    def __exit__(self, exc_type, *_):
        self.closing = True
        try:
            if self.executor is not None:
                self.executor.close()
        finally:
            for s, handler in self.old.items():
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        if exc_type is None and self.signum:
            raise _Stop(self.signum)
        return False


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


def run_sweep(data: dict, case_file: str, out: Path, run, quiet: bool = True) -> dict:
    """Run every point (skipping finished ones), refine, write sweep.csv and a figure."""
    spec = parse_spec(data, case_file)
    cases = validate_points(data, case_file, expand(spec))
    pdir = out / POINTS
    pdir.mkdir(exist_ok=True)
    jobs = []
    for i, (point, case) in enumerate(cases):
        h = point_hash(case.resolved())
        jobs.append((point, apply(data, point), pdir / f"{i:04d}-{h}", h))
    set_aside(pdir, {j[2].name for j in jobs}, run, refine=False)
    try:
        rows, refined, used = _run_all(spec, data, case_file, jobs, pdir, run)
    except _Stop as stop:
        raise _interrupted(stop.signum, jobs, pdir) from None
    set_aside(pdir, used, run, refine=True)
    return write_sweep_outputs(run, spec, rows, refined)


def _run_all(spec, data, case_file, jobs, pdir, run) -> tuple[list[dict], list[dict], set[str]]:
    """The grid points, then refine, with SIGTERM/SIGINT stopping everything; the executor is
    closed on the way out. Returns the rows, the extrema and the refine folders used."""
    with _StopOnSignal() as guard:
        executor = guard.executor = Executor(spec)
        _record_executor(run, executor)
        records = _run_jobs(jobs, executor, case_file, run, len(jobs))
        rows = [{"point": j[2].name, **j[0], "status": r["status"], "error": r["error"] or "",
                 **scalars(r["summary"])} for j, r in zip(jobs, records)]
        if not spec.refine:
            return rows, [], set()
        return rows, *refine(spec, data, case_file, rows, executor, pdir, run)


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


def set_aside(pdir: Path, keep: set[str], run, refine: bool) -> None:
    """Move the point folders (grid, or refine-*) this sweep does not use to ``points/stale/``:
    their inputs changed (a new default, an edited case). Results are never deleted."""
    unused = [p for p in sorted(pdir.iterdir()) if p.is_dir() and p.name != STALE
              and p.name not in keep and p.name.startswith(REFINE) == refine]
    if not unused:
        return
    stale = pdir / STALE
    stale.mkdir(exist_ok=True)
    moved = [_move_into(p, stale) for p in unused]
    run.log(f"moved {len(moved)} {'refine ' if refine else ''}point folder(s) this sweep no longer "
            f"uses (inputs changed) to {stale}")
    run.record("sweep_stale", {"folder": str(stale),
                               "moved": run.records.get("sweep_stale", {}).get("moved", []) + moved})


def _move_into(folder: Path, target_dir: Path) -> str:
    """Move ``folder`` into ``target_dir`` under its name (``name.1``, ``name.2``, ... if taken)."""
    target, k = target_dir / folder.name, 0
    while target.exists():
        k += 1
        target = target_dir / f"{folder.name}.{k}"
    folder.rename(target)
    return target.name


def _run_jobs(jobs, executor, case_file, run, total) -> list[dict]:
    records: list[dict | None] = [finished(folder, h) for _p, _raw, folder, h in jobs]
    todo = [k for k, r in enumerate(records) if r is None]
    skipped = total - len(todo)
    if skipped:
        run.log(f"resuming: {skipped} of {total} points already finished with the same inputs")
    run.record("sweep_points", {"total": total, "skipped": skipped, "run": len(todo)})
    with run.progress(total, "sweep") as bar:
        bar.advance(skipped)
        futures = [executor.submit(jobs[k][1], case_file, jobs[k][2]) for k in todo]
        _wait(futures, executor, bar)
    for k, fut in zip(todo, futures):
        exc = fut.exception()
        records[k] = fut.result() if exc is None else {
            "status": "failed", "error": f"{type(exc).__name__}: {exc}", "summary": {}}
    return records


def refine(spec, data, case_file, rows, executor, pdir, run) -> tuple[list[dict], set[str]]:
    """Bounded scalar search around the best grid point of each group of the other fields, for
    every [[sweep.refine]] at once. Returns the extrema (``extremum`` = "max A", ...) and the
    names of the point folders it used."""
    from gelkit.case import validate_case

    used: set[str] = set()
    # one entry per point folder: its record, or the future of its run. Searches side by side
    # ask for the same point at once (equal brackets start at the same golden-section point);
    # the second waits for the first's run instead of running it again into the same folder.
    shared: dict[str, object] = {}
    lock = threading.Lock()

    def evaluate(point, target, sign):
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
        return math.inf if val is None else sign * float(val)

    def search(r, group, group_rows):
        import numpy as np
        from scipy.optimize import minimize_scalar

        target, sign = (r.maximize, -1.0) if r.maximize else (r.minimize, 1.0)
        head = {"extremum": r.label, **group}
        good = sorted((g for g in group_rows if g["status"] == "ok" and target in g), key=lambda g: g[r.over])
        if len(good) < 3:
            return None
        k = min(range(len(good)), key=lambda i: sign * good[i][target])
        if k in (0, len(good) - 1):
            return {**head, "on_boundary": True, r.over: good[k][r.over], target: good[k][target],
                    "evaluations": 0}
        seen = [(sign * good[k][target], good[k][r.over])]  # the grid's best point counts too

        def objective(x):
            seen.append((evaluate(group | {r.over: float(x)}, target, sign), float(x)))
            return seen[-1][0]

        with np.errstate(invalid="ignore"):  # a failed point is +inf: no parabolic step from it
            res = minimize_scalar(objective, bounds=(good[k - 1][r.over], good[k + 1][r.over]),
                                  method="bounded", options={"xatol": r.xtol, "maxiter": r.max_evals})
        best_val, best_x = min(seen)  # Brent's last iterate need not be the best one evaluated
        return {**head, "on_boundary": False, r.over: best_x, target: sign * best_val,
                "evaluations": int(res.nfev), "converged": bool(res.success)}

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
    return {"points": len(rows), "failed": failed, "refined": refined, "rows": rows,
            "headline": {"points": f"{len(rows)} ({len(failed)} failed)"}
            | {f"extremum {i}": ", ".join(f"{k}={v:.5g}" if isinstance(v, float) else f"{k}={v}"
                                          for k, v in f.items()) for i, f in enumerate(refined)}}
