"""Eq. 1-13 against independent checks: derivatives of the free energy, limits, inversions."""

import numpy as np
import pytest

from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.models.constant_chi import ConstantChi

MIX = ConstantChi()


def free_energy(lams, chi, nv_vm):
    """Eq. 1-4 per molten polymer volume in kT/v: (1/2) n (sum lam^2 - 3 - ln J) + J f_mix(1/J)."""
    l1, l2, l3 = lams
    J = l1 * l2 * l3
    return 0.5 * nv_vm * (l1**2 + l2**2 + l3**2 - 3 - np.log(J)) + J * MIX.f_mix(1 / J, chi)


def d_dx(f, x, h=1e-30):
    """Complex-step derivative: exact to round-off, no cancellation."""
    return f(x + 1j * h).imag / h


@pytest.mark.parametrize("nv_vm", [1e-4, 1e-2, 0.5])
@pytest.mark.parametrize("phi", [0.01, 0.125, 0.4, 0.8])
def test_eq5_is_the_stationary_point_of_the_free_gel(phi, nv_vm):
    chi = fr.chi_free(phi, nv_vm)
    lam = phi ** (-1 / 3)
    dF = d_dx(lambda l: free_energy((l, l, l), chi, nv_vm), lam)
    assert abs(dF) < 1e-12 * (1 + nv_vm * lam * 3)


