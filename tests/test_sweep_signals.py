"""Sweeps in a real ``gelkit run`` subprocess with worker processes: the workers' BLAS/OpenMP
threads are pinned to cores // workers.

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
