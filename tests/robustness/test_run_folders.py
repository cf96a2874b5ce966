"""What ``gelkit run`` does with an output folder and what run.json says, from the command line:
gelkit clears only the files its manifest proves it wrote, refuses (exit 2, nothing touched) a
folder holding anything else, lets one run at a time write into a folder, and writes a run.json
that is strict JSON and never claims more than happened."""

import json
import os
import subprocess
import sys

import pytest

from gelkit.lock import LOCK_FILE, FolderLock


PLAIN = '[scene]\nkind = "plain"\n'


def _refused(kit, proc, out, before, *needles):
    """Exit 2, one paragraph naming ``needles``, the folder byte for byte as it was, and no
    record or lock of the refused run left in it."""
    assert proc.returncode == 2, proc.stdout + proc.stderr
    msg = proc.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg, msg
    for n in needles:
        assert n in msg, msg
    assert kit.snapshot(out) == before


# -- ownership: only what gelkit provably wrote is cleared -------------------------------------

@pytest.mark.parametrize("content", [b'{"tool": "other", "status": "ok"}\n', b""],
                         ids=["another-tools-run-json", "empty-run-json"])
def test_a_run_json_gelkit_did_not_write_is_kept(cli, kit, tmp_path, content):
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.json").write_bytes(content)
    before = kit.snapshot(out)
    proc = cli.run("run", cli.case(PLAIN), "--out", out, "-q", scenes=True)
    _refused(kit, proc, out, before, "run.json (no gelkit manifest (.gelkit-run) lists it)",
             "refusing to clear it", "nothing was deleted")


def test_a_symlinked_out_is_resolved_and_held_to_the_same_rule(cli, kit, tmp_path):
    target, link = tmp_path / "target", tmp_path / "link"
    target.mkdir()
    (target / "thesis.tex").write_text("precious")
    link.symlink_to(target)
    before = kit.snapshot(tmp_path / "target")
    case = cli.case(PLAIN)
    proc = cli.run("run", case, "--out", link, "-q", scenes=True)
    _refused(kit, proc, target, before, str(target), "thesis.tex (no gelkit manifest")
    assert link.is_symlink() and os.readlink(link) == str(target)
    # a link to a gelkit run folder: the run replaces the run at the link's target
    (target / "thesis.tex").unlink()
    for _ in range(2):
        assert cli.run("run", case, "--out", link, "-q", scenes=True).returncode == 0
    assert link.is_symlink() and sorted(p.name for p in target.iterdir()) == [
        ".gelkit-run", "note.txt", "run.json"]


def test_files_added_or_edited_in_an_old_run_folder_are_kept(cli, kit, tmp_path):
    case, out = cli.case(PLAIN), tmp_path / "o"
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    (out / "notes.txt").write_text("my notes")
    (out / "analysis").mkdir()
    (out / "analysis" / "fit.csv").write_text("a,b\n1,2\n")
    (out / "empty").mkdir()
    with open(out / "note.txt", "a") as fh:  # an edited result is the user's now
        fh.write(" and checked\n")
    before = kit.snapshot(out)
    proc = cli.run("run", case, "--out", out, "-q", scenes=True)
    _refused(kit, proc, out, before, "3 entries", "notes.txt (not written by gelkit)",
             "analysis/ (a folder gelkit did not make)",
             "note.txt (changed since gelkit wrote it)")
    # once the user moved them away, the old run is replaced; an empty folder stays as it is
    for p in ("notes.txt", "analysis/fit.csv", "note.txt"):
        (out / p).unlink()
    (out / "analysis").rmdir()
    proc = cli.run("run", case, "--out", out, "-q", scenes=True)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [".gelkit-run", "empty", "note.txt", "run.json"]


SWEEP = """
[sweep]
executor = "serial"
[sweep.parameters]
"scene.i" = [0, 1]
"""


