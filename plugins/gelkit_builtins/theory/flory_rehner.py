"""Flory-Rehner theory of free and uniaxially constrained gels (paper section 2-3, Eq. 1-13).

Stretches are measured from the molten (dry) state; phi = 1/(lam1 lam2 lam3) (Eq. 4);
``nv_vm`` is Nv/V_m; stresses in kT/v. All functions are vectorised and broadcast.

Roots and branches (constant chi)
---------------------------------
Eq. 5, chi_free(phi), increases strictly on (0, 1): its derivative is
nv_vm/(2 phi^2) (10/3 phi^(-2/3) - 1) plus a positive mixing part, so phi(chi) is unique.

Eq. 6, chi_constrained(phi; lam_par), need not be monotonic. Writing
phi^3 dchi/dphi = h(phi) = p(phi) + nv_vm/2 (4/lam_par - phi) with
p(phi) = 2 ln(1-phi) + phi/(1-phi) + phi, p'' > 0 makes h convex and h(0) > 0, so chi_constrained
has either no critical point or exactly two (a local maximum phi_a, then a local minimum
phi_b). Hence Eq. 6 has one root, or up to three: one on each monotonic stretch
(0, phi_a], [phi_a, phi_b], [phi_b, 1). The middle one (dchi/dphi < 0) is mechanically unstable.
h attains its minimum at phi* = s/(1+s), s = sqrt(nv_vm/2), so several roots are possible iff
h(phi*) < 0, a condition on (nv_vm, lam_par) alone, independent of chi.
"""

from __future__ import annotations

import numpy as np

from gelkit.thermo import minus_log1m_minus_x
from gelkit_builtins.theory.roots import newton_bracketed

#: bounds of the critical-point search in phi
PHI_MIN, PHI_MAX = 1e-300, 1.0 - 2.0**-52


def chi_mixing(phi):
    """The mixing part of Eq. 5-6: -ln(1-phi)/phi^2 - 1/phi (accurate for small phi)."""
    phi = np.asarray(phi, dtype=float)
    return minus_log1m_minus_x(phi) / phi**2


def chi_free(phi, nv_vm):
    """Eq. 5: chi at which a free gel is in equilibrium with solvent at volume fraction phi."""
    phi = np.asarray(phi, dtype=float)
    return 0.5 * nv_vm * (1 / phi - 2 * phi ** (-5 / 3)) + chi_mixing(phi)


def chi_constrained(phi, nv_vm, lam_par):
    """Eq. 6: chi at which a gel held at longitudinal stretch lam_par is at equilibrium."""
    phi = np.asarray(phi, dtype=float)
    return 0.5 * nv_vm * (1 / phi - 2 / (phi**2 * lam_par)) + chi_mixing(phi)


def sigma3(phi, nv_vm, lam_par):
    """Eq. 7: longitudinal true stress of the constrained gel (kT/v), phi_c = lam_par^-3."""
    phi = np.asarray(phi, dtype=float)
    return nv_vm * phi / lam_par * (lam_par**3 - 1 / phi)


def lam_par_of(phi_i, eps_par):
    """Eq. 8 inverted: lam_par = lam (1 + eps_par), lam = phi_i^(-1/3) the free stretch."""
    return np.asarray(phi_i, dtype=float) ** (-1 / 3) * (1 + np.asarray(eps_par, dtype=float))


def eps_par_of(lam_par, phi):
    """Eq. 8: eps_par = (lam_par - lam)/lam with lam = phi^(-1/3) the free stretch at chi."""
    lam = np.asarray(phi, dtype=float) ** (-1 / 3)
    return (np.asarray(lam_par) - lam) / lam


def alpha0_of(phi_i, phi_f):
    """Eq. 9: isotropic contraction ratio alpha0 = (phi_i/phi_f)^(1/3)."""
    return (np.asarray(phi_i) / np.asarray(phi_f)) ** (1 / 3)


def anisotropy(alpha_par, alpha_perp):
    """Eq. 11: A = alpha_par / alpha_perp."""
    return np.asarray(alpha_par) / np.asarray(alpha_perp)


def a_max(phi_ci, phi_cf):
    """Eq. 12 with equality (alpha_par = 1): A_max = (phi'_f/phi'_i)^(1/2)."""
    return np.sqrt(np.asarray(phi_cf) / np.asarray(phi_ci))


def a_bound(alpha0):
    """Eq. 13: without prestrain A_max < alpha0^(-3/2)."""
    return np.asarray(alpha0, dtype=float) ** -1.5


