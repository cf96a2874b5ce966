"""The README's worked third-party plugin: its code, installed as a distribution with an entry
point (a dist-info folder on sys.path, which is what pip would leave), is listed by
``gelkit plugins`` and runs a case; its free-gel chi ~ phi is the closed form of Eq. 5 with
chi_bar = s + chi1 (2 phi - 1) (Eq. 14)."""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from gelkit_builtins.theory.flory_rehner import chi_free

README = Path(__file__).resolve().parents[2] / "README.md"


def _install_readme_plugin(root: Path) -> None:
    block = re.search(r"```python\n(# my_gel/models\.py\n.*?)```", README.read_text(), re.S)
    assert block, "README has no '# my_gel/models.py' example"
    lines = len(block.group(1).strip().splitlines())
    assert lines <= 30, f"the README example should stay short ({lines} lines)"
    pkg = root / "my_gel"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "models.py").write_text(block.group(1))
    ep = re.search(r'`(linear-chi = "my_gel\.models:LinearChi")`', README.read_text()).group(1)
    info = root / "my_gel-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-gel\nVersion: 0.1\n")
    name, target = (part.strip().strip('"') for part in ep.split("="))     # TOML line -> INI line
    (info / "entry_points.txt").write_text(f"[gelkit.models]\n{name} = {target}\n")


def test_readme_plugin_installs_lists_and_runs(tmp_path):
    _install_readme_plugin(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), os.environ.get("PYTHONPATH", "")])}
    gelkit = [sys.executable, "-c", "from gelkit.cli import main; main()"]
    listed = subprocess.run(gelkit + ["plugins"], env=env, capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0, listed.stderr
    row = next(line for line in listed.stdout.splitlines() if "linear-chi" in line)
    assert row.startswith("ok ") and "my-gel 0.1" in row
    case = tmp_path / "case.toml"
    case.write_text('[scene]\nkind = "t-phi"\nnv_vm = 1e-3\nphi = { start = 0.05, stop = 0.5, num = 40 }\n'
                    'phi_c = [0.1]\nplot = false\n[model]\nkind = "linear-chi"\nchi1 = 0.3\n')
    res = subprocess.run(gelkit + ["run", str(case), "--out", str(tmp_path / "out"), "--quiet"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = list(csv.DictReader(open(tmp_path / "out" / "t_phi.csv")))
    phi = np.array([float(r["phi"]) for r in rows])
    s = np.array([float(r["s_free"]) for r in rows])
    np.testing.assert_allclose(s, chi_free(phi, 1e-3) - 0.3 * (2 * phi - 1), rtol=0, atol=1e-7)


def test_a_bad_parameter_of_the_plugin_is_refused_like_a_built_in(tmp_path):
    _install_readme_plugin(tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    case = tmp_path / "case.toml"
    case.write_text('[scene]\nkind = "t-phi"\n[model]\nkind = "linear-chi"\nchi1 = 7\n')
    res = subprocess.run([sys.executable, "-c", "from gelkit.cli import main; main()", "validate", str(case)],
                         env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "model.chi1" in res.stderr, res.stderr
    assert "7" in res.stderr