def test_sweep_point_folders_keep_what_gelkit_did_not_write(cli, kit, tmp_path):
    sweep = PLAIN + SWEEP
    case, out = cli.case(sweep), tmp_path / "o"
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    p0, p1 = sorted(p for p in (out / "points").iterdir())
    assert kit.strict_load(p0 / "result.json")["summary"]["x"] is None  # NaN: strict JSON too
    (p0 / "mine.txt").write_text("kept")
    (out / "points" / "my_notes").mkdir()
    (out / "points" / "my_notes" / "n.txt").write_text("kept too")
    # the first point needs to run again (its result is gone): its folder holds a user file
    (p0 / "result.json").unlink()
    before = kit.snapshot(out)
    proc = cli.run("run", case, "--out", out, "-q", scenes=True)
    assert proc.returncode == 2, proc.stderr
    assert f"sweep point folder {p0.name}" in proc.stderr and "mine.txt (not written by gelkit)" in proc.stderr
    assert kit.snapshot(out) == before  # refused before anything changed
    # inputs changed: the old point folders are set aside with the user's file, byte for byte;
    # a folder that is not a point folder stays where it is
    changed = cli.case(sweep.replace("[0, 1]", "[2, 3]"), "changed.toml")
    proc = cli.run("run", changed, "--out", out, "-q", scenes=True)
    assert proc.returncode == 0, proc.stderr
    assert (out / "points" / "stale" / p0.name / "mine.txt").read_text() == "kept"
    assert (out / "points" / "my_notes" / "n.txt").read_text() == "kept too"


# -- one writer per folder ---------------------------------------------------------------------

def test_a_folder_in_use_is_refused_at_once_naming_the_holder(cli, kit, tmp_path):
    out = tmp_path / "o"
    with FolderLock.acquire(out) as lock:
        before = kit.snapshot(out)
        proc = cli.run("run", cli.case(PLAIN), "--out", out, "-q", scenes=True, timeout=60)
        _refused(kit, proc, out, before, f"in use by another gelkit run (pid {os.getpid()} on host",
                 f"started {lock.info['started']}")
    assert not (out / LOCK_FILE).exists()


GATED_SWEEP = PLAIN + """wait = true
[sweep]
workers = 2
[sweep.parameters]
"scene.i" = [0, 1, 2]
"""


def test_a_run_into_a_point_folder_of_a_running_sweep_is_refused(cli, kit, tmp_path):
    """The sweep's lock covers its point folders: a ``gelkit run --out`` into a point at work,
    into one not started yet, or into ``points/`` is refused (exit 2, naming the sweep's
    process) and writes nothing; each point folder is locked by the worker running it."""
    out = tmp_path / "o"
    sweep = cli.start("run", cli.case(GATED_SWEEP), "--out", out, "-q", scenes=True)
    busy, info = kit.wait_for(lambda: kit.run_json_with("points/*/run.json", out, "running"), 120,
                              "a point at work", sweep)
    assert (busy.parent / LOCK_FILE).is_file()  # the worker's lock on the point folder
    plain = cli.case(PLAIN, "plain.toml")
    for target in (busy.parent, out / "points" / "9-not-started", out / "points"):
        existed = target.exists()
        before = kit.snapshot(target) if existed else None
        proc = cli.run("run", plain, "--out", target, "-q", scenes=True, timeout=120)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        msg = proc.stderr.strip()
        assert "\n" not in msg and f"is inside {out}, the output folder of a gelkit run in " \
            f"progress (pid {sweep.pid} on host" in msg, msg
        if existed:  # the point at work goes on; the refused run left no file of its own
            assert not any(k.endswith("note.txt") and k not in before for k in kit.snapshot(target))
        else:
            assert not target.exists()
    cli.gate.touch()
    assert sweep.wait(timeout=120) == 0, sweep.stderr_file.read_text()
    assert kit.strict_load(out / "run.json")["status"] == "ok"
    assert not list(out.rglob(LOCK_FILE))  # every lock released


