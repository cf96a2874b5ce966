"""Generic thermodynamics of gelkit.thermo, checked against hand-derived closed forms."""

import numpy as np
import pytest

from gelkit import thermo
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova


class LinearChi:
    """Toy model with only f_mix (no derivatives): chi_eff = a + b phi, stimulus a."""

    stimulus = "chi"
    stimulus_bounds = (-5.0, 5.0)

    def __init__(self, b=0.3):
        self.b = b

    def f_mix(self, phi, a):
        return (1 - phi) * np.log1p(-phi) + (a + self.b * phi) * phi * (1 - phi)


class Shifted:
    """f_mix + c phi: no osmotic property may change."""

    stimulus = "T"
    stimulus_bounds = (200.0, 800.0)

    def __init__(self, base, c):
        self.base, self.c = base, c

    def f_mix(self, phi, s):
        return self.base.f_mix(phi, s) + self.c * phi


PHI = np.linspace(0.02, 0.9, 23)


def test_constant_chi_all_chis_equal_the_stimulus():
    m = ConstantChi()
    for chi in (-0.3, 0.5, 1.2):
        assert np.allclose(thermo.chi_eff(m, PHI, chi), chi, atol=1e-13)
        assert np.allclose(thermo.chi_bar(m, PHI, chi), chi, atol=1e-11)
        assert np.allclose(thermo.chi_bar(m, PHI, chi, "printed"), chi, atol=1e-11)


def test_linear_chi_forms_against_hand_derivation():
    """chi_eff = a + b phi: osmotic chi_bar = a + b phi - (1-phi) b, printed = a + b phi - phi b = a."""
    m, a = LinearChi(0.3), 0.4
    assert np.allclose(thermo.chi_eff(m, PHI, a), a + 0.3 * PHI, atol=1e-12)
    assert np.allclose(thermo.chi_bar(m, PHI, a), a + 0.3 * PHI - (1 - PHI) * 0.3, atol=1e-8)
    assert np.allclose(thermo.chi_bar(m, PHI, a, "printed"), a, atol=1e-8)
    # and the osmotic pressure defines the osmotic form
    pi = thermo.pi_mix(m, PHI, a)
    assert np.allclose(pi, -np.log1p(-PHI) - PHI - thermo.chi_bar(m, PHI, a) * PHI**2, atol=1e-10)


def test_forms_agree_at_one_half():
    for m, s in ((LinearChi(0.7), 0.2), (PEODormidontova(), 330.0)):
        o, p = thermo.chi_bar(m, 0.5, s), thermo.chi_bar(m, 0.5, s, "printed")
        assert abs(o - p) < 1e-9, (o, p)


def test_osmotic_form_invariant_under_c_phi_printed_is_not():
    base = PEODormidontova()
    sh = Shifted(base, 0.37)
    for form, invariant in (("osmotic", True), ("printed", False)):
        d = thermo.chi_bar(sh, PHI, 330.0, form) - thermo.chi_bar(base, PHI, 330.0, form)
        if invariant:
            assert np.abs(d).max() < 1e-6
        else:
            # printed - osmotic = (1 - 2 phi) d chi_eff/d phi; adding c phi adds c/(1-phi) to chi_eff
            assert np.allclose(d, (1 - 2 * PHI) * 0.37 / (1 - PHI) ** 2, atol=1e-6)


def test_fd_fallback_matches_closed_forms():
    """A model without df_mix/d2f_mix gets central differences that match the closed forms."""
    m, a = LinearChi(0.0), 0.6
    c = ConstantChi()
    assert np.allclose(thermo.df_mix(m, PHI, a), c.df_mix(PHI, a), rtol=1e-8, atol=1e-9)
    assert np.allclose(thermo.d2f_mix(m, PHI, a), c.d2f_mix(PHI, a), rtol=1e-6, atol=1e-6)
    assert np.allclose(thermo.dpi_mix(c, PHI, a), PHI * c.d2f_mix(PHI, a))


def test_mixing_density_is_J_times_f_and_its_derivatives():
    m, phi0, s = PEODormidontova(), 0.1, 340.0
    J = np.linspace(0.3, 3.0, 9)
    w, dw, d2w = thermo.mixing_density(m, J, phi0, s)
    assert np.allclose(w, J * m.f_mix(phi0 / J, s))
    h = 1e-6
    wp = thermo.mixing_density(m, J + h, phi0, s)[0]
    wm = thermo.mixing_density(m, J - h, phi0, s)[0]
    assert np.allclose(dw, (wp - wm) / (2 * h), rtol=1e-6, atol=1e-10)
    dp = thermo.mixing_density(m, J + h, phi0, s)[1]
    dm = thermo.mixing_density(m, J - h, phi0, s)[1]
    assert np.allclose(d2w, (dp - dm) / (2 * h), rtol=1e-5, atol=1e-10)


def test_minus_log1m_minus_x_small_and_large():
    x = np.array([1e-12, 1e-6, 1e-3 * 0.999, 1e-3 * 1.001, 0.5])
    ref = np.array([x[0] ** 2 / 2, x[1] ** 2 / 2 + x[1] ** 3 / 3, *(-np.log1p(-x[2:]) - x[2:])])
    assert np.allclose(thermo.minus_log1m_minus_x(x), ref, rtol=1e-12)


def test_bad_form_is_refused():
    with pytest.raises(ValueError, match="osmotic"):
        thermo.chi_bar(ConstantChi(), 0.2, 0.5, form="paper")
