"""Physically impossible FE inputs are case-file errors (exit code 2) naming the field and range."""

import subprocess
import sys
import textwrap

import pytest
from pydantic import ValidationError

from gelkit_builtins.scenes.cell import CellContraction

from ..conftest import tiny_fiber_cell

GELKIT = [sys.executable, "-c", "import sys; from gelkit.cli import main; sys.exit(main())"]

CASE = tiny_fiber_cell(scene="{scene}\n", D_over_d="{D_over_d}", element='"hex27"', level=None)


def _gelkit(tmp_path, command, scene="", D_over_d=3.0):
    case = tmp_path / "case.toml"
    case.write_text(textwrap.dedent(CASE).format(scene=scene, D_over_d=D_over_d))
    args = [*GELKIT, command, str(case)] + (["--out", str(tmp_path / "out"), "-q"] if command == "run" else [])
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("phi_i, alpha0", [(0.6, 0.8), (0.125, 0.5), (0.9, 0.95)])
def test_final_polymer_fraction_at_or_above_one_is_refused_by_the_params(phi_i, alpha0):
    with pytest.raises(ValidationError, match=r"phi_i/alpha0\^3 = .* must be below 1"):
        CellContraction.Params(phi_i=phi_i, alpha0=alpha0)


def test_final_polymer_fraction_just_below_one_is_accepted():
    CellContraction.Params(phi_i=0.5, alpha0=0.8)  # phi_f = 0.977


@pytest.mark.parametrize("command", ["validate", "run"])
def test_phi_f_above_one_is_a_case_error_with_exit_code_2(tmp_path, command):
    proc = _gelkit(tmp_path, command, scene="phi_i = 0.6\nalpha0 = 0.8")
    assert proc.returncode == 2, proc.stderr
    assert "scene: phi_i/alpha0^3 = 1.172" in proc.stderr and "alpha0 must exceed" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()  # refused before anything is written


@pytest.mark.parametrize("D_over_d", [1.0, 0.9])
def test_fiber_cell_refuses_touching_or_overlapping_fibers(tmp_path, D_over_d):
    proc = _gelkit(tmp_path, "validate", D_over_d=D_over_d)
    assert proc.returncode == 2, proc.stderr
    assert "geometry.D: must be larger than d" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("phi0, lam_par", [(0.5, 0.5), (0.125, 0.5), (0.125, 1.0), (0.3, 3.0)])
def test_the_prestretched_state_exists_for_every_accepted_prestrain(phi0, lam_par):
    """Held at lam_par along the fiber, the homogeneous gel relaxes transversely to sigma_xx = 0
    with J = l_perp^2 lam_par above the dry limit phi0 (a strong compression needs l_perp > 1);
    at lam_par = 1 the free reference gel is already stress-free: l_perp = 1."""
    import numpy as np

    from gelkit_builtins.fe.material import GelMaterial
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.theory.flory_rehner import chi_free
    from gelkit_builtins.theory.network import GaussianNetwork

    nv_vm = 1e-2
    mat = GelMaterial(ConstantChi(), GaussianNetwork(nv_vm), phi0)
    s0 = float(chi_free(phi0, nv_vm))
    lam = HexFESolver.prestretch_state(mat, s0, lam_par)
    J = lam[0] ** 2 * lam_par
    assert lam[2] == lam_par and J > phi0
    F = np.diag(lam)[:, :, None]
    assert abs(float(mat.cauchy(F, s0)[0, 0, 0])) < 1e-10
    if lam_par == 1.0:
        assert lam[0] == pytest.approx(1.0, abs=1e-10)
