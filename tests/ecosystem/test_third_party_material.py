"""The README's worked fiber material (Saint Venant-Kirchhoff): its code, installed as a
distribution with a ``gelkit.materials`` entry point, is listed by ``gelkit plugins``, its stress
and tangent are the derivatives of its energy, and a through-fiber cell run with it through
``gelkit run`` agrees with the neo-Hookean fiber of the same moduli to second order in the
fiber strain (both linearise to the same isotropic elasticity), while both differ from the
rigid fiber to first order."""

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from ..conftest import assert_stress_and_tangent_are_derivatives

README = Path(__file__).resolve().parents[2] / "README.md"
GELKIT = [sys.executable, "-c", "from gelkit.cli import main; main()"]


def _install(root: Path) -> Path:
    text = README.read_text()
    block = re.search(r"```python\n(# my_gel/materials\.py\n.*?)```", text, re.S)
    assert block, "README has no '# my_gel/materials.py' example"
    pkg = root / "my_gel"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "materials.py").write_text(block.group(1))
    ep = re.search(r'`(svk = "my_gel\.materials:SaintVenantKirchhoff")`', text).group(1)
    info = root / "my_gel-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-gel\nVersion: 0.1\n")
    name, target = (part.strip().strip('"') for part in ep.split("="))
    (info / "entry_points.txt").write_text(f"[gelkit.materials]\n{name} = {target}\n")
    return pkg / "materials.py"


def _cell(tmp_path, env, fiber: str, name: str) -> float:
    case = tmp_path / f"{name}.toml"
    case.write_text('[scene]\nkind = "cell"\nerror_estimate = "none"\noutput_steps = "none"\n'
                    '[model]\nkind = "constant-chi"\n'
                    '[geometry]\nkind = "fiber-cell"\nd = 10.0\nl = 30.0\nL = 30.0\nD_over_d = 3.0\n'
                    f'element = "hex8"\nfiber = {fiber}\n[solver]\nkind = "hex-fe"\nlinear = "direct"\n')
    out = tmp_path / f"out_{name}"
    res = subprocess.run(GELKIT + ["run", str(case), "--out", str(out), "--quiet"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((out / "run.json").read_text())["summary"]["A"]


def test_readme_material_installs_lists_and_runs_like_neo_hookean(tmp_path):
    source = _install(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), os.environ.get("PYTHONPATH", "")])}
    listed = subprocess.run(GELKIT + ["plugins"], env=env, capture_output=True, text=True, timeout=120)
    row = next(line for line in listed.stdout.splitlines() if " svk " in line)
    assert row.startswith("ok ") and "my-gel 0.1" in row, listed.stdout

    spec = importlib.util.spec_from_file_location("readme_materials", source)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    svk = mod.SaintVenantKirchhoff(mod.SaintVenantKirchhoff.Params(contrast=10.0))
    H = 0.1 * np.random.default_rng(3).standard_normal((3, 3, 2))
    assert_stress_and_tangent_are_derivatives(svk, H, 1.0, atol_A=1e-6)

    A_svk = _cell(tmp_path, env, '{ kind = "svk", contrast = 1e3 }', "svk")
    A_nh = _cell(tmp_path, env, '{ kind = "neo-hookean", contrast = 1e3 }', "nh")
    A_rigid = _cell(tmp_path, env, '"rigid"', "rigid")
    assert abs(A_rigid - A_nh) > 1e-3
    assert abs(A_svk - A_nh) < 0.02 * abs(A_rigid - A_nh)