def contraction_ratios(lam_par_i, lam_perp_i, lam_par_f, lam_perp_f):
    """Eq. 10-11: (alpha_par, alpha_perp, A) from initial and final stretches."""
    alpha_par = np.asarray(lam_par_f) / lam_par_i
    alpha_perp = np.asarray(lam_perp_f) / lam_perp_i
    return alpha_par, alpha_perp, alpha_par / alpha_perp


# ---------------------------------------------------------------- inversions, phi(chi)
#
# Roots are found in the logit x = ln(phi/(1-phi)), from which both phi and the solvent
# fraction 1-phi follow to full relative precision: a gel at phi = 1 - 1e-9 is resolved as
# well as one at phi = 1e-9, and Eq. 5-6 are satisfied to round-off at either end.

X_MIN, X_MAX = -740.0, 740.0


def phi_of(x):
    """phi = 1/(1 + e^-x) from the logit x (to full relative precision at both ends)."""
    from scipy.special import expit  # here: an FE run needs no scipy.special

    return expit(np.asarray(x, dtype=float))


def one_minus_phi_of(x):
    """1 - phi = 1/(1 + e^x), accurate where phi is close to 1."""
    return phi_of(-np.asarray(x, dtype=float))


def logit(phi):
    phi = np.asarray(phi, dtype=float)
    return np.log(phi) - np.log1p(-phi)


def _chi_mixing_x(x):
    """chi_mixing at phi = phi_of(x), with ln(1-phi) = -ln(1 + e^x) taken exactly."""
    x = np.asarray(x, dtype=float)
    phi = phi_of(x)
    out = np.atleast_1d((np.logaddexp(0.0, x) - phi) / phi**2)
    small = np.atleast_1d(phi < 1e-3)
    if small.any():
        out[small] = chi_mixing(np.atleast_1d(phi)[small])
    return out.reshape(np.shape(phi))


def chi_free_x(x, nv_vm):
    """Eq. 5 as a function of the logit x."""
    phi = phi_of(x)
    return 0.5 * nv_vm * (1 / phi - 2 * phi ** (-5 / 3)) + _chi_mixing_x(x)


def chi_constrained_x(x, nv_vm, lam_par):
    """Eq. 6 as a function of the logit x."""
    phi = phi_of(x)
    return 0.5 * nv_vm * (1 / phi - 2 / (phi**2 * lam_par)) + _chi_mixing_x(x)


def _expand(fun, target, start, step):
    """Move x from ``start`` by ``step`` until fun(x) - target changes sign (fun -> -inf at
    X_MIN and +inf at X_MAX); stops at the end of the representable range."""
    x = np.array(start, dtype=float, copy=True)
    for _ in range(int((X_MAX - X_MIN) / abs(step)) + 1):
        bad = (fun(x) - target) * np.sign(step) <= 0
        if not bad.any():
            break
        x = np.where(bad, np.clip(x + step, X_MIN, X_MAX), x)
    return x


def _g_free(x, chi, nv_vm):
    """Eq. 5 - chi and its x-derivative: d chi/d phi = n/(2 phi^2)(10/3 phi^-2/3 - 1) + p/phi^3."""
    phi, psi = phi_of(x), one_minus_phi_of(x)
    dchi = 0.5 * nv_vm / phi**2 * (10 / 3 * phi ** (-2 / 3) - 1) + _p(phi) / phi**3
    return chi_free_x(x, nv_vm) - chi, dchi * phi * psi


def _g_constrained(x, chi, nv_vm, lam_par):
    """Eq. 6 - chi and its x-derivative (d chi/d phi = h/phi^3, d phi/dx = phi (1 - phi))."""
    phi, psi = phi_of(x), one_minus_phi_of(x)
    return chi_constrained_x(x, nv_vm, lam_par) - chi, _h(phi, nv_vm, lam_par) * psi / phi**2


def phi_free_x(chi, nv_vm):
    """Eq. 5 inverted, as the logit of the unique phi of a free gel at chi."""
    chi, nv_vm = np.broadcast_arrays(np.asarray(chi, float), np.asarray(nv_vm, float))
    fun = lambda x: chi_free_x(x, nv_vm)  # noqa: E731
    zero = np.zeros(chi.shape)
    lo, hi = _expand(fun, chi, zero, -8.0), _expand(fun, chi, zero, 8.0)
    return newton_bracketed(_g_free, lo, hi, args=(chi, nv_vm))


def phi_free(chi, nv_vm):
    """Eq. 5 inverted: the unique phi of a free gel at chi."""
    return phi_of(phi_free_x(chi, nv_vm))


