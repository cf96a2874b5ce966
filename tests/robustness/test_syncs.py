"""A run flushes its files to disk a few times per file, not per load step: the CSV and PVD that
grow by a row per step are flushed once, when the run commits, and so is every VTU file; run.json
is flushed before each of its renames, and its final version only after every file it names
(gelkit/output.py, "Syncs to disk"). Counted by replacing os.fsync and os.fdatasync."""

import json
import os

import pytest

from gelkit import output
from gelkit.output import RunContext, atomic_write, prepare_out_dir
from gelkit.runner import run_case

from ..conftest import tiny_fiber_cell

#: a tiny through-fiber cell with a fixed number of load steps (no growth of the step)
CASE = tiny_fiber_cell(scene='output_steps = "{steps}"\nerror_estimate = "none"\n') + \
    "initial_substeps = {n}\ngrowth = 1.0\n"


@pytest.fixture
def syncs(monkeypatch):
    """The paths os.fsync / os.fdatasync were called on, in order (from /proc/self/fd)."""
    if not os.path.isdir("/proc/self/fd"):
        pytest.skip("needs /proc/self/fd to name a synced descriptor")
    seen: list[str] = []
    for name in ("fsync", "fdatasync"):
        real = getattr(os, name, None)
        if real is None:
            continue

        def counted(fd, _real=real):
            seen.append(os.readlink(f"/proc/self/fd/{fd}"))
            return _real(fd)

        monkeypatch.setattr(os, name, counted)
    return seen


def _run(tmp_path, syncs, steps: str, n: int):
    folder = tmp_path / f"{steps}_{n}"
    folder.mkdir()
    (folder / "case.toml").write_text(CASE.format(steps=steps, n=n))
    syncs.clear()
    info = run_case(folder / "case.toml", out=folder / "out")
    assert info["status"] == "ok"
    record = json.loads((folder / "out" / "run.json").read_text())
    assert record["status"] == "ok" and record["files"] == info["files"]
    assert all((folder / "out" / f).is_file() for f in record["files"])
    return folder / "out", list(syncs), record


def test_syncs_grow_with_the_files_not_with_the_steps(tmp_path, syncs):
    out2, few, rec2 = _run(tmp_path, syncs, "none", 2)
    out6, many, rec6 = _run(tmp_path, syncs, "none", 6)
    rows = [len((o / "cell.csv").read_text().splitlines()) for o in (out2, out6)]
    assert rows[0] < rows[1]                  # more load steps (a CSV row each)
    assert len(many) == len(few)              # more steps, the same files: the same syncs
    assert sum(p == str(out6 / "cell.csv") for p in many) == 1   # rewritten per step, synced once
    # with a VTU file per step: one sync more per file (the CSV and PVD still once each)
    outv, vtu, recv = _run(tmp_path, syncs, "all", 6)
    n_vtu = sum(f.endswith(".vtu") for f in recv["files"])
    assert n_vtu == rows[1] - 1 > 2           # a VTU per CSV row (the header aside)
    assert len(vtu) == len(many) + n_vtu + 1 + 1    # + the VTUs, cell.pvd, the cell/ folder
    assert sum(p == str(outv / "cell.pvd") for p in vtu) == 1
    # every file, and its folder, is on disk before the final run.json is
    final = max(i for i, p in enumerate(vtu) if os.path.basename(p).startswith(".run.json."))
    for f in recv["files"]:
        assert str(outv / f) in vtu[:final], f
    assert str(outv / "cell") in vtu[:final] and str(outv) in vtu[:final]


def test_a_file_rewritten_in_a_run_is_synced_once_at_its_commit(tmp_path, syncs):
    run = RunContext(prepare_out_dir(tmp_path / "out", None))
    run.start()
    syncs.clear()
    for k in range(20):
        run.write_text("rows.csv", "x\n" + "".join(f"{i}\n" for i in range(k)))
    assert syncs == []                        # in the page cache: a crash of the process keeps it
    run.finish({})
    assert syncs.count(str(run.out / "rows.csv")) == 1
    assert (run.out / "rows.csv").read_text().count("\n") == 20
    assert json.loads((run.out / "run.json").read_text())["files"] == ["rows.csv"]


def test_a_file_outside_a_run_is_synced_before_its_rename(tmp_path, syncs):
    assert output._owner_of(tmp_path / "a.txt") is None
    atomic_write(tmp_path / "a.txt", "text\n")
    assert len(syncs) == 1 and os.path.basename(syncs[0]).startswith(".a.txt.")
    assert (tmp_path / "a.txt").read_text() == "text\n"
