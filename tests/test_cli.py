"""The gelkit command line: exit codes, messages, outputs, and what a scene imports."""

import json
import os

import numpy as np
import subprocess
import sys

from typer.testing import CliRunner

from gelkit import __version__
from gelkit.cli import app

runner = CliRunner()

SMALL_MAP = """
    [scene]
    kind = "amax-map"
    nv_vm = [1e-2]
    phi_i = { start = 0.05, stop = 0.5, num = 6 }
    eps_par = { start = -0.5, stop = 1.0, num = 4 }
    [model]
    kind = "constant-chi"
    """


def invoke(*args):
    res = runner.invoke(app, list(map(str, args)))
    return res, f"exit {res.exit_code}\n{res.output}"


def test_version_and_help():
    res, msg = invoke("--version")
    assert res.exit_code == 0 and __version__ in res.output, msg
    res, msg = invoke("--help")
    assert res.exit_code == 0 and "run" in res.output and "validate" in res.output, msg
    res, msg = invoke("run", "-h")
    assert res.exit_code == 0 and "--out" in res.output, msg


def test_run_writes_one_folder_with_results_plot_and_run_json(write_case, tmp_path):
    case = write_case(SMALL_MAP)
    out = tmp_path / "out"
    res, msg = invoke("run", case, "--out", out, "-q")
    assert res.exit_code == 0, msg
    names = sorted(p.name for p in out.iterdir())
    assert names == [".gelkit-run", "amax_map.csv", "amax_nv_vm_1e-02.png", "run.json"], names
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "ok"
    assert info["case"]["scene"]["alpha0"] == 0.8  # defaults are resolved and recorded
    assert info["versions"]["gelkit"] == __version__
    assert {p["name"] for p in info["plugins"]} == {"amax-map", "constant-chi"}
    lines = (out / "amax_map.csv").read_text().splitlines()
    assert len(lines) == 1 + 24 and lines[0].startswith("nv_vm,phi_i,eps_par")


def test_rerun_leaves_no_stale_files(write_case, tmp_path):
    out = tmp_path / "out"
    assert invoke("run", write_case(SMALL_MAP), "--out", out, "-q")[0].exit_code == 0
    case2 = write_case(SMALL_MAP.replace("nv_vm = [1e-2]", "nv_vm = [1e-3]"), "case2.toml")
    assert invoke("run", case2, "--out", out, "-q")[0].exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == [".gelkit-run", "amax_map.csv",
                                                     "amax_nv_vm_1e-03.png", "run.json"]


