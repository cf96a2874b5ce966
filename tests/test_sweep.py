"""Sweeps: expansion, validation of every point, parallel runs, resume, refine, Dask."""

import json
import os
import signal
import time
import warnings
from typing import ClassVar

import pytest

from gelkit import registry, sweep
from gelkit.errors import CaseError, ConvergenceError
from gelkit.runner import run_case
from gelkit.schema import StrictModel
from gelkit.sweep.spec import _which_points

BASE = """
    [scene]
    kind = "amax-map"
    nv_vm = [1e-2]
    phi_i = {{ start = 0.05, stop = 0.5, num = 4 }}
    eps_par = {{ start = -0.5, stop = 1.0, num = 3 }}
    plot = false
    [model]
    kind = "constant-chi"
    [sweep]
    {extra}
    [sweep.parameters]
    "scene.alpha0" = [0.7, 0.8, 0.9]
    """


def test_expand_product_and_zip():
    spec = sweep.SweepSpec(parameters={"scene.a": [1, 2], "geometry.b": {"start": 0, "stop": 1, "num": 3}})
    pts = sweep.expand(spec)
    assert len(pts) == 6 and pts[0] == {"scene.a": 1, "geometry.b": 0.0}
    z = sweep.SweepSpec(parameters={"scene.a": [1, 2], "scene.b": [3, 4]}, mode="zip")
    assert sweep.expand(z) == [{"scene.a": 1, "scene.b": 3}, {"scene.a": 2, "scene.b": 4}]


def test_every_point_is_validated_before_anything_runs(write_case, tmp_path):
    case = write_case(BASE.format(extra="").replace("[0.7, 0.8, 0.9]", "[0.7, 1.5, 2.0]"))
    with pytest.raises(CaseError) as err:
        run_case(case, out=tmp_path / "o")
    assert len(err.value.problems) == 2 and "sweep point 1" in err.value.problems[0]
    assert not (tmp_path / "o").exists()


def test_a_problem_every_point_shares_is_reported_once(write_case, tmp_path):
    """A bad key outside the swept fields fails every point the same way: one line, not one per
    point; problems that differ per point keep their own lines."""
    case = write_case(BASE.format(extra="").replace("plot = false", "plot = false\n    nope = 1")
                      .replace("[0.7, 0.8, 0.9]", "[0.7, 0.8, 1.5, 2.0]"))
    with pytest.raises(CaseError) as err:
        run_case(case, out=tmp_path / "o")
    problems = err.value.problems
    shared = [p for p in problems if "nope" in p]
    assert len(shared) == 1 and shared[0].endswith("[every sweep point (4)]"), problems
    own = [p for p in problems if "scene.alpha0:" in p]
    assert [p.split("[")[-1] for p in own] == ["sweep point 2: scene.alpha0 = 1.5]",
                                               "sweep point 3: scene.alpha0 = 2.0]"]
    assert _which_points([0, 2, 4, 5, 6, 7, 8], [{}] * 9) == "sweep points 0, 2, 4, 5, 6, 7, ... (7 of 9)"


def test_empty_values_are_refused(write_case, tmp_path):
    case = write_case(BASE.format(extra="").replace("[0.7, 0.8, 0.9]", "[]"))
    with pytest.raises(CaseError, match="empty list"):
        run_case(case, out=tmp_path / "o")


