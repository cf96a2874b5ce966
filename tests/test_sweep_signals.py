"""Sweeps in a real ``gelkit run`` subprocess with worker processes: SIGTERM and Ctrl-C stop the
workers and keep finished points; workers end with their parent even where the kernel's
parent-death signal is not there; the workers' BLAS/OpenMP threads are pinned to cores // workers.

The subprocess runs the CLI through a driver file that registers a test scene ``nap``; spawned
workers import that file too, so they know the scene. ``nap`` points with ``wait = true`` block
until a gate file exists (60 s at most), so the test decides when they finish.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

try:
    import psutil  # comes with dask[distributed] (the test extra)
except ImportError:
    psutil = None
needs_psutil = pytest.mark.skipif(psutil is None, reason="needs psutil to list child processes")

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

DRIVER = '''
import ctypes
import os
import sys
import time
from typing import ClassVar

import numpy  # noqa: F401 - loaded before any worker starts, as a user's script might

from gelkit import registry
from gelkit.schema import StrictModel

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def blas_threads():
    """Threads numpy's OpenBLAS uses (threadpoolctl if installed, else ctypes), -1 if unknown."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        pass
    else:
        return next((i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"), -1)
    if not os.path.exists("/proc/self/maps"):
        return -1
    libs = {ln.split()[-1] for ln in open("/proc/self/maps") if "openblas" in ln}
    for lib in libs:
        for sym in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_",
                    "openblas_get_num_threads"):
            fn = getattr(ctypes.CDLL(lib), sym, None)
            if fn is not None:
                return int(fn())
    return -1


class Nap:
    """Test scene: returns at once, or (wait = true) once the gate file exists."""

    requires: ClassVar[tuple[str, ...]] = ()

    class Params(StrictModel):
        i: int = 0
        wait: bool = False

    def __init__(self, params):
        self.p = params

    @staticmethod
    def plot_sweep(rows, keys, refined):  # no sweep.png: saves a second per run
        return None

    def run(self, run):
        t0 = time.monotonic()
        while self.p.wait and not os.path.exists(os.environ["NAP_GATE"]) and time.monotonic() - t0 < 60:
            time.sleep(0.02)
        return {"pid": os.getpid(), "blas_threads": blas_threads(),
                **{v: os.environ.get(v, "") for v in THREAD_VARS}}


registry.register("scene", "nap", Nap)

if __name__ == "__main__":
    from gelkit.cli import main

    sys.exit(main())
'''

CASE = """
    [scene]
    kind = "nap"
    [sweep]
    workers = 2
    mode = "zip"
    [sweep.parameters]
    "scene.i" = [0, 1, 2, 3, 4, 5]
    "scene.wait" = [false, true, true, true, true, true]
    """


@pytest.fixture
def gelkit_run(tmp_path):
    """Start ``gelkit run CASE --out OUT --quiet`` through the driver; returns the Popen. Any
    process of the run left over at the end of the test is killed."""
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    started = []

    def _start(case, out, env=None) -> subprocess.Popen:
        env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS} | (env or {})
        env["NAP_GATE"] = str(tmp_path / "gate")
        log = tmp_path / f"stderr-{len(started)}.txt"  # a file: workers left over would hold a pipe
        with open(log, "w") as err:
            proc = subprocess.Popen([sys.executable, str(driver), "run", str(case), "--out", str(out),
                                     "--quiet"], env=env, stdout=subprocess.DEVNULL, stderr=err,
                                    start_new_session=True)
        proc.stderr_file = log
        started.append(proc.pid)
        return proc

    yield _start
    for pid in started:  # the whole session: the run and whatever it started
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _alive(procs) -> list:
    """Those of ``procs`` still running (a zombie is dead: only its exit status is left)."""
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _stop(proc, sig) -> tuple[list, str]:
    """Send ``sig`` (SIGINT to the whole process group, as Ctrl-C does); returns the children
    the run had and its stderr."""
    children = psutil.Process(proc.pid).children(recursive=True)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    t0 = time.monotonic()
    while _alive(children) and time.monotonic() - t0 < 5:
        time.sleep(0.05)
    return children, proc.stderr_file.read_text()


def _first_result(out, proc):
    """The folder of the first point, once its result is written."""
    t0 = time.monotonic()
    while True:
        found = sorted((out / "points").glob("0000-*/result.json"))
        if found:
            return found[0].parent
        assert proc.poll() is None, proc.stderr_file.read_text()
        assert time.monotonic() - t0 < 60, "the first point did not finish in 60 s"
        time.sleep(0.02)


def _interrupt(gelkit_run, case, out, sig):
    """Start the sweep, send ``sig`` once the first point has finished, check that the run ends
    at once with the one-line message and leaves no process behind; returns the first point's
    folder."""
    proc = gelkit_run(case, out)
    done = _first_result(out, proc)
    children, err = _stop(proc, sig)
    assert len(children) >= 2, children  # the two workers at least
    assert not _alive(children), [p.pid for p in _alive(children)]
    assert proc.returncode == 128 + sig, (proc.returncode, err)  # 130 Ctrl-C, 143 SIGTERM
    msg = err.strip()
    assert "\n" not in msg and "Traceback" not in msg, msg
    assert f"interrupted by {sig.name}: 1 of 6 points finished" in msg and "resume" in msg, msg
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "interrupted" and "interrupted" in info["error"], info["error"]
    # the finished point is intact; the points the workers had started are not marked finished
    assert json.loads((done / "result.json").read_text())["status"] == "ok"
    with_result = [p.name for p in (out / "points").iterdir() if (p / "result.json").exists()]
    assert with_result == [done.name], with_result
    return done


@needs_psutil
def test_ctrl_c_stops_the_workers(gelkit_run, write_case, tmp_path):
    _interrupt(gelkit_run, write_case(CASE), tmp_path / "o", signal.SIGINT)


@needs_psutil
def test_sigterm_stops_the_workers_and_a_rerun_resumes(gelkit_run, write_case, tmp_path):
    case, out = write_case(CASE), tmp_path / "o"
    done = _interrupt(gelkit_run, case, out, signal.SIGTERM)
    rec = json.loads((done / "result.json").read_text())
    # a rerun (the gate open) keeps the finished point and runs the rest
    (tmp_path / "gate").touch()
    again = gelkit_run(case, out)
    assert again.wait(timeout=120) == 0, again.stderr_file.read_text()
    info = json.loads((out / "run.json").read_text())
    assert info["records"]["sweep_points"] == {"total": 6, "skipped": 1, "run": 5}
    assert json.loads((done / "result.json").read_text()) == rec


def test_workers_get_one_blas_thread_per_core(gelkit_run, write_case, tmp_path):
    """The driver imports numpy before the pool starts; the workers' OpenBLAS still uses
    cores // workers threads (1 with one worker per core), and the variables are set in them."""
    workers = 2
    case = write_case(f"""
        [scene]
        kind = "nap"
        [sweep]
        workers = {workers}
        [sweep.parameters]
        "scene.i" = [0, 1]
        """)
    proc = gelkit_run(case, tmp_path / "o")
    assert proc.wait(timeout=120) == 0, proc.stderr_file.read_text()
    info = json.loads((tmp_path / "o" / "run.json").read_text())
    expect = max(1, (os.cpu_count() or 1) // workers)
    assert info["records"]["sweep_executor"]["thread_env"] == dict.fromkeys(THREAD_VARS, str(expect))
    for row in info["summary"]["rows"]:
        assert row["pid"] != proc.pid
        assert {v: row[v] for v in THREAD_VARS} == dict.fromkeys(THREAD_VARS, str(expect)), row
        if row["blas_threads"] != -1:  # numpy's OpenBLAS found
            assert row["blas_threads"] == expect, row


WATCHED_CHILD = ('import os, time\n'
                 'from gelkit.sweep.pool import watch_parent\n'
                 'watch_parent(os.getppid(), interval=0.1, pdeathsig=False)\n'
                 'print("watching", flush=True)\n'
                 'time.sleep(60)\n')
PARENT = ("import os, subprocess, sys\n"
          f"child = subprocess.Popen([sys.executable, '-c', {WATCHED_CHILD!r}], "
          "stdout=subprocess.PIPE, text=True)\n"
          "assert child.stdout.readline().strip() == 'watching'\n"
          "print(child.pid, flush=True)\n"
          "os._exit(0)  # the parent dies without a word to its child\n")


def test_a_worker_ends_with_its_parent_without_the_kernels_help():
    """The polling watch alone (as on a platform without PR_SET_PDEATHSIG): the child of a
    parent that vanished exits within a second or so."""
    res = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=60)
    pid = int(res.stdout.split()[-1])
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5:
        try:
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            return
        if state in ("Z", "X"):
            return
        time.sleep(0.05)
    os.kill(pid, signal.SIGKILL)
    raise AssertionError("the watched process outlived its parent by 5 s")


SLOW_START = '''
import os
import sys
import time

if __name__ == "__mp_main__":  # a worker re-importing this file: hold its start-up at a gate
    open(os.environ["STARTED"], "w").write(str(os.getpid()))
    while not os.path.exists(os.environ["GATE"]):
        time.sleep(0.01)


def task(x):
    return os.getpid()


if __name__ == "__main__":
    from gelkit.sweep.pool import PointPool

    pool = PointPool(1)
    pid = pool.submit(task, 1).result(timeout=120)
    print(pid, len(pool.lost))
    pool.close()
'''


def test_ctrl_c_during_a_workers_start_up_is_ignored_by_the_worker(tmp_path):
    """A SIGINT that reaches a worker while it is still starting (importing the user's main
    module) stays pending until the worker ignores it: no KeyboardInterrupt traceback, no lost
    worker. (multiprocessing's resource tracker unblocks SIGINT in the starting thread, which
    once let a Ctrl-C kill half-started workers with a traceback.)"""
    script = tmp_path / "slow_start.py"
    script.write_text(SLOW_START)
    started, gate = tmp_path / "started", tmp_path / "gate"
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env |= {"STARTED": str(started), "GATE": str(gate)}
    err = tmp_path / "stderr.txt"
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                                stderr=fh, text=True, start_new_session=True)
    try:
        t0 = time.monotonic()
        while not (started.exists() and started.read_text()):
            assert proc.poll() is None, err.read_text()
            assert time.monotonic() - t0 < 60, "the worker did not start in 60 s"
            time.sleep(0.02)
        worker = int(started.read_text())
        os.kill(worker, signal.SIGINT)
        time.sleep(0.2)
        gate.write_text("")
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err.read_text()
    assert "Traceback" not in err.read_text(), err.read_text()
    pid, lost = out.split()
    assert int(pid) == worker and lost == "0", out
