"""PEO (Dormidontova) model: mass action, uniqueness, limits, envelope theorem, spot values."""

import numpy as np
import pytest

from gelkit import thermo
from gelkit_builtins.models.peo import PEODormidontova
from gelkit_builtins.theory import generic

M = PEODormidontova()
P, T = np.meshgrid(np.r_[1e-6, np.linspace(0.01, 0.99, 25), 1 - 1e-9], np.linspace(220, 700, 13), indexing="ij")


def _K(m, phi, T):
    p = m.params
    return (2 * (1 - phi) * np.exp(-(p.dE_p / T - p.dS_p)), 2 * (1 - phi) * np.exp(-(p.dE_w / T - p.dS_w)))


def test_mass_action_laws_hold_to_1e12():
    x, y, z = M.bond_fractions(P, T)
    Kp, Kw = _K(M, P, T)
    assert np.abs(x / ((1 - x) * z) / Kp - 1).max() < 1e-12
    assert np.abs(y / ((1 - y) * z) / Kw - 1).max() < 1e-12
    assert np.abs(z - (1 - y - M.params.f_v * P * x / (1 - P))).max() < 1e-12


def test_z_root_is_unique():
    """G(z) is strictly increasing on (0, 1] and changes sign once: one root, the solved one."""
    zz = np.linspace(1e-6, 1, 20001)
    for phi, t in ((0.05, 298.15), (0.4, 380.0), (0.9, 250.0)):
        Kp, Kw = _K(M, phi, t)
        r = M.params.f_v * phi / (1 - phi)
        G = zz + Kw * zz / (1 + Kw * zz) + r * Kp * zz / (1 + Kp * zz) - 1
        assert (np.diff(G) > 0).all()
        assert np.count_nonzero(np.diff(np.sign(G))) == 1
        z = M.bond_fractions(phi, t)[2]
        assert abs(z - zz[np.argmin(np.abs(G))]) < 1e-4


def test_pure_water_limit_closed_form():
    t = np.linspace(250, 600, 8)
    K = 2 * np.exp(-(M.params.dE_w / t - M.params.dS_w))
    y0 = ((2 * K + 1) - np.sqrt(4 * K + 1)) / (2 * K)
    x, y, z = M.bond_fractions(np.zeros_like(t), t)
    assert np.allclose(y, y0, rtol=1e-13)
    assert np.allclose(z, 1 - y0, rtol=1e-13)
    assert np.allclose(M.g_w(t), 4 * np.log(1 - y0) + 2 * y0, rtol=1e-13)


def test_stationary_and_envelope_theorem():
    """f(phi; x, y) is stationary at the solved x, y, and d f_mix/d phi at fixed bond fractions
    equals the total derivative (both by finite differences of the unminimised f)."""
    for phi, t in ((0.05, 298.15), (0.3, 350.0), (0.6, 420.0)):
        x, y, _ = M.bond_fractions(phi, t)
        h = 1e-6
        fx = (M.free_energy_at(phi, t, x + h, y) - M.free_energy_at(phi, t, x - h, y)) / (2 * h)
        fy = (M.free_energy_at(phi, t, x, y + h) - M.free_energy_at(phi, t, x, y - h)) / (2 * h)
        assert abs(fx) < 1e-8 and abs(fy) < 1e-8
        fixed = (M.free_energy_at(phi + h, t, x, y) - M.free_energy_at(phi - h, t, x, y)) / (2 * h)
        total = (M.f_mix(phi + h, t) - M.f_mix(phi - h, t)) / (2 * h)
        gw = M.g_w(t)
        assert abs((fixed + gw) - total) < 1e-8
        assert abs(M.df_mix(phi, t) - total) < 1e-8
        # f_mix is the unminimised f at the solution, measured from pure water
        assert abs(M.f_mix(phi, t) - (M.free_energy_at(phi, t, x, y) - (1 - phi) * gw)) < 1e-13


def test_bond_derivatives_by_implicit_differentiation():
    phi, t, h = 0.2, 360.0, 1e-6
    d = M.bond_derivatives(phi, t)
    fd = [(a - b) / (2 * h) for a, b in zip(M.bond_fractions(phi + h, t), M.bond_fractions(phi - h, t))]
    assert np.allclose(d, fd, rtol=1e-6, atol=1e-9)


def test_chi_bar_finite_limit_at_small_phi_and_forms_agree_at_half():
    for t in (280.0, 330.0, 400.0):
        cb = thermo.chi_bar(M, np.array([1e-8, 1e-7, 1e-6, 1e-5, 1e-4]), t)
        assert np.isfinite(cb).all()
        # converges linearly in phi: successive differences shrink tenfold
        d = np.abs(np.diff(cb))
        assert d[-1] < 1e-3 and (d[:-1] < 0.2 * d[1:] + 1e-7).all()  # + rounding ~ eps/phi
        assert abs(thermo.chi_bar(M, 0.5, t) - thermo.chi_bar(M, 0.5, t, "printed")) < 1e-9


def test_spot_values_of_the_spec():
    x, y, _ = M.bond_fractions(0.05, 298.15)
    assert x == pytest.approx(0.780850, abs=5e-7)
    assert y == pytest.approx(0.809476, abs=5e-7)
    assert thermo.chi_eff(M, 0.05, 298.15) == pytest.approx(0.351018, abs=5e-7)
    assert thermo.chi_bar(M, 0.05, 298.15) == pytest.approx(0.248163, abs=5e-7)
    assert generic.free_stimulus(M, 0.002, 0.1)["s"] == pytest.approx(339.138, abs=5e-4)


def test_parameters_are_overridable_and_strict():
    m = PEODormidontova(PEODormidontova.Params(dE_w=-1700.0, f_v=0.5))
    assert m.params.dE_w == -1700.0 and m.params.dS_w == -3.47
    assert thermo.chi_bar(m, 0.05, 298.15) != thermo.chi_bar(M, 0.05, 298.15)
    with pytest.raises(Exception):
        PEODormidontova.Params(dE_x=1.0)
    doc = PEODormidontova.Params.__doc__
    assert "PROVISIONAL" in doc and "370 K" in doc and "510 K" in doc
