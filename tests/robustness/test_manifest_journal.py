"""The manifest (``.gelkit-run``) is a journal: registering a file appends one line, and the end
of the run compacts it into one. A run killed mid-append leaves a torn last line; the next run
must still clear exactly gelkit's files and refuse anything else."""

import json
import os
from pathlib import Path

import pytest

from gelkit.errors import CaseError
from gelkit import output
from gelkit.output import MANIFEST, Manifest, RunContext, amending, plan_clear, prepare_out_dir


def _killed_run(out: Path, names=("a.txt", "sub/b.txt", "c.txt"), killed=True) -> RunContext:
    """A run that wrote ``names`` and was never finished: as if killed, it leaves its journal
    open as it stands (no compaction)."""
    run = RunContext(prepare_out_dir(out, None))
    run.start()
    for n in names:
        run.write_text(n, f"content of {n}\n")
    if killed:
        output._ACTIVE.pop(run.out, None)
        os.close(run.manifest._fd)
    return run


def _lines(out: Path) -> list[str]:
    return (out / MANIFEST).read_text().split("\n")


def test_registering_a_file_appends_one_line_and_finishing_compacts(tmp_path):
    out = tmp_path / "o"
    run = _killed_run(out, ("a.txt",), killed=False)
    head = (out / MANIFEST).read_bytes()
    run.write_text("b.txt", "b\n")
    after = (out / MANIFEST).read_bytes()
    assert after.startswith(head)  # appended, not rewritten
    (line,) = after[len(head):].decode().splitlines()
    assert json.loads(line)["file"] == "b.txt"
    run.finish({})
    text = (out / MANIFEST).read_text()
    assert text.count("\n") == 1 and set(json.loads(text)["files"]) == {"a.txt", "b.txt", "run.json"}
    assert Manifest.load(out).files == json.loads(text)["files"]


