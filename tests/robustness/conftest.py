"""Running the installed ``gelkit`` command in a subprocess, with test scenes, and looking at
what a run left behind (files byte for byte, processes)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ..conftest import tiny_fiber_cell

_BIN = Path(sys.executable).with_name("gelkit")
GELKIT = [str(_BIN)] if _BIN.exists() else [sys.executable, "-m", "gelkit.cli"]
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

# test scenes, registered by a driver script that then runs the gelkit CLI (spawned sweep
# workers import the driver too, so they know the scenes)
DRIVER = '''
import math
import os
import signal
import sys
import time
from typing import ClassVar

from gelkit import registry
from gelkit.schema import StrictModel


class Plain:
    requires: ClassVar[tuple[str, ...]] = ()

    class Params(StrictModel):
        i: int = 0
        result: str = "nan"     # nan: a NaN and an infinity in the summary; list: a list
        die: bool = False       # SIGKILL the process running the point, every time
        wait: bool = False      # return once the file $GATE exists (60 s at most)

    def __init__(self, params):
        self.p = params

    @staticmethod
    def plot_sweep(rows, keys, refined):
        return None

    def run(self, run):
        if self.p.die:
            os.kill(os.getpid(), signal.SIGKILL)
        t0 = time.monotonic()
        while self.p.wait and not os.path.exists(os.environ["GATE"]) and time.monotonic() - t0 < 60:
            time.sleep(0.02)
        if self.p.result == "list":
            return [1, 2]
        run.write_text("note.txt", "computed")
        return {"x": math.nan, "y": -math.inf, "i": self.p.i,
                "headline": {"x": f"{math.nan}", "y": -math.inf, "i": self.p.i}}


registry.register("scene", "plain", Plain)

if __name__ == "__main__":
    from gelkit.cli import main

    sys.exit(main())
'''

FE_CASE = tiny_fiber_cell()
# the same cell in many small steps: a run long enough to be stopped midway (solved in 3-D: its
# z-invariant reduction finishes the steps before a second process has started)
SLOW_FE_CASE = FE_CASE + 'initial_substeps = {steps}\ngrowth = 1.0\nreduction = "none"\n'

SMALL_MAP = """\
[scene]
kind = "amax-map"
nv_vm = [1e-2]
phi_i = { start = 0.05, stop = 0.5, num = 3 }
eps_par = { start = -0.5, stop = 1.0, num = 3 }
plot = false
[model]
kind = "constant-chi"
"""


class Cli:
    """Runs ``gelkit`` (or the driver with the test scenes) and remembers what it started."""

    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        self.driver = tmp_path / "driver.py"
        self.driver.write_text(DRIVER)
        self.started: list[int] = []
        self.gate = tmp_path / "gate"
        self.env = {**os.environ, **THREAD_ENV, "GATE": str(self.gate)}

    def case(self, text: str, name: str = "case.toml") -> Path:
        path = self.tmp / name
        path.write_text(text)
        return path

    def argv(self, args, scenes: bool) -> list[str]:
        head = [sys.executable, str(self.driver)] if scenes else GELKIT
        return head + [str(a) for a in args]

    def run(self, *args, scenes: bool = False, timeout: float = 300) -> subprocess.CompletedProcess:
        return subprocess.run(self.argv(args, scenes), capture_output=True, text=True,
                              timeout=timeout, env=self.env)

    def start(self, *args, scenes: bool = False) -> subprocess.Popen:
        """Start in a session of its own (so the test can signal its process group); stderr
        goes to a file, so that processes left over would not hold a pipe."""
        log = self.tmp / f"stderr-{len(self.started)}.txt"
        with open(log, "w") as err:
            proc = subprocess.Popen(self.argv(args, scenes), stdout=subprocess.DEVNULL, stderr=err,
                                    env=self.env, start_new_session=True)
        proc.stderr_file = log
        self.started.append(proc.pid)
        return proc

    def cleanup(self):
        for pid in self.started:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def cli(tmp_path):
    c = Cli(tmp_path)
    yield c
    c.cleanup()


def snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every entry under ``folder`` (not following links): file bytes, link targets, folders."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if p.is_symlink():
            out[rel] = "link -> " + os.readlink(p)
        elif p.is_dir():
            out[rel] = "folder"
        else:
            out[rel] = p.read_bytes()
    return out


def strict_load(path: Path):
    """Parse JSON refusing NaN and Infinity, as a strict parser does."""
    def refuse(name):
        raise ValueError(f"{path}: {name} is not JSON")
    return json.loads(Path(path).read_text(), parse_constant=refuse)


def wait_for(predicate, timeout: float, what: str, proc=None, interval: float = 0.05):
    t0 = time.monotonic()
    while True:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {what}: "
                                 + proc.stderr_file.read_text())
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"no {what} after {timeout} s")
        time.sleep(interval)


def descendants(pid: int) -> list[int]:
    """Pids of every process descended from ``pid`` (psutil if installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        children: dict[int, list[int]] = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                children.setdefault(ppid, []).append(int(d.name))
        out, todo = [], [pid]
        while todo:
            kids = children.get(todo.pop(), [])
            out += kids
            todo += kids
        return out
    try:
        return [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def alive(pid: int) -> bool:
    """True if ``pid`` runs (a zombie, whose exit status alone is left, is not running)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return state not in ("Z", "X")


def run_json_with(folder_glob, root: Path, status: str):
    """The first run.json under ``root`` matching ``folder_glob`` with ``status``."""
    for p in sorted(root.glob(folder_glob)):
        try:
            info = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if info.get("status") == status:
            return p, info
    return None


@pytest.fixture
def kit():
    """This module: the helpers and case texts above."""
    return sys.modules[__name__]