def test_parallel_sweep_writes_csv_and_resumes(write_case, tmp_path):
    case = write_case(BASE.format(extra="workers = 2"))
    out = tmp_path / "o"
    info = run_case(case, out=out)
    assert info["records"]["sweep_points"] == {"total": 3, "skipped": 0, "run": 3}
    lines = (out / "sweep.csv").read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("point,scene.alpha0,status")
    # A_max_peak against alpha0 equals the single-case value (an independent run)
    single = write_case(BASE.format(extra="").split("[sweep]")[0].replace(
        "plot = false", "plot = false\n    alpha0 = 0.8"), "single.toml")
    ref = run_case(single, out=tmp_path / "s")["summary"]["A_max_peak"]
    row = [ln for ln in lines if ",0.8," in ln][0]
    assert repr(ref) in row
    # a rerun skips finished points; a changed point reruns only that one
    info = run_case(case, out=out)
    assert info["records"]["sweep_points"]["skipped"] == 3
    case2 = write_case(BASE.format(extra="workers = 2").replace("0.9]", "0.95]"), "c2.toml")
    info = run_case(case2, out=out)
    assert info["records"]["sweep_points"] == {"total": 3, "skipped": 2, "run": 1}
    # the folder of the changed point is moved aside, not deleted
    assert len([p for p in (out / "points").iterdir() if p.name != "stale"]) == 3
    (old,) = (out / "points" / "stale").iterdir()
    assert old.name.startswith("0002-") and json.loads((old / "result.json").read_text())["status"] == "ok"


class Parabola:
    """Test scene: y = 1 - (x - x0)^2, an interior maximum at x0; z = (x - 2 x0)^2, a minimum
    at 2 x0."""

    requires: ClassVar[tuple[str, ...]] = ()

    class Params(StrictModel):
        x: float = 0.0
        x0: float = 1.234
        fail_between: tuple[float, float] | None = None  # a ConvergenceError for x inside

    def __init__(self, params):
        self.p = params

    def run(self, run):
        lo, hi = self.p.fail_between or (0.0, 0.0)
        if lo < self.p.x < hi:
            raise ConvergenceError(f"no convergence at x = {self.p.x}")
        return {"y": 1 - (self.p.x - self.p.x0) ** 2, "z": (self.p.x - 2 * self.p.x0) ** 2}


@pytest.fixture
def parabola():
    registry.register("scene", "parabola", Parabola)
    yield
    registry.unregister("scene", "parabola")


def test_refine_finds_the_interior_maximum(write_case, tmp_path, parabola):
    case = write_case("""
        [scene]
        kind = "parabola"
        [sweep]
        executor = "serial"
        [sweep.parameters]
        "scene.x" = [0.0, 0.5, 1.0, 1.5, 2.0]
        "scene.x0" = [1.234, 0.7]
        [sweep.refine]
        over = "scene.x"
        maximize = "y"
        xtol = 1e-4
        """)
    info = run_case(case, out=tmp_path / "o")
    found = {f["scene.x0"]: f["scene.x"] for f in info["summary"]["refined"]}
    assert found[1.234] == pytest.approx(1.234, abs=3e-4)
    assert found[0.7] == pytest.approx(0.7, abs=3e-4)
    assert (tmp_path / "o" / "refined.csv").is_file()


def test_dask_local_cluster_runs_the_same_sweep(write_case, tmp_path):
    pytest.importorskip("dask.distributed")
    case = write_case(BASE.format(extra='executor = "dask"\nworkers = 2'))
    info = run_case(case, out=tmp_path / "d")
    ref = run_case(write_case(BASE.format(extra='executor = "serial"'), "s.toml"), out=tmp_path / "s")
    rows_d = {r["scene.alpha0"]: r["A_max_peak"] for r in info["summary"]["rows"]}
    rows_s = {r["scene.alpha0"]: r["A_max_peak"] for r in ref["summary"]["rows"]}
    assert rows_d == rows_s
    stored = json.loads((tmp_path / "d" / "run.json").read_text())
    assert stored["status"] == "ok"


def test_a_stopped_dask_sweep_leaves_nothing_on_a_shared_scheduler():
    """After SIGTERM/Ctrl-C the points still queued on a shared cluster are dropped with the
    sweep's client (the scheduler forgets tasks no client wants), so the cluster does not go on
    computing them for nobody."""
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False) as cluster:
        ex = sweep.Executor(sweep.SweepSpec(parameters={"scene.x": [1]}, executor="dask",
                                            scheduler=cluster.scheduler_address))
        try:
            futures = [ex.client.submit(time.sleep, 0.5 + i, pure=False) for i in range(4)]
            t0 = time.monotonic()
            while len(cluster.scheduler.tasks) < 4 and time.monotonic() - t0 < 10:
                time.sleep(0.02)
            assert len(cluster.scheduler.tasks) == 4
            ex.stop(signal.SIGTERM)
        finally:
            ex.close()
        t0 = time.monotonic()
        while cluster.scheduler.tasks and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert not cluster.scheduler.tasks, list(cluster.scheduler.tasks)
        assert not any(f.status == "finished" for f in futures)