def test_a_torn_last_line_is_the_file_that_never_took_its_name(tmp_path):
    """Killed while appending c.txt's line: c.txt is still its temporary file. The next run
    clears everything the run wrote, the temporary file too, and nothing is foreign."""
    out = tmp_path / "o"
    run = _killed_run(out)
    lines = _lines(out)
    assert json.loads(lines[-2])["file"] == "c.txt" and lines[-1] == ""
    torn = "\n".join(lines[:-2]) + "\n" + lines[-2][: len(lines[-2]) // 2]
    (out / MANIFEST).write_text(torn)
    os.rename(out / "c.txt", out / f"{run.manifest.temp_prefix('c.txt')}x1.part")
    m = Manifest.load(out)
    assert m is not None and set(m.files) == {"run.json", "a.txt", "sub/b.txt"} and "sub" in m.dirs
    plan = plan_clear(out)
    assert plan.foreign == []
    assert {p.relative_to(out).as_posix() for p in plan.files} == {
        "run.json", "a.txt", "sub/b.txt", MANIFEST, f"{run.manifest.temp_prefix('c.txt')}x1.part"}
    prepare_out_dir(out, None)
    assert list(out.iterdir()) == []


def test_a_file_whose_line_is_torn_is_not_proven_gelkits(tmp_path):
    out = tmp_path / "o"
    _killed_run(out)
    lines = _lines(out)
    (out / MANIFEST).write_text("\n".join(lines[:-2]) + "\n" + lines[-2][:10])
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(CaseError, match=r"c\.txt \(not written by gelkit\)"):
        prepare_out_dir(out, None)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("bad", ['{"file": "x.txt"}', "not json", '["a.txt"]'])
def test_a_complete_line_that_is_not_an_entry_makes_the_manifest_untrusted(tmp_path, bad):
    out = tmp_path / "o"
    _killed_run(out)
    lines = _lines(out)
    (out / MANIFEST).write_text("\n".join(lines[:2] + [bad] + lines[2:]))
    assert Manifest.load(out) is None
    plan = plan_clear(out)
    assert {f for f, _ in plan.foreign} >= {"a.txt", "c.txt", MANIFEST} and plan.files == []


def test_amending_a_torn_journal_compacts_it_first(tmp_path):
    out = tmp_path / "o"
    _killed_run(out)
    lines = _lines(out)
    (out / MANIFEST).write_text("\n".join(lines[:-2]) + "\n" + lines[-2][:7])
    os.unlink(out / "c.txt")
    with amending(out) as root:
        from gelkit.output import atomic_write

        atomic_write(root / "d.txt", "redrawn\n")
    m = Manifest.load(out)
    assert set(m.files) == {"run.json", "a.txt", "sub/b.txt", "d.txt"}
    assert plan_clear(out).foreign == []


def test_a_manifest_written_before_the_journal_still_loads(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "a.txt").write_text("a\n")
    from gelkit.output import file_digest

    (out / MANIFEST).write_text(json.dumps(
        {"gelkit-run": 1, "run_id": "0123456789ab", "started": "2026-01-01T00:00:00+0000",
         "files": {"a.txt": {"size": 2, "hash": file_digest(out / "a.txt")}}, "dirs": []},
        indent=1))
    assert plan_clear(out).foreign == []


def test_a_short_append_on_a_full_disk_is_cut_off_and_its_file_keeps_no_name(tmp_path, monkeypatch):
    """A full disk lets half a line through: the write fails (OutputError), the half line is
    cut off again, and the next entry is appended after a complete line."""
    from gelkit.errors import OutputError

    out = tmp_path / "o"
    run = _killed_run(out, ("a.txt",), killed=False)
    real, calls = os.write, []

    def half(fd, data):
        if fd == run.manifest._fd and not calls:
            calls.append(data)
            return real(fd, data[: len(data) // 2])
        return real(fd, data)

    monkeypatch.setattr(os, "write", half)
    with pytest.raises(OutputError, match=MANIFEST):
        run.write_text("b.txt", "b\n")
    assert calls and not (out / "b.txt").exists()
    assert (out / MANIFEST).read_text().endswith("\n")  # no torn line left behind
    run.write_text("c.txt", "c\n")
    m = Manifest.load(out)
    assert m is not None and {"a.txt", "c.txt"} <= set(m.files)
    assert plan_clear(out).foreign == []
    run.finish({})


def test_the_manifest_is_on_disk_before_the_runs_first_temporary_file(tmp_path, monkeypatch):
    """A run killed between making its first file's temporary and registering it used to leave
    a temporary that no manifest named (a sweep point killed with its parent), and the rerun
    refused the folder. Now the manifest lands first."""
    out = tmp_path / "o"
    run = RunContext(prepare_out_dir(out, None))
    seen = []
    real = output.tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        seen.append((kwargs["prefix"], (out / MANIFEST).exists()))
        return real(*args, **kwargs)

    monkeypatch.setattr(output.tempfile, "mkstemp", mkstemp)
    run.write_text("a.txt", "a\n")
    data = [exists for prefix, exists in seen if not prefix.startswith(f".{MANIFEST}.")]
    assert data == [True], seen
    assert Manifest.load(out).run_id == run.manifest.run_id


@pytest.mark.parametrize("content", ["", "header"])
def test_a_manifests_own_first_temporary_is_cleared(tmp_path, content):
    """Killed while writing its first header: the folder holds only that temporary (empty, or
    a gelkit header with the run id of its name), which the next run clears."""
    out = tmp_path / "o"
    out.mkdir()
    run_id = "0123456789ab"
    head = {"gelkit-run": 1, "run_id": run_id, "files": {}, "dirs": []}
    (out / f".{MANIFEST}.gelkit-{run_id}.k3j_x9q2.part").write_text(
        json.dumps(head) if content else "")
    assert prepare_out_dir(out, None) == out.resolve() and not any(out.iterdir())


@pytest.mark.parametrize("name, text", [
    (".run.json.gelkit-0123456789ab.k3j_x9q2.part", ""),  # not a manifest's temporary
    (f".{MANIFEST}.gelkit-0123456789ab.k3j_x9q2.part", '{"gelkit-run": 1, "run_id": "ba9876543210"}'),
    (f".{MANIFEST}.gelkit-0123456789ab.k3j_x9q2.part", "my notes"),
])
def test_a_temporary_name_alone_proves_nothing(tmp_path, name, text):
    out = tmp_path / "o"
    out.mkdir()
    (out / name).write_text(text)
    with pytest.raises(CaseError):
        prepare_out_dir(out, None)
    assert (out / name).read_text() == text
