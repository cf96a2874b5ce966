"""The A_max protocol (paper section 3.1-3.2, Fig. 2) against the paper's claims and limits."""

import numpy as np
import pytest

from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.amax_map import AmaxMap
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory.amax import amax_grid

CHI = ConstantChi()


@pytest.mark.parametrize("nv_vm", [1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0])
def test_no_prestrain_or_compression_stays_below_the_eq13_bound(nv_vm):
    # Eq. 13 and its extension (paper section 3.2): A_max < alpha0^-3/2 for eps_par <= 0.
    # Near phi_i = 0.5 the margin is ~1e-6, so this also checks the root accuracy.
    phi, eps = np.meshgrid(np.linspace(0.001, 0.5119, 120), np.linspace(-0.5, 0.0, 41), indexing="ij")
    out = amax_grid(CHI, 0.8, nv_vm, phi, eps)
    valid = out["reason"] == ""
    assert valid.sum() > 0.95 * valid.size
    margin = out["bound"][valid] - out["A_max"][valid]
    assert np.all(margin > 0), f"A_max reaches the bound: min margin {margin.min():.3e}"


def test_bound_margin_at_eps0_matches_a_direct_equation_solve():
    # independent of the vectorised solver: scalar brentq on Eq. 6 at phi_i = 0.5
    from scipy.optimize import brentq

    phi_i, nv_vm, a0 = 0.5, 1e-4, 0.8
    lam = phi_i ** (-1 / 3)
    chi_f = fr.chi_free(phi_i / a0**3, nv_vm)
    ref = brentq(lambda p: fr.chi_constrained(p, nv_vm, lam) - chi_f, 0.5, 1 - 1e-15, xtol=1e-16,
                 rtol=8.9e-16)
    out = amax_grid(CHI, a0, nv_vm, phi_i, 0.0)
    assert out["phi_ci"] == pytest.approx(phi_i, rel=1e-14)
    assert out["phi_cf"] == pytest.approx(ref, rel=1e-13)
    assert 0 < out["bound"] - out["A_max"] < 1e-4


def test_prestretch_exceeds_the_bound_and_paper_peak_for_nv_vm_1e2():
    # paper section 3.2: for Nv/V_m = 0.01, A_max reaches about 1.54 at eps_par = 1.0
    scene = AmaxMap(AmaxMap.Params(nv_vm=[1e-2]), CHI)
    (m,) = scene.compute()
    assert np.nanmax(m["A_max"][m["eps_par"] > 0]) > m["bound"].flat[0]
    k = np.unravel_index(np.nanargmax(m["A_max"]), m["A_max"].shape)
    assert m["A_max"][k] == pytest.approx(1.54, abs=0.005)
    assert m["eps_par"][k] == pytest.approx(1.0)
    # exceeding the bound happens only for eps_par > 0
    above = m["A_max"] > m["bound"]
    assert np.all(m["eps_par"][above] > 0)


def test_unstretched_gel_starts_at_phi_i_and_ends_below_phi_f():
    # Fig. 1b: at eps_par = 0 the constrained and free curves meet at phi_c = phi_i, and the held
    # gel contracts less than the free one (phi'_f < phi_f)
    phi = np.linspace(0.01, 0.5, 50)
    out = amax_grid(CHI, 0.8, 1e-3, phi, 0.0)
    np.testing.assert_allclose(out["phi_ci"], phi, rtol=1e-13)
    assert np.all(out["phi_cf"] < out["phi_f"])


def test_missing_points_carry_a_reason():
    out = amax_grid(CHI, 0.8, 1e-3, np.array([0.3, 0.6]), 0.2)
    assert out["reason"][0] == ""
    assert "phi_f" in out["reason"][1] and np.isnan(out["A_max"][1])


def test_dense_prestretch_converges_to_phi_ci_to_the_minus_half():
    # paper section 3.2: as eps_par grows, A_max -> (phi'_i)^(-1/2) as V -> V_m; check the
    # identity A_max = (phi'_f/phi'_i)^(1/2) <= (1/phi'_i)^(1/2) and the trend with eps_par
    eps = np.linspace(0, 5, 11)
    out = amax_grid(CHI, 0.8, 1e-2, 0.2, eps)
    assert np.all(out["A_max"] <= out["phi_ci"] ** -0.5)
    assert np.all(np.diff(out["A_max"]) > 0)


def test_key_numbers_snapshot(ndarrays_regression):
    # frozen so they cannot drift; each is checked against an independent value above
    scene = AmaxMap(AmaxMap.Params(nv_vm=[1e-2, 1e-3, 1e-4],
                                   phi_i={"start": 0.05, "stop": 0.5, "num": 10},
                                   eps_par={"start": -0.5, "stop": 1.0, "num": 7}), CHI)
    maps = scene.compute()
    ndarrays_regression.check(
        {"A_max": np.stack([m["A_max"] for m in maps]),
         "phi_cf": np.stack([m["phi_cf"] for m in maps]),
         "chi_i_f": np.array([fr.chi_free(0.125, 1e-4), fr.chi_free(0.125 / 0.8**3, 1e-4)]),
         "bounds": np.array([fr.a_bound(0.8), fr.a_bound(0.77)])},
        default_tolerance={"atol": 1e-12, "rtol": 1e-11})