def _p(phi):
    """p(phi) = phi^3 d chi_mixing/d phi = 2 ln(1-phi) + phi/(1-phi) + phi (series when small)."""
    phi = np.asarray(phi, dtype=float)
    out = np.atleast_1d(2 * np.log1p(-phi) + phi / (1 - phi) + phi)
    small = np.atleast_1d(phi < 1e-3)
    if small.any():
        q = np.atleast_1d(phi)[small]
        out[small] = q**3 * (1 / 3 + q * (1 / 2 + q * (3 / 5 + q * 2 / 3)))
    return out.reshape(phi.shape)


def _h(phi, nv_vm, lam_par):
    """phi^3 d chi_constrained/d phi (convex in phi, see module docstring)."""
    return _p(phi) + 0.5 * nv_vm * (4 / lam_par - np.asarray(phi, dtype=float))


def _h_dh(phi, nv_vm, lam_par):
    """h and dh/dphi = phi^2/(1-phi)^2 - nv_vm/2."""
    return _h(phi, nv_vm, lam_par), (phi / (1 - phi)) ** 2 - 0.5 * nv_vm


def critical_points(nv_vm, lam_par):
    """(phi_a, phi_b): local max and min of Eq. 6 in phi; NaN where it is monotonic."""
    nv_vm, lam_par = np.broadcast_arrays(np.asarray(nv_vm, float), np.asarray(lam_par, float))
    s = np.sqrt(nv_vm / 2)
    phi_star = s / (1 + s)
    two = _h(phi_star, nv_vm, lam_par) < 0
    n2, l2, ps = nv_vm[two], lam_par[two], phi_star[two]
    phi_a = np.full(nv_vm.shape, np.nan)
    phi_b = np.full(nv_vm.shape, np.nan)
    phi_a[two] = newton_bracketed(_h_dh, np.full(ps.shape, PHI_MIN), ps, args=(n2, l2))
    phi_b[two] = newton_bracketed(_h_dh, ps, np.full(ps.shape, PHI_MAX), args=(n2, l2))
    return phi_a, phi_b


def phi_constrained_roots(chi, nv_vm, lam_par, guess=None):
    """All roots of Eq. 6 at chi: array (..., 3) = (swollen, unstable, collapsed branch).

    Where Eq. 6 is monotonic the single root is put in the first (swollen) slot and the
    others are NaN. ``guess`` (a phi near the root) only speeds the search up.
    See :func:`phi_constrained_roots_x` for the logits.
    """
    g = None if guess is None else logit(guess)
    return phi_of(phi_constrained_roots_x(chi, nv_vm, lam_par, g))


def phi_constrained_roots_x(chi, nv_vm, lam_par, guess=None):
    """The roots of :func:`phi_constrained_roots` as logits x = ln(phi/(1-phi)); ``guess``
    is a logit near the root of monotonic cases."""
    chi, nv_vm, lam_par, guess = np.broadcast_arrays(
        *(np.asarray(a, float) for a in (chi, nv_vm, lam_par, 0.0 if guess is None else guess)))
    phi_a, phi_b = critical_points(nv_vm, lam_par)
    mono = np.isnan(phi_a)
    out = np.full(chi.shape + (3,), np.nan)
    if mono.any():
        m = mono
        out[m, 0] = _roots_monotonic(chi[m], nv_vm[m], lam_par[m], guess[m])
    if (~mono).any():
        m = ~mono
        out[m] = _roots_folded(chi[m], nv_vm[m], lam_par[m], logit(phi_a[m]), logit(phi_b[m]))
    return out


def _roots_monotonic(chi, nv_vm, lam_par, guess):
    fun = lambda x: chi_constrained_x(x, nv_vm, lam_par)  # noqa: E731
    lo, hi = _expand(fun, chi, guess, -1.0), _expand(fun, chi, guess, 1.0)
    return newton_bracketed(_g_constrained, lo, hi, args=(chi, nv_vm, lam_par), x0=guess)


def _roots_folded(chi, nv_vm, lam_par, a, b):
    """Roots on (0, a], [a, b], [b, 1) (as logits) where Eq. 6 rises, falls, rises."""
    fun = lambda x: chi_constrained_x(x, nv_vm, lam_par)  # noqa: E731
    chi_a, chi_b = fun(a), fun(b)
    args = (chi, nv_vm, lam_par)
    r1 = newton_bracketed(_g_constrained, _expand(fun, chi, a, -8.0), a, args=args)
    r2 = newton_bracketed(_g_constrained, a, b, args=args)
    r3 = newton_bracketed(_g_constrained, b, _expand(fun, chi, b, 8.0), args=args)
    r1 = np.where(chi <= chi_a, r1, np.nan)
    r2 = np.where((chi <= chi_a) & (chi >= chi_b), r2, np.nan)
    r3 = np.where(chi >= chi_b, r3, np.nan)
    return np.stack([r1, r2, r3], axis=-1)
