"""Crash safety of FE output: a ``gelkit run`` killed (SIGKILL) at any moment leaves complete files
or none, and the .pvd lists only complete VTU files.

Each test starts ``gelkit run`` on a small FE case in a subprocess, waits until some step files
exist (or a random time), kills it with SIGKILL and checks what is left: every VTU the .pvd lists
reads back with vtk with the full mesh and data, every CSV and JSON present parses (the CSV with
one complete row per step), and no partially written file carries a final name (temporary files are
``.NAME.gelkit-<run id>.*.part``), and the manifest proves every file the run left to be
gelkit's, so that the next run may replace them.
"""

import csv
import io
import json
import os
import random
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from gelkit.output import plan_clear

vtk = pytest.importorskip("vtk")

GELKIT = [sys.executable, "-c", "import sys; from gelkit.cli import main; sys.exit(main())"]



def crash_case(kit) -> str:
    """40 accepted steps on a small through-fiber cell (hex27 level 1, one layer): each step is
    quick, so a kill lands during a VTU, CSV or PVD write often enough."""
    return ('title = "crash-safety test: many small steps"\n'
            + kit.SLOW_FE_CASE.format(steps=40).replace('"hex8"', '"hex27"').replace("level = 0", "level = 1"))


def _start(case: Path, out: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.Popen([*GELKIT, "run", str(case), "--out", str(out), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)


def _wait_for_steps(out: Path, n: int, proc, timeout=120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if len(list((out / "cell").glob("cell_*.vtu"))) >= n or proc.poll() is not None:
            return
        time.sleep(0.02)
    raise AssertionError(f"no {n} step files after {timeout} s")


def _read_vtu(path: Path):
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


def check_run_folder(out: Path) -> dict:
    """Assert that everything with a final name in ``out`` is complete; return counts."""
    final = [p for p in out.rglob("*") if p.is_file() and not p.name.endswith(".part")]
    for p in final:  # gelkit's manifest, and the lock of a run that was killed
        assert not p.name.startswith(".") or p.name in (".gelkit-run", ".gelkit-lock"), \
            f"hidden non-temporary file {p}"
    pvd_rows = []
    pvd = out / "cell.pvd"
    if pvd.exists():
        root = ET.parse(pvd).getroot()  # a torn .pvd would not parse
        pvd_rows = [ds.attrib["file"] for ds in root.iter("DataSet")]
        assert pvd_rows == [f"cell/cell_{k:04d}.vtu" for k in range(len(pvd_rows))]
    n_cells = set()
    for rel in pvd_rows:
        path = out / rel
        assert path.is_file(), f"the .pvd lists {rel}, which does not exist"
        grid = _read_vtu(path)
        assert grid.GetNumberOfCells() > 0 and grid.GetNumberOfPoints() > 0, f"{rel} reads back empty"
        n_cells.add(grid.GetNumberOfCells())
        for name in ("polymer_fraction", "J", "cauchy_stress", "sigma_zz"):
            arr = grid.GetCellData().GetArray(name)
            assert arr is not None and arr.GetNumberOfTuples() == grid.GetNumberOfCells(), f"{rel}: {name}"
        disp = grid.GetPointData().GetArray("displacement")
        assert disp is not None and disp.GetNumberOfTuples() == grid.GetNumberOfPoints(), rel
    assert len(n_cells) <= 1
    # every VTU with a final name is complete too (one may exist that the .pvd does not list yet)
    vtus = sorted((out / "cell").glob("cell_*.vtu")) if (out / "cell").is_dir() else []
    assert len(vtus) - len(pvd_rows) in (0, 1), (len(vtus), len(pvd_rows))
    for path in vtus:
        assert _read_vtu(path).GetNumberOfCells() > 0, f"{path.name} is incomplete"
    for path in out.rglob("*.csv"):
        # complete: ends with its last row's newline, every row has the header's fields (an empty
        # field is a missing value, as the CSV writer documents, not a tear)
        text = path.read_text()
        assert text.endswith("\n"), f"{path} ends mid-row"
        header, *lines = list(csv.reader(io.StringIO(text, newline="")))
        assert lines and all(len(r) == len(header) for r in lines), f"{path}: a torn row"
    rows = []  # the per-step CSV: one full row per finished step
    if (out / "cell.csv").exists():
        with open(out / "cell.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        for r in rows:
            float(r["alpha_perp"]), float(r["stimulus"])
        assert [int(r["step"]) for r in rows] == list(range(len(rows)))
    for path in out.rglob("*.json"):
        json.loads(path.read_text())
    info = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    if info is not None:  # run.json names only files that exist
        assert all((out / f).is_file() for f in info["files"]), info["files"]
    # everything a killed run left is provably gelkit's: the next run may clear all of it
    plan = plan_clear(out)
    assert plan.foreign == [] and len(plan.files) >= len(vtus), plan
    # the CSV is written before the step's VTU: it has the same number of steps or one more
    if pvd_rows:
        assert len(rows) - len(pvd_rows) in (0, 1), (len(rows), len(pvd_rows))
    return {"pvd": len(pvd_rows), "vtu": len(vtus), "csv_rows": len(rows),
            "part": len([p for p in out.rglob("*.part")])}


@pytest.fixture
def case(tmp_path, kit):
    path = tmp_path / "crash.toml"
    path.write_text(crash_case(kit))
    return path


def test_kill_after_a_few_steps_leaves_complete_files(case, tmp_path):
    out = tmp_path / "run"
    proc = _start(case, out)
    try:
        _wait_for_steps(out, 4, proc)
    finally:
        _kill(proc)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    counts = check_run_folder(out)
    assert counts["pvd"] >= 3


def test_kill_at_random_moments_leaves_complete_files(case, tmp_path):
    """Kill one run at several random moments in a row: the folder is checked after each kill and
    the next run goes to a fresh folder. Times are drawn (seeded) over the writing phase."""
    rng = random.Random(20180314)
    results = []
    for k in range(3):
        out = tmp_path / f"run{k}"
        proc = _start(case, out)
        try:
            _wait_for_steps(out, 1, proc)  # past start-up: steps are being written
            time.sleep(rng.uniform(0.0, 2.5))
        finally:
            _kill(proc)
        results.append(check_run_folder(out))
    assert any(r["pvd"] >= 1 for r in results), results


def test_failed_run_exits_1_keeps_finished_steps_and_records_the_error(tmp_path, kit):
    """A run that cannot finish: one step over the whole path with no cut-back allowed stagnates
    (fe-notes). gelkit exits 1 with one paragraph naming step and chi; run.json says failed."""
    case = tmp_path / "fail.toml"
    case.write_text(crash_case(kit).replace("initial_substeps = 40\ngrowth = 1.0\n",
                                                  "initial_substeps = 1\nmax_cutbacks = 0\n")
                    .replace("level = 1", "level = 0"))
    out = tmp_path / "run"
    proc = subprocess.run([*GELKIT, "run", str(case), "--out", str(out), "--quiet"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    msg = proc.stderr.strip()
    assert "\n" not in msg and "Traceback" not in msg, msg
    assert "load step 1 failed" in msg and "chi = 0.543209128" in msg, msg
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and "load step 1 failed" in info["error"]
    assert info["records"]["fe"]["iterations"]["cutbacks"] == 1
    counts = check_run_folder(out)
    assert counts == {"pvd": 1, "vtu": 1, "csv_rows": 1, "part": 0}
    assert "cell/cell_0000.vtu" in info["files"]
