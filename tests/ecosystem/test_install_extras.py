"""Installs that fit the job: the theory runs without the FE stack (pyamg, vtk, meshio), an FE case
without it stops at validation with exit code 2 naming the extra, and ``.[test]`` still brings it."""

import subprocess
import sys
import tomllib
from pathlib import Path

from ..conftest import tiny_fiber_cell

REPO = Path(__file__).resolve().parents[2]
FE_STACK = ("pyamg", "vtk", "vtkmodules", "meshio")

#: run the gelkit CLI with the imports of BLOCKED (the FE stack) refused, then list what got imported
BLOCKED_CLI = """
import importlib.abc, sys
BLOCKED = {blocked!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
sys.meta_path.insert(0, Block())
from gelkit.cli import app
try:
    code = app(sys.argv[1:], standalone_mode=False) or 0      # click returns typer.Exit's code
except SystemExit as e:
    code = e.code
except BaseException as e:
    code = getattr(e, "exit_code", 1)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
print("LOADED", loaded)
sys.exit(code)
"""


#: a small FE case (hex8, level 0, no error estimate) writing a VTU per step
TINY_FE = tiny_fiber_cell(scene='error_estimate = "none"\n')


def _blocked(*args, cwd, blocked=FE_STACK):
    return subprocess.run([sys.executable, "-c", BLOCKED_CLI.format(blocked=blocked), *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_a_theory_case_runs_without_the_fe_stack(tmp_path):
    res = _blocked("run", REPO / "cases" / "fig1b_chi_phi.toml", "--out", tmp_path / "out", "--quiet",
                   cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "LOADED []" in res.stdout
    assert (tmp_path / "out" / "run.json").is_file()


def test_an_fe_case_without_the_fe_stack_exits_2_naming_the_extra(tmp_path):
    res = _blocked("run", REPO / "cases" / "fig5_through_fiber.toml", "--out", tmp_path / "o", cwd=tmp_path)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "solver.kind" in res.stderr and "pip install 'gelkit[fe]'" in res.stderr
    assert "pyamg" in res.stderr
    assert not (tmp_path / "o").exists()                       # stopped at validation: nothing written


def test_gelkit_plugins_without_the_fe_stack_marks_what_needs_it(tmp_path):
    res = _blocked("plugins", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    rows = {line.split()[2]: line for line in res.stdout.splitlines() if line[:3] in ("ok ", "ERR")}
    assert rows["hex-fe"].startswith("ERR") and "gelkit[fe]" in rows["hex-fe"]
    assert rows["mesh-file"].startswith("ERR") and rows["peo"].startswith("ok ")


def test_gelkit_mesh_and_an_fe_run_write_vtus_without_vtk(tmp_path):
    """VTU files are written with numpy alone: neither needs vtk (nor tries to import it)."""
    vtk = ("vtk", "vtkmodules")
    res = _blocked("mesh", REPO / "cases" / "fig5_through_fiber.toml", "--out", tmp_path / "m.vtu",
                   cwd=tmp_path, blocked=vtk)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "LOADED []" in res.stdout and (tmp_path / "m.vtu").is_file()
    case = tmp_path / "tiny.toml"
    case.write_text(TINY_FE)
    res = _blocked("run", case, "--out", tmp_path / "out", "--quiet", cwd=tmp_path, blocked=vtk)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "LOADED []" in res.stdout and len(list((tmp_path / "out" / "cell").glob("*.vtu"))) >= 2


def test_gelkit_mesh_to_xdmf_without_meshio_exits_2(tmp_path):
    res = _blocked("mesh", REPO / "cases" / "fig5_through_fiber.toml", "--out", tmp_path / "m.xdmf",
                   cwd=tmp_path)
    assert res.returncode == 2 and "meshio" in res.stderr and "gelkit[fe]" in res.stderr, res.stdout + res.stderr
    assert not (tmp_path / "m.xdmf").exists()


def test_pyproject_puts_the_fe_stack_in_an_extra_that_test_includes():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = lambda reqs: {r.split(">")[0].split("[")[0].split("=")[0].strip() for r in reqs}  # noqa: E731
    assert names(project["dependencies"]) == {"numpy", "scipy", "pydantic", "typer", "rich", "matplotlib"}
    extras = project["optional-dependencies"]
    assert names(extras["fe"]) == {"pyamg", "vtk", "meshio"}
    assert "gelkit[fe]" in extras["test"]                    # pip install -e ".[test]" brings the FE stack
    assert names(extras["xdmf"]) == {"gelkit", "h5py"} and "gelkit[fe]" in extras["xdmf"]
    assert "gelkit[xdmf]" in extras["test"]                  # so the suite tests XDMF with HDF5
