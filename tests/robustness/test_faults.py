"""Fault injection on small FE runs from the command line: the parent of a sweep killed, one
worker killed, a single run stopped by SIGTERM or Ctrl-C, two runs into one folder, a read-only
folder and a full disk. Each test checks the exit code, the message, the processes left (none)
and what the folder holds afterwards.

The FE cell is the through-fiber cell at hex8 level 0 (a few hundred unknowns), in many small
load steps where a run has to last long enough to be hit midway. Sweeps whose workers are killed
run a test scene whose points wait for a gate file, so the test decides when they finish (the
same on an FE sweep is marked slow)."""

import os
import signal
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

vtk = pytest.importorskip("vtk")

SWEEP = """
[sweep]
workers = 2
[sweep.parameters]
"geometry.D_over_d" = [2.0, 3.0]
"""


def _no_process_left(kit, pids, within: float = 5.0) -> None:
    kit.wait_for(lambda: not [p for p in pids if kit.alive(p)], within,
                 f"the end of every process of the run ({pids})")


def _files_exist(out: Path, info: dict) -> None:
    """run.json names only files that exist; the .pvd lists only VTU files that exist."""
    missing = [f for f in info["files"] if not (out / f).is_file()]
    assert not missing, missing
    if (out / "cell.pvd").exists():
        rows = [ds.attrib["file"] for ds in ET.parse(out / "cell.pvd").getroot().iter("DataSet")]
        assert rows and all((out / r).is_file() for r in rows), rows


def _vtus(out: Path, n: int):
    return len(list((out / "cell").glob("cell_*.vtu"))) >= n if (out / "cell").is_dir() else False


# -- process lifecycle -------------------------------------------------------------------------

GATED = """
[scene]
kind = "plain"
wait = true
[sweep]
workers = 2
[sweep.parameters]
"scene.i" = [0, 1, 2]
"""


def _kill_parent_midway(cli, kit, case, out, scenes: bool):
    """SIGKILL a sweep's parent while a point is at work; every worker must end within a few
    seconds (they watch their parent)."""
    proc = cli.start("run", case, "--out", out, "--quiet", scenes=scenes)
    kit.wait_for(lambda: kit.run_json_with("points/*/run.json", out, "running"), 120,
                 "a point at work", proc)
    workers = kit.descendants(proc.pid)
    assert len(workers) >= 1, workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    _no_process_left(kit, workers)
    return proc


def test_sigkill_of_a_sweep_parent_leaves_no_worker(cli, kit, tmp_path):
    proc = _kill_parent_midway(cli, kit, cli.case(GATED), tmp_path / "o", scenes=True)
    # the rerun takes over the dead run's lock, says so, and finishes every point
    cli.gate.touch()
    again = cli.run("run", cli.case(GATED), "--out", tmp_path / "o", "--quiet", scenes=True)
    assert again.returncode == 0, again.stderr
    assert "took over the lock of an earlier gelkit run that is no longer running " \
           f"(pid {proc.pid} on host" in again.stderr, again.stderr
    info = kit.strict_load(tmp_path / "o" / "run.json")
    assert info["status"] == "ok" and [r["status"] for r in info["summary"]["rows"]] == ["ok"] * 3


@pytest.mark.slow
def test_sigkill_of_an_fe_sweep_parent_leaves_no_worker_and_a_rerun_resumes(cli, kit, tmp_path):
    case, out = cli.case(kit.SLOW_FE_CASE.format(steps=12) + SWEEP), tmp_path / "o"
    _kill_parent_midway(cli, kit, case, out, scenes=False)
    again = cli.run("run", case, "--out", out, "--quiet", timeout=600)
    assert again.returncode == 0, again.stderr
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "ok" and [r["status"] for r in info["summary"]["rows"]] == ["ok"] * 2


def test_sigkill_of_one_worker_costs_that_point_one_retry(cli, kit, tmp_path):
    """The out-of-memory killer's way: one worker SIGKILLed mid-point. The point runs again in
    a new worker, the other points are untouched, and run.json names the lost worker."""
    out = tmp_path / "o"
    proc = cli.start("run", cli.case(GATED), "--out", out, "--quiet", scenes=True)
    path, busy = kit.wait_for(lambda: kit.run_json_with("points/*/run.json", out, "running"), 120,
                              "a point at work", proc)
    assert busy["pid"] != proc.pid  # a worker's
    os.kill(busy["pid"], signal.SIGKILL)
    kit.wait_for(lambda: kit.run_json_with(f"{path.parent.name}/run.json", out / "points",
                                           "running") and
                 kit.strict_load(path)["pid"] != busy["pid"], 120, "the point's second attempt", proc)
    cli.gate.touch()
    assert proc.wait(timeout=120) == 0, proc.stderr_file.read_text()
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "ok" and [r["status"] for r in info["summary"]["rows"]] == ["ok"] * 3
    (lost,) = info["records"]["sweep_workers_lost"]
    assert lost["retried"] is True and "killed by SIGKILL" in lost["cause"], lost
    assert lost["point"] == path.parent.name
    assert kit.strict_load(path)["status"] == "ok"