def two_searches(kind: str, xs: list[float], minimize: str, xtol: float, extra: str = "") -> str:
    """A serial sweep of scene ``kind`` over scene.x = ``xs`` (plus ``extra`` swept fields) with
    two [[sweep.refine]] searches over x: the maximum of y and the minimum of ``minimize``."""
    searches = "".join(f'[[sweep.refine]]\nover = "scene.x"\n{goal}\nxtol = {xtol}\n'
                       for goal in ('maximize = "y"', f'minimize = "{minimize}"'))
    return (f'[scene]\nkind = "{kind}"\n[sweep]\nexecutor = "serial"\n[sweep.parameters]\n'
            f'"scene.x" = {xs}\n{extra}\n{searches}')


def test_several_refine_tables_search_side_by_side(write_case, tmp_path, parabola):
    """[[sweep.refine]]: the maximum of y and the minimum of z in every group, one refined.csv
    with an ``extremum`` column naming each search."""
    case = write_case(two_searches("parabola", [0.0, 0.5, 1.0, 1.5, 2.0], "z", xtol=1e-4,
                                   extra='"scene.x0" = [0.7, 0.6]'))
    info = run_case(case, out=tmp_path / "o")
    found = {(f["extremum"], f["scene.x0"]): f["scene.x"] for f in info["summary"]["refined"]}
    assert sorted(found) == [("max y", 0.6), ("max y", 0.7), ("min z", 0.6), ("min z", 0.7)]
    for x0 in (0.6, 0.7):
        assert found["max y", x0] == pytest.approx(x0, abs=3e-4)
        assert found["min z", x0] == pytest.approx(2 * x0, abs=3e-4)
    header = (tmp_path / "o" / "refined.csv").read_text().splitlines()[0].split(",")
    assert {"extremum", "y", "z", "converged"} <= set(header)


class CountingParabola(Parabola):
    """Parabola that takes a moment and counts its runs per x; w = -y has its minimum where y
    has its maximum, so two searches for them ask for the same points at the same time."""

    runs: ClassVar[dict[float, int]] = {}

    def run(self, run):
        type(self).runs[self.p.x] = type(self).runs.get(self.p.x, 0) + 1
        time.sleep(0.05)
        out = super().run(run)
        return out | {"w": -out["y"]}


def test_searches_asking_for_one_point_run_it_once(write_case, tmp_path):
    """Two refine searches that need the same point at once share one run of it (before, both
    ran it into the same folder, and one's atomic write could lose its file to the other)."""
    registry.register("scene", "counting", CountingParabola)
    CountingParabola.runs.clear()
    try:
        case = write_case(two_searches("counting", [0.0, 1.0, 2.0], "w", xtol=1e-3))
        info = run_case(case, out=tmp_path / "o")
    finally:
        registry.unregister("scene", "counting")
    found = info["summary"]["refined"]
    assert [f["scene.x"] for f in found] == [pytest.approx(1.234, abs=2e-3)] * 2
    assert found[0]["scene.x"] == found[1]["scene.x"]
    assert max(CountingParabola.runs.values()) == 1, CountingParabola.runs


