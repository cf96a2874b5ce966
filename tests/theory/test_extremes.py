"""Stability at the edges of the theory's range (issue: stiff, extreme and bad input).

Every point either satisfies its equations to a residual below 1e-12 when substituted back,
or is marked missing with a reason; never NaN without a reason.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory.amax import amax_grid

CHI = ConstantChi()
RESID = 1e-12


def check_point(out):
    """Substitute every solved state back into its equation."""
    ok = out["reason"] == ""
    assert np.all(np.isnan(out["A_max"][~ok])), "a missing point must have no value"
    assert np.all(np.isfinite(out["A_max"][ok])), "NaN without a reason"
    n, lam = out["nv_vm"][ok], out["lam_par"][ok]
    for x, s in ((out["x_ci"][ok], out["s_i"][ok]), (out["x_cf"][ok], out["s_f"][ok])):
        r = fr.chi_constrained_x(x, n, lam) - s
        assert np.all(np.abs(r) <= RESID * np.maximum(1, np.abs(s))), np.abs(r).max()
    # the free states: Eq. 5 at phi_i and phi_f define s_i, s_f; phi_f = phi_i/alpha0^3
    np.testing.assert_allclose(out["phi_f"][ok], out["phi_i"][ok] / out["alpha0"][ok] ** 3, rtol=1e-15)
    return ok


RANGE = dict(log_n=st.floats(-6, 0), phi_i=st.floats(1e-4, 0.5), u=st.floats(1e-6, 1.0),
             eps=st.floats(-0.9, 5.0))


def _property(log_n, phi_i, u, eps):
    phi_f = phi_i + u * (1 - 1e-9 - phi_i)       # up to 1 - 1e-9
    alpha0 = (phi_i / phi_f) ** (1 / 3)
    out = amax_grid(CHI, alpha0, 10.0**log_n, phi_i, eps)
    ok = check_point({k: np.atleast_1d(v) for k, v in out.items()})
    if ok.all():
        assert 0 < out["phi_ci"] < 1 and out["phi_ci"] < out["phi_cf"] < 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(**RANGE)
def test_property_whole_range_solves_or_says_why(log_n, phi_i, u, eps):
    _property(log_n, phi_i, u, eps)


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(**RANGE)
def test_property_whole_range_many_examples(log_n, phi_i, u, eps):
    _property(log_n, phi_i, u, eps)


def test_phi_f_next_to_one_is_resolved():
    # phi_f = 1 - 1e-9: the final constrained state is still resolved (its 1 - phi to ~1e-7
    # relative at worst, since phi_f itself is a float), and substitutes back to 1e-12
    phi_i = np.array([1e-4, 0.01, 0.3, 0.5])
    alpha0 = (phi_i / (1 - 1e-9)) ** (1 / 3)
    out = amax_grid(CHI, alpha0, 1e-3, phi_i, np.array([-0.9, 0.0, 1.0, 5.0]))
    assert check_point(out).all()
    assert np.all(1 - out["phi_cf"] < 1e-6)


def test_corners_of_the_range():
    n = np.array([1e-6, 1.0])[:, None, None]
    phi = np.array([1e-4, 0.5])[None, :, None]
    eps = np.array([-0.9, 0.0, 5.0])[None, None, :]
    out = amax_grid(CHI, 0.8, n, phi, eps)
    assert check_point(out).all()     # phi_f = phi_i/0.512 < 1 at both ends: all solvable
    out = amax_grid(CHI, 0.79, n, phi, eps)   # phi_i = 0.5: phi_f = 1.014 >= 1
    assert np.all(out["reason"][:, 1, :] != "") and np.all(out["reason"][:, 0, :] == "")
    check_point(out)


def test_several_roots_are_followed_and_jumps_flagged():
    # n = 1 and a strong prestretch of a dilute gel: Eq. 6 folds (h(phi*) < 0), with a
    # volume transition between the swollen and collapsed branches
    from scipy.optimize import brentq

    n = 1.0
    star = np.sqrt(n / 2) / (1 + np.sqrt(n / 2))
    lam_c = brentq(lambda lam: fr._h(np.array(star), n, lam), 1.0, 1e6)  # fold appears here
    phi_i = (lam_c / 2) ** -3   # unstretched: monotonic; eps_par = 5 stretches 3x past the fold
    eps = np.linspace(0.0, 5.0, 26)
    out = amax_grid(CHI, 0.8, n, phi_i, eps)
    lam = out["lam_par"]
    folded = ~np.isnan(fr.critical_points(n, lam)[0])
    assert folded.any() and not folded.all()
    check_point(out)
    # the states lie on stable stretches (d chi/d phi > 0 there), never on the unstable middle
    for x in (out["x_ci"], out["x_cf"]):
        assert np.all(fr._h(fr.phi_of(x), n, lam) > 0)
    # each followed state equals one of the stable roots at its (chi, lam_par)
    roots_f = fr.phi_constrained_roots_x(out["s_f"], n, lam)
    assert np.all(np.nanmin(np.abs(roots_f[..., [0, 2]] - out["x_cf"][:, None]), axis=-1) < 1e-10)


def test_a_volume_transition_is_flagged():
    # find a (chi_i, chi_f) path whose swollen branch ends (fold) between them
    n, lam = 1.0, 100.0
    a, b = fr.critical_points(n, lam)
    chi_fold = fr.chi_constrained(a, n, lam)
    from gelkit_builtins.theory.amax import _follow_constant_chi

    phi_i = 0.5 * a   # on the swollen branch, at its own chi
    s_i = fr.chi_constrained(phi_i, n, lam)
    x_ci, x_cf, jumped = _follow_constant_chi(np.array([n]), np.array([fr.logit(fr.phi_free(s_i, n))]),
                                 np.array([lam]), np.array([s_i]), np.array([chi_fold + 0.5]))
    assert jumped.all()
    assert fr.phi_of(x_cf)[0] > b   # landed on the collapsed branch


def test_root_counts_are_reported():
    # the CSV says how many roots Eq. 6 has at chi_i and chi_f: 1, or 3 on a folded relation
    out = amax_grid(CHI, 0.8, np.array([1e-3, 1.0]), 1e-4, 5.0)
    assert out["n_roots_i"][0] == 1 and out["n_roots_f"][0] == 1
    assert out["n_roots_i"][1] in (1, 3) and out["n_roots_f"][1] in (1, 3)
    lam = out["lam_par"][1]
    assert not np.isnan(fr.critical_points(1.0, lam)[0])   # folded there