def test_a_point_that_kills_its_worker_every_time_fails_alone(cli, kit, tmp_path):
    out = tmp_path / "o"
    case = cli.case(GATED.replace("wait = true", "").replace(
        '"scene.i" = [0, 1, 2]', '"scene.i" = [0, 1, 2]\n"scene.die" = [false, true, false]\n')
        .replace("[sweep]", "[sweep]\nmode = \"zip\""))
    proc = cli.run("run", case, "--out", out, "--quiet", scenes=True)
    assert proc.returncode == 1, proc.stderr
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "partial"
    assert [r["status"] for r in info["summary"]["rows"]] == ["ok", "failed", "ok"]
    bad = info["summary"]["rows"][1]
    assert bad["error"].startswith("WorkerLost: the worker process running it was killed by "
                                   "SIGKILL (as the out-of-memory killer does), on each of 2 attempts")
    assert [(w["point"], w["retried"]) for w in info["records"]["sweep_workers_lost"]] == [
        (bad["point"], True), (bad["point"], False)]
    assert proc.stderr.strip() == f"{case}: {info['error']}"
    assert info["error"].startswith(f"1 of 3 sweep points failed (first: {bad['point']}: WorkerLost")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_single_fe_run_stopped_by_a_signal_records_interrupted(cli, kit, tmp_path, sig):
    case, out = cli.case(kit.SLOW_FE_CASE.format(steps=200)), tmp_path / "o"
    proc = cli.start("run", case, "--out", out, "--quiet")
    kit.wait_for(lambda: _vtus(out, 2), 120, "two load steps written", proc)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # Ctrl-C reaches the whole process group
    else:
        os.kill(proc.pid, sig)
    assert proc.wait(timeout=60) == 128 + sig, proc.stderr_file.read_text()
    msg = proc.stderr_file.read_text().strip()
    assert "\n" not in msg and "Traceback" not in msg, msg
    assert msg.startswith(f"run interrupted by {sig.name} after ") and "run the same command" in msg
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "interrupted" and info["error"] == msg
    _files_exist(out, info)
    assert not (out / ".gelkit-lock").exists()
    if sig == signal.SIGTERM:  # the rerun replaces the interrupted run
        again = cli.run("run", cli.case(kit.FE_CASE, "fast.toml"), "--out", out, "--quiet")
        assert again.returncode == 0, again.stderr
        assert kit.strict_load(out / "run.json")["status"] == "ok"


def test_two_runs_into_one_folder_the_second_is_refused_at_once(cli, kit, tmp_path):
    case, out = cli.case(kit.SLOW_FE_CASE.format(steps=200)), tmp_path / "o"
    first = cli.start("run", case, "--out", out, "--quiet")
    kit.wait_for(lambda: _vtus(out, 1), 120, "the first run's first step", first)
    second = cli.run("run", cli.case(kit.FE_CASE, "other.toml"), "--out", out, "--quiet",
                     timeout=120)
    assert second.returncode == 2, second.stderr
    assert f"is in use by another gelkit run (pid {first.pid} on host" in second.stderr
    assert first.wait(timeout=600) == 0, first.stderr_file.read_text()
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "ok" and info["case_file"] == str(case)
    _files_exist(out, info)


# -- read-only folder and full disk --------------------------------------------------------------

@pytest.fixture
def tmpfs(tmp_path):
    """Mount a small tmpfs (as root only); yields a function remounting it read-only."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()

    def mount(size: str):
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                             capture_output=True, text=True)
        if res.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
        return mnt

    yield mount
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_read_only_folder_is_refused_and_left_as_it_was(cli, kit, tmp_path, tmpfs):
    mnt = tmpfs("1m")
    out = mnt / "o"
    case = cli.case('[scene]\nkind = "plain"\n')
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    before = kit.snapshot(out)
    subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
    for target in (out, out / "new"):
        proc = cli.run("run", case, "--out", target, "-q", scenes=True)
        assert proc.returncode == 2, proc.stderr
        assert "Read-only file system" in proc.stderr and "choose a writable output folder" in proc.stderr
        assert "Traceback" not in proc.stderr
    assert kit.snapshot(out) == before


def _pages_on_disk(folder) -> int:
    """The 4 KiB pages a tmpfs holding ``folder``'s files would use."""
    return sum(-(-p.stat().st_size // 4096) for p in folder.rglob("*") if p.is_file())


def test_a_full_disk_fails_the_run_and_leaves_no_running_record(cli, kit, tmpfs, tmp_path):
    # The disk is sized from a run of the same case on a free disk: a quarter of its files' pages
    # hold the first load steps, not the rest (the run's file sizes change with the code).
    case = cli.case(kit.FE_CASE)
    assert cli.run("run", case, "--out", tmp_path / "free", "--quiet").returncode == 0
    pages = _pages_on_disk(tmp_path / "free")
    out = tmpfs(f"{max(8, pages // 4) * 4}k") / "o"
    for attempt in range(2):  # the rerun replaces the failed run (its record is gelkit's)
        proc = cli.run("run", case, "--out", out, "--quiet")
        assert proc.returncode == 1, proc.stderr
        err = proc.stderr
        assert "cannot write" in err and "Traceback" not in err, err
        assert "run.json could not be written" in err and "No space left on device" in err, err
        if (out / "run.json").exists():
            info = kit.strict_load(out / "run.json")
            assert info["status"] == "failed" and info["complete"] is False, info
        assert not list(out.rglob("*.part")) and not (out / ".gelkit-lock").exists()