def test_refine_steps_around_failed_points_quietly(write_case, tmp_path, parabola):
    """A point that fails inside the search counts as the worst value: the search goes on, returns
    the best point that ran, and numpy's nan warnings of a parabolic step from +inf stay quiet.
    The failing band holds 1.234, the vertex of the grid's parabola and so the search's first
    evaluation."""
    case = write_case("""
        [scene]
        kind = "parabola"
        fail_between = [1.2, 1.25]
        [sweep]
        executor = "serial"
        [sweep.parameters]
        "scene.x" = [0.0, 0.5, 1.0, 1.5, 2.0]
        [sweep.refine]
        over = "scene.x"
        maximize = "y"
        xtol = 1e-3
        """)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        info = run_case(case, out=tmp_path / "o")
    (found,) = info["summary"]["refined"]
    x = found["scene.x"]
    assert abs(x - 1.234) < 0.1 and found["y"] == pytest.approx(1 - (x - 1.234) ** 2)
    failed = [json.loads(p.read_text()) for p in (tmp_path / "o" / "points").glob("refine-*/result.json")]
    assert any(r["status"] == "failed" for r in failed)  # the search did step into the band


def test_refine_never_returns_worse_than_the_best_grid_point(write_case, tmp_path, parabola):
    # with a single evaluation allowed, Brent stops early: the answer must still be the best seen
    case = write_case("""
        [scene]
        kind = "parabola"
        [sweep]
        executor = "serial"
        [sweep.parameters]
        "scene.x" = [0.0, 1.2, 2.4]
        [sweep.refine]
        over = "scene.x"
        maximize = "y"
        max_evals = 1
        """)
    info = run_case(case, out=tmp_path / "o")
    (found,) = info["summary"]["refined"]
    grid_best = max(r["y"] for r in info["summary"]["rows"])
    assert found["y"] >= grid_best and found["converged"] is False


PARABOLA_SWEEP = """
    [scene]
    kind = "parabola"
    [sweep]
    executor = "serial"
    [sweep.parameters]
    "scene.x" = [0.0, 1.0, 2.0]
    """


class ParabolaWithScale(Parabola):
    """The parabola scene after a new parameter (with a default) was added: every hash changes."""

    class Params(Parabola.Params):
        scale: float = 1.0


def test_points_whose_inputs_changed_are_moved_aside_never_deleted(write_case, tmp_path, parabola, capsys):
    case, out = write_case(PARABOLA_SWEEP), tmp_path / "o"
    points, stale = out / "points", out / "points" / "stale"
    run_case(case, out=out)
    first = {p.name: (p / "result.json").read_text() for p in points.iterdir()}
    registry.register("scene", "parabola", ParabolaWithScale)  # a new default parameter
    capsys.readouterr()
    info = run_case(case, out=out, quiet=False)
    assert info["records"]["sweep_points"]["run"] == 3
    log = capsys.readouterr().err
    assert f"moved 3 point folder(s) this sweep no longer uses (inputs changed) to {stale}" in log
    assert info["records"]["sweep_stale"] == {"folder": str(stale), "moved": sorted(first)}
    assert {p.name: (p / "result.json").read_text() for p in stale.iterdir()} == first
    # back and forth: nothing is overwritten; a name already in stale/ gets a suffix
    registry.register("scene", "parabola", Parabola)
    run_case(case, out=out)
    registry.register("scene", "parabola", ParabolaWithScale)
    info = run_case(case, out=out)
    assert sorted(info["records"]["sweep_stale"]["moved"]) == sorted(f"{n}.1" for n in first)
    assert len(list(stale.iterdir())) == 9 and all((p / "result.json").is_file() for p in stale.iterdir())
    assert len([p for p in points.iterdir() if p.name != "stale"]) == 3


def test_a_rerun_reuses_refine_points(write_case, tmp_path, parabola):
    case = write_case(PARABOLA_SWEEP.replace("[0.0, 1.0, 2.0]", "[0.0, 0.5, 1.0, 1.5, 2.0]")
                      + '"scene.x0" = [1.234, 0.7]\n[sweep.refine]\nover = "scene.x"\nmaximize = "y"\n')
    out = tmp_path / "o"
    first = run_case(case, out=out)["summary"]["refined"]

    def refine_results():
        return {p.parent.name: p.stat().st_mtime_ns for p in (out / "points").glob("refine-*/result.json")}

    before = refine_results()
    assert before
    again = run_case(case, out=out)["summary"]["refined"]
    assert again == first and refine_results() == before  # found again, not recomputed
    assert not (out / "points" / "stale").exists()
    # without [sweep.refine] its points are no longer used: moved aside
    info = run_case(write_case(PARABOLA_SWEEP.replace("[0.0, 1.0, 2.0]", "[0.0, 0.5, 1.0, 1.5, 2.0]")
                               + '"scene.x0" = [1.234, 0.7]\n', "plain.toml"), out=out)
    assert sorted(info["records"]["sweep_stale"]["moved"]) == sorted(before)


