"""Scene ``cell``: ``output_steps`` chooses which load steps get a VTU file; the CSV is the same."""

import csv
import subprocess
import sys

import pytest

from gelkit.output import RunContext
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.scenes.cell import CellContraction


class _Box:
    def build(self):
        return box_mesh((2, 2, 2), size=(15.0, 15.0, 15.0), fiber=(1, 1))


def _run(model, tmp_path, mode):
    run = RunContext(tmp_path / mode)
    scene = CellContraction(CellContraction.Params(name="box", output_steps=mode), model=model, geometry=_Box(),
                            solver=HexFESolver(HexFESolver.Params(linear="direct")))
    out = scene.run(run)
    rows = list(csv.DictReader(open(tmp_path / mode / "box.csv")))
    return out, rows, sorted((tmp_path / mode / "box").glob("box_*.vtu")), tmp_path / mode / "box.pvd"


def test_output_steps_all_last_none_write_every_final_or_no_vtu(model, tmp_path):
    pytest.importorskip("vtk")
    from gelkit.vtkio import read_vtu_field_data

    out_all, rows_all, vtus_all, _ = _run(model, tmp_path, "all")
    out_last, rows_last, vtus_last, pvd_last = _run(model, tmp_path, "last")
    out_none, rows_none, vtus_none, pvd_none = _run(model, tmp_path, "none")
    assert len(vtus_all) == len(rows_all) > 2
    assert len(vtus_last) == 1 and pvd_last.read_text().count("<DataSet") == 1
    assert read_vtu_field_data(vtus_last[0])["step"] == pytest.approx(len(rows_last) - 1)  # the final state
    assert vtus_none == [] and not pvd_none.exists()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "time"} for r in rows]  # noqa: E731 (wall time)
    assert strip(rows_all) == strip(rows_last) == strip(rows_none)
    assert out_all["A"] == out_last["A"] == out_none["A"]


def test_an_fe_run_without_vtu_output_does_not_import_vtk(tmp_path):
    """Start-up: a cell run with output_steps = "none" never loads vtk (nor matplotlib)."""
    code = f"""
import sys
from gelkit.output import RunContext
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.cell import CellContraction
class Box:
    def build(self):
        return box_mesh((2, 2, 2), size=(15.0, 15.0, 15.0), fiber=(1, 1))
scene = CellContraction(CellContraction.Params(name="box", output_steps="none"), model=ConstantChi(), geometry=Box(),
                        solver=HexFESolver(HexFESolver.Params(linear="direct", initial_substeps=2)))
scene.run(RunContext({str(tmp_path)!r}))
print(sorted(m for m in sys.modules if m.split(".")[0] in ("vtk", "vtkmodules", "matplotlib", "pyamg")))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
