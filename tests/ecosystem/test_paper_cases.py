"""The paper's remaining comparisons as shipped cases: Fig. S1 (a prestretched constrained gel
beats alpha0^(-3/2)) and Chin et al.'s tubular gel of section 3.1 (bound 1.48, measured 1.29)."""

import csv
from pathlib import Path

import numpy as np
import pytest

from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.theory.amax import amax_grid

from .conftest import run_cli

CASES = Path(__file__).resolve().parents[2] / "cases"


def _csv(path):
    rows = list(csv.DictReader(open(path)))
    return {k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
            for k in rows[0] if k not in ("reason", "note")}


def _run(case, tmp_path):
    res = run_cli("run", CASES / case, "--out", tmp_path, "--quiet")
    assert res.exit_code == 0, res.output
    return tmp_path


def test_fig_s1_prestretched_constrained_gel_exceeds_alpha0_bound(tmp_path):
    """Section 3.2: with phi'_i > phi_c, phi'_f/phi'_i > phi_f/phi_i at some chi_i, chi_f, so
    A_max > alpha0^(-3/2): read off the Fig. S1 curves and checked against the A_max map."""
    cols = _csv(_run("figS1_prestretched_chi_phi.toml", tmp_path) / "chi_phi.csv")
    phi, chi_free, chi_held = cols["phi"], cols["chi_free"], cols["chi_constrained_phi_c=0.05"]
    alpha0, phi_i, phi_c = 0.8, 0.15, 0.05
    phi_f = phi_i / alpha0**3
    chi_i, chi_f = np.interp([phi_i, phi_f], phi, chi_free)        # the free gel's chi_i, chi_f
    branch = phi > phi_c
    assert np.all(np.diff(chi_held[branch]) > 0)                   # one constrained state per chi
    phi_ci, phi_cf = np.interp([chi_i, chi_f], chi_held[branch], phi[branch])
    assert phi_ci > phi_c and phi_ci != pytest.approx(phi_i, abs=1e-3)   # no longer coincide
    A_max = np.sqrt(phi_cf / phi_ci)
    assert phi_cf / phi_ci > phi_f / phi_i                         # the paper's inequality
    assert A_max > alpha0 ** -1.5
    eps = (phi_i / phi_c) ** (1 / 3) - 1                           # the same gel's prestrain
    ref = amax_grid(ConstantChi(), alpha0, 1e-3, np.array([[phi_i]]), np.array([[eps]]))
    assert A_max == pytest.approx(float(ref["A_max"][0, 0]), abs=2e-5)   # linear interpolation on 600 points vs root solve
    assert float(ref["A_max"][0, 0]) == pytest.approx(1.438, abs=1e-3)   # as the case header says


def test_chin_gel_bound_is_1_48_and_the_measured_1_29_lies_below(tmp_path):
    cols = _csv(_run("chin_tubular_gel.toml", tmp_path) / "amax_map.csv")
    alpha0 = 0.77
    assert np.all(cols["eps_par"] == 0)
    assert round(float(cols["bound"][0]), 2) == 1.48                # paper: alpha0^(-3/2) ~ 1.48
    assert cols["bound"] == pytest.approx(alpha0 ** -1.5, rel=1e-14)
    A = cols["A_max"]
    assert np.isfinite(A).all() and (A < cols["bound"]).all()       # Eq. 13: stress-free, below the bound
    measured = 0.80 / 0.62                                          # diameter / height contraction
    assert round(measured, 2) == 1.29                               # paper: A = 1.29
    assert measured + 0.1 < alpha0 ** -1.5                          # below it beyond the error |dA| ~ 0.1