def test_worker_thread_env_leaves_a_user_setting_alone(monkeypatch):
    for var in sweep.THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    cores = sweep.usable_cores()
    assert sweep.worker_thread_env(cores) == dict.fromkeys(sweep.THREAD_VARS, "1")
    assert sweep.worker_thread_env(1) == dict.fromkeys(sweep.THREAD_VARS, str(cores))
    assert sweep.worker_thread_env(4 * cores) == dict.fromkeys(sweep.THREAD_VARS, "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert sweep.worker_thread_env(cores) == {}


def test_cores_are_the_ones_this_process_may_use(monkeypatch):
    """Under taskset or a scheduler's CPU mask the default workers and threads follow the mask,
    not the machine's core count."""
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no CPU affinity on this platform")
    for var in sweep.THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3})
    assert sweep.usable_cores() == 1
    assert sweep.worker_thread_env(1) == dict.fromkeys(sweep.THREAD_VARS, "1")
    ex = sweep.Executor(sweep.SweepSpec(parameters={"scene.x": [1]}, executor="serial"))
    assert ex.workers == 1


@pytest.mark.parametrize("user", [None, "3"])
def test_worker_processes_have_the_thread_variables(monkeypatch, user):
    """Inside a worker: the pinned values (or the user's); afterwards this process's environment
    is as before."""
    for var in sweep.THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    if user:
        monkeypatch.setenv("OMP_NUM_THREADS", user)
    before = dict(os.environ)
    ex = sweep.Executor(sweep.SweepSpec(parameters={"scene.x": [1]}, workers=1))
    try:
        seen = {v: ex.pool.submit(os.getenv, v).result(timeout=60) for v in sweep.THREAD_VARS}
    finally:
        ex.close()
    cores = str(sweep.usable_cores())
    assert seen == ({"OMP_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": None, "MKL_NUM_THREADS": None}
                    if user else dict.fromkeys(sweep.THREAD_VARS, cores))
    assert dict(os.environ) == before


class SelfTerm(Parabola):
    """Parabola that sends SIGTERM to its own process at x = 1 (behind an ``except Exception``)."""

    def run(self, run):
        if self.p.x == 1.0:
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
            except Exception:  # noqa: BLE001 - must not swallow the interrupt
                pass
        return super().run(run)


def test_sigterm_in_a_serial_sweep_stops_it_and_restores_the_handler(write_case, tmp_path):
    def outer(signum, frame):  # this test's own handler (the default one would end pytest)
        raise RuntimeError("SIGTERM reached the handler outside the sweep")

    registry.register("scene", "selfterm", SelfTerm)
    before = signal.signal(signal.SIGTERM, outer)
    try:
        case, out = write_case(PARABOLA_SWEEP.replace("parabola", "selfterm")), tmp_path / "o"
        t0 = time.monotonic()
        with pytest.raises(sweep.SweepInterrupted, match=r"SIGTERM: 1 of 3 points finished .*resume") as exc:
            run_case(case, out=out)
        assert exc.value.signum == signal.SIGTERM
        assert time.monotonic() - t0 < 4 and signal.getsignal(signal.SIGTERM) is outer
        assert [sweep.finished(p, p.name.split("-")[1]) is not None
                for p in sorted((out / "points").iterdir())] == [True, False]
        assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    finally:
        signal.signal(signal.SIGTERM, before)
        registry.unregister("scene", "selfterm")
