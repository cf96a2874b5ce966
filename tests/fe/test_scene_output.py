"""Scene ``cell`` end to end (constant chi and PEO), files written, and failures carry histories."""

import csv
import json

import pytest

from gelkit.errors import ConvergenceError
from gelkit.interfaces import CellProblem
from gelkit.output import RunContext
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.scenes.cell import CellContraction

from .conftest import ALPHA0, CHI_F, CHI_I, NV_VM, PHI_I


class _Box:
    """A geometry plugin stand-in: a no-fiber or inclusion box."""

    def __init__(self, **kw):
        self.kw = kw

    def build(self):
        return box_mesh(**self.kw)


def test_scene_writes_csv_pvd_vtu_and_records(model, tmp_path):
    vtk = pytest.importorskip("vtk")
    run = RunContext(tmp_path)
    scene = CellContraction(CellContraction.Params(name="box"), model=model,
                            geometry=_Box(n=(2, 2, 2), size=(15.0, 15.0, 15.0), fiber=(1, 1)),
                            solver=HexFESolver(HexFESolver.Params(linear="direct")))
    out = scene.run(run)
    assert scene.stimulus_path() == pytest.approx((CHI_I, CHI_F), abs=1e-12)
    assert ALPHA0 < out["alpha_par"] < 1 and out["alpha_perp"] < 1
    rows = list(csv.DictReader(open(tmp_path / "box.csv")))
    assert len(rows) == out["n_steps"] + 1
    assert float(rows[-1]["A"]) == pytest.approx(out["A"], rel=1e-9)
    assert float(rows[-1]["stimulus"]) == pytest.approx(CHI_F, abs=1e-14)
    pvd = (tmp_path / "box.pvd").read_text()
    assert pvd.count("<DataSet") == len(rows)
    vtus = sorted((tmp_path / "box").glob("box_*.vtu"))
    assert len(vtus) == len(rows)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(vtus[-1]))
    reader.Update()
    grid = reader.GetOutput()
    names = {grid.GetCellData().GetArrayName(i) for i in range(grid.GetCellData().GetNumberOfArrays())}
    assert {"polymer_fraction", "J", "cauchy_stress", "sigma_zz"} <= names
    assert grid.GetPointData().GetArray("displacement").GetNumberOfComponents() == 3
    assert grid.GetPointData().GetArray("set_fiber") is not None
    fe = run.records["fe"]
    assert fe["mesh"]["n_unknowns"] > 0 and fe["timings"]["total"] > 0
    assert fe["iterations"]["newton"] >= out["n_steps"]
    run.finish(out)
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["records"]["fe"]["timings"]["assembly"] > 0


def test_peo_model_runs_with_temperature_stimulus():
    peo = pytest.importorskip("gelkit_builtins.models.peo")
    model = peo.PEODormidontova()
    nv_vm = 2e-3
    scene = CellContraction(CellContraction.Params(phi_i=0.1, alpha0=0.9, nv_vm=nv_vm), model=model,
                            geometry=_Box(n=(1, 1, 1), size=(10.0, 10.0, 10.0)),
                            solver=HexFESolver(HexFESolver.Params(linear="direct")))
    T_i, T_f = scene.stimulus_path()
    assert model.stimulus == "T" and T_f != T_i
    out = scene.run(None)
    # no fiber: isotropic contraction by alpha0 for a phi-dependent chi as well
    assert out["alpha_perp"] == pytest.approx(0.9, abs=1e-8)
    assert out["alpha_par"] == pytest.approx(0.9, abs=1e-8)


def test_failure_raises_with_step_stimulus_and_histories(model):
    mesh = box_mesh((2, 2, 2), size=(15.0, 15.0, 15.0), fiber=(1, 1))
    problem = CellProblem(mesh, model, NV_VM, PHI_I, (CHI_I, CHI_F))
    solver = HexFESolver(HexFESolver.Params(linear="direct", initial_substeps=1, max_newton=2, max_cutbacks=1,
                                            growth=1.0))
    with pytest.raises(ConvergenceError) as err:
        solver.solve(problem)
    e = err.value
    assert e.step == 1 and e.stimulus is not None and e.reached == pytest.approx(CHI_I)
    assert e.history["failures"] and "residual" in e.history["failures"][0]
    assert len(e.history["steps"]) == 1  # the initial state is kept
    assert "stats" in e.history