def test_a_sweep_does_not_write_into_a_point_folder_another_run_holds(cli, kit, tmp_path):
    """The other way round: a run holding a point folder (started there while no sweep ran)
    refuses the sweep that would rerun that point, and a run that would clear the whole sweep
    folder, naming its holder; nothing changes."""
    out = tmp_path / "o"
    case = cli.case(GATED_SWEEP.replace("wait = true\n", ""))
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    p0 = sorted((out / "points").iterdir())[0]
    other = cli.start("run", cli.case(PLAIN + "wait = true\n", "wait.toml"), "--out", p0, "-q",
                      scenes=True)
    kit.wait_for(lambda: kit.run_json_with("run.json", p0, "running"), 120, "the run in a point "
                 "folder at work", other)
    before = kit.snapshot(out)
    proc = cli.run("run", case, "--out", out, "-q", scenes=True, timeout=120)
    _refused(kit, proc, out, before, f"sweep point folder {p0.name}: {p0} is in use by another "
             f"gelkit run (pid {other.pid} on host")
    proc = cli.run("run", cli.case(PLAIN, "plain.toml"), "--out", out, "-q", scenes=True, timeout=120)
    _refused(kit, proc, out, before, f"points/{p0.name}/ (in use by a gelkit run in progress, pid "
             f"{other.pid} on host", "nothing was deleted")
    cli.gate.touch()
    assert other.wait(timeout=120) == 0, other.stderr_file.read_text()
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    assert [r["status"] for r in kit.strict_load(out / "run.json")["summary"]["rows"]] == ["ok"] * 3


def test_a_stale_lock_is_taken_over_with_a_note(cli, kit, tmp_path):
    out = tmp_path / "o"
    case = cli.case(PLAIN)
    assert cli.run("run", case, "--out", out, "-q", scenes=True).returncode == 0
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (out / LOCK_FILE).write_text(json.dumps({"gelkit-lock": 1, "pid": int(gone), "host": "h",
                                             "started": "2026-01-01T00:00:00+0000"}))
    proc = cli.run("run", case, "--out", out, "-q", scenes=True)
    assert proc.returncode == 0, proc.stderr
    assert (f"took over the lock of an earlier gelkit run that is no longer running (pid {gone} "
            "on host h, started 2026-01-01T00:00:00+0000)") in proc.stderr
    assert kit.strict_load(out / "run.json")["records"]["lock_taken_over"]["pid"] == int(gone)
    assert not (out / LOCK_FILE).exists()


# -- run.json is strict and true ---------------------------------------------------------------

def test_run_json_is_strict_json_and_the_headline_prints_no_nan(cli, kit, tmp_path):
    out = tmp_path / "o"
    proc = cli.run("run", cli.case(PLAIN), "--out", out, "-q", scenes=True)
    assert proc.returncode == 0, proc.stderr
    assert "nan" not in proc.stdout.lower() and "inf" not in proc.stdout.lower(), proc.stdout
    assert "x: not computed (non-finite value)" in proc.stdout, proc.stdout
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "ok" and info["summary"]["x"] is None and info["summary"]["y"] is None
    assert {"summary.x", "summary.y"} <= set(info["nonfinite"]["fields"])
    assert info["files"] == ["note.txt"]


def test_a_scene_returning_the_wrong_type_fails_cleanly(cli, kit, tmp_path):
    out = tmp_path / "o"
    proc = cli.run("run", cli.case('[scene]\nkind = "plain"\nresult = "list"\n'), "--out", out,
                   "-q", scenes=True)
    assert proc.returncode == 1, proc.stderr
    msg = proc.stderr.strip()
    assert msg.endswith("scene 'plain': run() returned list, not a dict of results; see "
                        "gelkit/interfaces.py, Scene.run"), msg
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "failed" and "returned list" in info["error"]


def test_a_map_where_nothing_could_be_computed_is_a_failure_with_reasons(cli, kit, tmp_path):
    """alpha0 = 0.05 asks every gel on the grid to contract to phi_i / alpha0^3 >= 1 (Eq. 9):
    no point exists, and the run says so instead of printing a peak of -inf."""
    out = tmp_path / "o"
    proc = cli.run("run", cli.case(kit.SMALL_MAP.replace("plot = false", "plot = false\nalpha0 = 0.05")
                                   .replace("start = 0.05", "start = 0.3")), "--out", out, "-q")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "inf" not in proc.stdout + proc.stderr and "nan" not in proc.stdout + proc.stderr
    assert ("amax-map: no point of the map could be computed (nv_vm = 0.01: 9 of 9 missing, "
            "9 'phi_f = phi_i/alpha0^3 >= 1") in proc.stderr, proc.stderr
    info = kit.strict_load(out / "run.json")
    assert info["status"] == "failed" and info["files"] == ["amax_map.csv"]