def test_foreign_folder_is_never_cleared(write_case, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    res, msg = invoke("run", write_case(SMALL_MAP), "--out", out)
    assert res.exit_code == 2 and "refusing" in res.output, msg
    assert (out / "thesis.tex").read_text() == "precious"


def test_validate_lists_every_problem_at_once(write_case, tmp_path):
    case = write_case("""
        [scene]
        kind = "amax-map"
        alpha0 = 1.5
        nv_vm = []
        phi_i = { start = 0.0, stop = 0.5, num = 10 }
        colour = "red"
        [model]
        kind = "constant-chi"
        """)
    res, msg = invoke("validate", case)
    assert res.exit_code == 2, msg
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 4, msg
    assert all(ln.startswith(f"{case}: scene.") for ln in lines), msg
    assert any("scene.alpha0" in ln and "alpha0 <= 1" in ln and "1.5" in ln for ln in lines), msg
    assert any("scene.colour: unknown key" in ln and "alpha0" in ln for ln in lines), msg


def test_unknown_plugin_suggests_a_close_match(write_case):
    res, msg = invoke("validate", write_case(SMALL_MAP.replace('"amax-map"', '"amax-mpa"')))
    assert res.exit_code == 2 and "did you mean 'amax-map'" in res.output, msg


def test_plugins_lists_builtins_with_origin():
    res, msg = invoke("plugins")
    assert res.exit_code == 0, msg
    assert "constant-chi" in res.output and "gelkit" in res.output and "amax-map" in res.output


def test_analytic_case_imports_neither_vtk_nor_pyamg(write_case, tmp_path):
    # an analytic case never pulls in the FE stack; matplotlib only because a plot is written
    case = write_case(SMALL_MAP)
    code = (
        "import sys\n"
        "from gelkit.runner import run_case\n"
        f"run_case({str(case)!r}, out={str(tmp_path / 'o')!r})\n"
        "bad = [m for m in ('vtk', 'pyamg', 'meshio') if m in sys.modules]\n"
        "print('IMPORTED', bad, 'matplotlib' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "IMPORTED [] True" in res.stdout, res.stdout + res.stderr
    no_plot = write_case(SMALL_MAP.replace('kind = "constant-chi"', 'kind = "constant-chi"')
                         .replace('nv_vm = [1e-2]', 'nv_vm = [1e-2]\n    plot = false'), "np.toml")
    code2 = code.replace(str(case), str(no_plot)).replace("'o'", "'o2'")
    res = subprocess.run([sys.executable, "-c", code2], capture_output=True, text=True, check=True)
    assert "IMPORTED [] False" in res.stdout, res.stdout + res.stderr


def test_cli_help_does_not_import_numerics():
    code = ("import sys\nfrom gelkit.cli import app\n"
            "print(sorted(m for m in ('numpy', 'scipy', 'matplotlib', 'vtk', 'pyamg') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]", res.stdout + res.stderr


def test_run_json_marks_a_run_from_its_start(write_case, tmp_path):
    # a run killed midway leaves run.json (status "running") and its manifest, so the next run
    # may replace it, temporary files of that run included
    import json as _json
    from typing import ClassVar

    from gelkit import registry
    from gelkit.runner import run_case
    from gelkit.schema import StrictModel

    seen = {}

    class Peek:
        requires: ClassVar[tuple] = ()

        class Params(StrictModel):
            pass

        def __init__(self, params):
            pass

        def run(self, run):
            seen.update(_json.loads((run.out / "run.json").read_text()))
            from gelkit.output import atomic_path

            with atomic_path(run.out / "half.csv") as tmp:  # as if killed mid-write
                tmp.write_text("partial")
                os.link(tmp, run.out / tmp.name.replace(".part", "x.part"))
            return {}

    registry.register("scene", "peek", Peek)
    try:
        case = write_case('[scene]\nkind = "peek"\n')
        out = tmp_path / "o"
        run_case(case, out=out)
        assert seen["status"] == "running"
        assert len(list(out.glob(".half.csv.gelkit-*.part"))) == 1
        from gelkit.output import prepare_out_dir

        prepare_out_dir(out, str(case))   # what the next run does first: clears the old run
        assert list(out.iterdir()) == []
    finally:
        registry.unregister("scene", "peek")


def test_mesh_command_writes_a_vtu_with_named_sets(write_case, tmp_path):
    from gelkit.vtkio import read_vtu

    case = write_case("""
        [scene]
        kind = "cell"
        [model]
        kind = "constant-chi"
        [geometry]
        kind = "fiber-cell"
        d = 10
        l_over_d = 4
        D_over_d = 3
        L_over_l = 1.5
        element = "hex27"
        [solver]
        kind = "hex-fe"
        """)
    target = tmp_path / "m.vtu"
    res, msg = invoke("mesh", case, "--out", target)
    assert res.exit_code == 0 and "cells" in res.output, msg
    points, cells, point_data, cell_data = read_vtu(target)
    assert cells.shape[1] == 27
    fiber = point_data["set_fiber"].astype(bool)
    # the fiber nodes lie on the capped cylinder of diameter 10, length 40 (tip to tip)
    r = np.hypot(points[fiber, 0], points[fiber, 1])
    z = points[fiber, 2]
    zc = np.clip(z, 0, 15)   # cylinder part ends at l/2 - d/2 = 15 in the eighth
    dist = np.sqrt(r**2 + (z - zc) ** 2)
    np.testing.assert_allclose(dist, 5.0, atol=1e-9)
    assert {"set_sym_x", "set_face_z"} <= set(point_data)


def test_mesh_command_refuses_a_case_without_geometry(write_case):
    res, msg = invoke("mesh", write_case(SMALL_MAP))
    assert res.exit_code == 2 and "no [geometry] section" in res.output, msg