@pytest.mark.parametrize("nv_vm", [1e-4, 1e-2, 0.5])
@pytest.mark.parametrize("phi,lam_par", [(0.125, 2.0), (0.3, 1.2), (0.05, 4.0)])
def test_eq6_zero_transverse_stress_and_eq7_sigma3(phi, lam_par, nv_vm):
    chi = fr.chi_constrained(phi, nv_vm, lam_par)
    lam_perp = (1 / (phi * lam_par)) ** 0.5
    # transverse equilibrium: dF/dlam_1 = 0 at fixed lam_2, lam_3 (Eq. 6)
    dF1 = d_dx(lambda l: free_energy((l, lam_perp, lam_par), chi, nv_vm), lam_perp)
    assert abs(dF1) < 1e-12
    # sigma_3 = (1/lam_perp^2) dF/dlam_par per molten volume (Eq. 7)
    dF3 = d_dx(lambda l: free_energy((lam_perp, lam_perp, l), chi, nv_vm), lam_par)
    assert fr.sigma3(phi, nv_vm, lam_par) == pytest.approx(dF3 / lam_perp**2, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("nv_vm", [1e-6, 1e-3, 1.0])
def test_eq6_reduces_to_eq5_at_phi_c(nv_vm):
    phi_c = np.linspace(0.01, 0.9, 50)
    lam = phi_c ** (-1 / 3)
    np.testing.assert_allclose(fr.chi_constrained(phi_c, nv_vm, lam), fr.chi_free(phi_c, nv_vm),
                               rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(fr.sigma3(phi_c, nv_vm, lam), 0.0, atol=1e-14)


def test_paper_chi_values_at_phi_i_and_phi_f():
    # fe-notes.md: chi_i = 0.5432091280 (phi = 0.125), chi_f = 0.5990978417 (phi = 0.125/0.8^3)
    assert fr.chi_free(0.125, 1e-4) == pytest.approx(0.5432091280, abs=5e-11)
    assert fr.chi_free(0.125 / 0.8**3, 1e-4) == pytest.approx(0.5990978417, abs=5e-11)


def test_chi_mixing_series_matches_exact_form_where_both_are_accurate():
    phi = np.array([2e-3, 5e-3, 1e-2])
    exact = -np.log(1 - phi) / phi**2 - 1 / phi
    np.testing.assert_allclose(fr.chi_mixing(phi), exact, rtol=1e-9)
    # and the small-phi limit 1/2 + phi/3
    assert fr.chi_mixing(1e-8) == pytest.approx(0.5 + 1e-8 / 3, rel=1e-14)


@pytest.mark.parametrize("nv_vm", [1e-6, 1e-4, 1e-2, 1.0])
def test_phi_free_inverts_eq5_from_1e6_to_1_minus_1e12(nv_vm):
    phi = np.concatenate([np.logspace(-6, -1, 30), np.linspace(0.1, 0.99, 30),
                          1 - np.logspace(-2, -12, 20)])
    back = fr.phi_free(fr.chi_free(phi, nv_vm), nv_vm)
    np.testing.assert_allclose(back, phi, rtol=1e-9)
    # and in the relative distance from 1 where that matters
    near1 = phi > 0.99
    np.testing.assert_allclose(1 - back[near1], 1 - phi[near1], rtol=1e-3)


def _sign_change_roots(chi, nv_vm, lam_par, n=200001):
    """Independent root count: sign changes of Eq. 6 - chi on a dense log grid."""
    phi = np.concatenate([np.logspace(-6, -0.31, n // 2), 1 - np.logspace(-0.31, -14, n // 2)])
    g = fr.chi_constrained(phi, nv_vm, lam_par) - chi
    return phi[:-1][np.sign(g[:-1]) != np.sign(g[1:])]


@pytest.mark.parametrize("chi,nv_vm,lam_par", [
    (0.55, 1e-4, 2.0), (0.6, 1e-2, 1.5), (1.0, 1.0, 100.0), (2.0, 1.0, 100.0), (3.0, 1.0, 100.0),
    (0.4, 1e-3, 0.9), (0.7, 0.5, 30.0)])
def test_constrained_roots_are_all_roots_and_satisfy_eq6(chi, nv_vm, lam_par):
    roots = fr.phi_constrained_roots(chi, nv_vm, lam_par)
    found = roots[~np.isnan(roots)]
    ref = _sign_change_roots(chi, nv_vm, lam_par)
    assert len(found) == len(ref)
    np.testing.assert_allclose(np.sort(found), ref, rtol=1e-3)
    resid = fr.chi_constrained(found, nv_vm, lam_par) - chi
    assert np.all(np.abs(resid) < 1e-12 * max(1, abs(chi)))


def test_three_roots_exist_only_when_h_has_a_negative_minimum():
    # the criterion of the module docstring: several roots iff h(phi*) < 0
    assert np.isnan(fr.critical_points(1e-2, 10.0)[0])
    a, b = fr.critical_points(1.0, 100.0)
    assert 0 < a < b < 1
    # at the critical points d chi/d phi = 0 (independent: finite difference of Eq. 6)
    for p in (a, b):
        slope = d_dx(lambda x: 0.5 * (1 / x - 2 / (x**2 * 100.0)) - np.log(1 - x) / x**2 - 1 / x,
                     float(p))
        assert abs(slope) < 1e-9 * (1 / float(p) ** 2)


def test_contraction_ratios_and_bound_closed_forms():
    # Eq. 13 bound for alpha0 = 0.8 (paper: ~1.40) and Chin et al.'s gel (paper section 3.1)
    assert fr.a_bound(0.8) == pytest.approx(1.3975, abs=5e-5)
    assert fr.a_bound(0.77) == pytest.approx(1.48, abs=5e-3)
    assert fr.anisotropy(0.80, 0.62) == pytest.approx(1.29, abs=5e-3)
    assert fr.anisotropy(0.80, 0.62) < fr.a_bound(0.77)
    ap, at, A = fr.contraction_ratios(2.0, 1.5, 2.0, 1.2)
    assert (ap, at, A) == (1.0, pytest.approx(0.8), pytest.approx(1.25))
    assert fr.alpha0_of(0.125, 0.125 / 0.8**3) == pytest.approx(0.8, rel=1e-15)
    assert fr.eps_par_of(fr.lam_par_of(0.2, 0.3), 0.2) == pytest.approx(0.3, rel=1e-14)
