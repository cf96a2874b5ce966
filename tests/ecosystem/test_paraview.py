"""Real ParaView (pvpython, off-screen) reads a gelkit PVD, its XDMF copy and a ``gelkit mesh``
VTU without a warning: the time values are the stimulus, the arrays are there, displacement and
stress are the active vector and tensor, and Reflect with its default settings flips the
displacement. Skipped where pvpython is not installed."""

import json
import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from .conftest import cell_case, run_cli

PVPYTHON = shutil.which("pvpython")

SCRIPT = r"""
import json, sys
from paraview import servermanager as sm
from paraview.simple import PVDReader, Reflect, UpdatePipeline, XMLUnstructuredGridReader, Xdmf3ReaderS
from vtk.util.numpy_support import vtk_to_numpy

reader = PVDReader(FileName=sys.argv[1])
times = list(reader.TimestepValues)
UpdatePipeline(time=times[-1], proxy=reader)
grid = sm.Fetch(reader)
pd, cd = grid.GetPointData(), grid.GetCellData()
refl = Reflect(Input=reader, Plane="X Min", CopyInput=0)
UpdatePipeline(time=times[-1], proxy=refl)
out = sm.Fetch(refl)
out = out.GetBlock(0) if out.IsA("vtkMultiBlockDataSet") else out
mesh = XMLUnstructuredGridReader(FileName=[sys.argv[2]])
UpdatePipeline(proxy=mesh)
m = sm.Fetch(mesh)
xdmf = Xdmf3ReaderS(FileName=[sys.argv[3]])
xdmf_times = list(xdmf.TimestepValues)
UpdatePipeline(time=xdmf_times[-1], proxy=xdmf)
x = sm.Fetch(xdmf)
print("JSON" + json.dumps({
    "xdmf_times": xdmf_times, "xdmf_cells": x.GetNumberOfCells(),
    "xdmf_u_x_sum": float(vtk_to_numpy(x.GetPointData().GetArray("displacement"))[:, 0].sum()),
    "mesh_cells": m.GetNumberOfCells(), "mesh_fiber_nodes": int(vtk_to_numpy(m.GetPointData().GetArray("set_fiber")).sum()),
    "mesh_field": [m.GetFieldData().GetArrayName(i) for i in range(m.GetFieldData().GetNumberOfArrays())],
    "times": times,
    "point": [pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())],
    "cell": [cd.GetArrayName(i) for i in range(cd.GetNumberOfArrays())],
    "vectors": pd.GetVectors().GetName(), "tensors": cd.GetTensors().GetName(),
    "components": [cd.GetArray("cauchy_stress").GetComponentName(i) for i in range(9)],
    "u_x_sum": float(vtk_to_numpy(pd.GetArray("displacement"))[:, 0].sum()),
    "reflected_u_x_sum": float(vtk_to_numpy(out.GetPointData().GetArray("displacement"))[:, 0].sum()),
}))
"""


@pytest.mark.slow
@pytest.mark.skipif(PVPYTHON is None, reason="ParaView's pvpython is not installed")
def test_paraview_reads_the_pvd_with_stimulus_time_and_active_fields(tmp_path):
    res = run_cli("run", cell_case(tmp_path, solver='formats = ["xdmf"]'), "--out", tmp_path / "run", "--quiet")
    assert res.exit_code == 0, res.output
    pvd = tmp_path / "run" / "c.pvd"
    res = run_cli("mesh", cell_case(tmp_path), "--out", tmp_path / "mesh.vtu")
    assert res.exit_code == 0, res.output
    (tmp_path / "check.py").write_text(SCRIPT)
    proc = subprocess.run([PVPYTHON, "--force-offscreen-rendering", str(tmp_path / "check.py"), str(pvd),
                           str(tmp_path / "mesh.vtu"), str(tmp_path / "run" / "c.xdmf")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stderr.lower() and "error" not in proc.stderr.lower(), proc.stderr
    got = json.loads(proc.stdout.split("JSON", 1)[1])
    stimulus = [float(d.get("timestep")) for d in ET.parse(pvd).getroot().iter("DataSet")]
    np.testing.assert_allclose(got["times"], stimulus, rtol=1e-15)
    assert {"displacement", "set_fiber"} <= set(got["point"])
    assert {"J", "polymer_fraction", "cauchy_stress", "cauchy_stress_over_nv_vm", "sigma_zz"} <= set(got["cell"])
    assert got["vectors"] == "displacement" and got["tensors"] == "cauchy_stress"
    assert got["components"][:3] == ["XX", "XY", "XZ"] and got["components"][8] == "ZZ"
    assert got["u_x_sum"] < 0                  # the contracting gel of the eighth moves towards x = 0
    assert got["reflected_u_x_sum"] == pytest.approx(-got["u_x_sum"], rel=1e-12)
    from gelkit_builtins.geometry.fiber_cell import FiberCell, Params

    ref = FiberCell(Params(d=10, l_over_d=2, L_over_l=1.5, D_over_d=2, element="hex8", part="eighth")).build()
    assert got["mesh_cells"] == ref.n_cells and got["mesh_fiber_nodes"] == len(ref.point_sets["fiber"])
    assert {"part_code", "fiber_code", "gelkit_metadata", "D"} <= set(got["mesh_field"])
    np.testing.assert_allclose(got["xdmf_times"], stimulus, rtol=1e-15)    # the XDMF series too
    assert got["xdmf_cells"] == ref.n_cells
    assert got["xdmf_u_x_sum"] == pytest.approx(got["u_x_sum"], rel=1e-12)
