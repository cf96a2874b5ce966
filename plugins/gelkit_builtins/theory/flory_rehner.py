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
from gelkit_builtins.theory.roots import bracketed_root

#: phi is kept inside [PHI_MIN, PHI_MAX]; the theory is stated for 0 < phi < 1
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

def _expand_down(fun, target, start):
    """Smallest-needed phi_lo in (0, start] with fun(phi_lo) < target (fun -> -inf at 0)."""
    lo = np.array(start, dtype=float, copy=True)
    for _ in range(400):
        bad = fun(lo) >= target
        if not bad.any():
            break
        lo = np.where(bad, lo * 0.125, lo)
    return np.maximum(lo, PHI_MIN)


def _expand_up(fun, target, start):
    """phi_hi in [start, 1) with fun(phi_hi) > target (fun -> +inf at 1); PHI_MAX at most."""
    gap = 1.0 - np.array(start, dtype=float, copy=True)
    for _ in range(60):
        bad = fun(1.0 - gap) <= target
        if not bad.any():
            break
        gap = np.where(bad, gap * 0.125, gap)
    return np.minimum(1.0 - gap, PHI_MAX)


def phi_free(chi, nv_vm):
    """Eq. 5 inverted: the unique phi of a free gel at chi (NaN if phi rounds to 1)."""
    chi, nv_vm = np.broadcast_arrays(np.asarray(chi, float), np.asarray(nv_vm, float))
    fun = lambda p: chi_free(p, nv_vm)  # noqa: E731
    lo = _expand_down(fun, chi, np.full(chi.shape, 0.5))
    hi = _expand_up(fun, chi, np.full(chi.shape, 0.5))
    return bracketed_root(lambda p, c, n: chi_free(p, n) - c, lo, hi, args=(chi, nv_vm))


def _h(phi, nv_vm, lam_par):
    """phi^3 d chi_constrained/d phi (convex in phi, see module docstring)."""
    phi = np.asarray(phi, dtype=float)
    small = phi < 1e-3
    q = np.where(small, phi, 0.0)
    p_series = q**3 / 3 + q**4 / 2 + 3 * q**5 / 5 + 2 * q**6 / 3
    r = np.where(small, 0.5, phi)
    p_exact = 2 * np.log1p(-r) + r / (1 - r) + r
    return np.where(small, p_series, p_exact) + 0.5 * nv_vm * (4 / lam_par - phi)


def critical_points(nv_vm, lam_par):
    """(phi_a, phi_b): local max and min of Eq. 6 in phi; NaN where it is monotonic."""
    nv_vm, lam_par = np.broadcast_arrays(np.asarray(nv_vm, float), np.asarray(lam_par, float))
    s = np.sqrt(nv_vm / 2)
    phi_star = s / (1 + s)
    two = _h(phi_star, nv_vm, lam_par) < 0
    n2, l2, ps = nv_vm[two], lam_par[two], phi_star[two]
    phi_a = np.full(nv_vm.shape, np.nan)
    phi_b = np.full(nv_vm.shape, np.nan)
    phi_a[two] = bracketed_root(_h, np.full(ps.shape, PHI_MIN), ps, args=(n2, l2))
    phi_b[two] = bracketed_root(_h, ps, np.full(ps.shape, PHI_MAX), args=(n2, l2))
    return phi_a, phi_b


def phi_constrained_roots(chi, nv_vm, lam_par):
    """All roots of Eq. 6 at chi: array (..., 3) = (swollen, unstable, collapsed branch).

    Where Eq. 6 is monotonic the single root is put in the first (swollen) slot and the
    others are NaN. A NaN in every slot means no representable root (phi rounds to 1).
    """
    chi, nv_vm, lam_par = np.broadcast_arrays(*(np.asarray(a, float) for a in (chi, nv_vm, lam_par)))
    phi_a, phi_b = critical_points(nv_vm, lam_par)
    mono = np.isnan(phi_a)
    out = np.full(chi.shape + (3,), np.nan)
    if mono.any():
        out[mono, 0] = _roots_monotonic(chi[mono], nv_vm[mono], lam_par[mono])
    if (~mono).any():
        m = ~mono
        out[m] = _roots_folded(chi[m], nv_vm[m], lam_par[m], phi_a[m], phi_b[m])
    return out


def _g(phi, chi, nv_vm, lam_par):
    return chi_constrained(phi, nv_vm, lam_par) - chi


def _roots_monotonic(chi, nv_vm, lam_par):
    fun = lambda p: chi_constrained(p, nv_vm, lam_par)  # noqa: E731
    start = np.full(chi.shape, 0.5)
    lo, hi = _expand_down(fun, chi, start), _expand_up(fun, chi, start)
    return bracketed_root(_g, lo, hi, args=(chi, nv_vm, lam_par))


def _roots_folded(chi, nv_vm, lam_par, a, b):
    """Roots on (0, a], [a, b], [b, 1) where Eq. 6 rises, falls, rises."""
    fun = lambda p: chi_constrained(p, nv_vm, lam_par)  # noqa: E731
    args = (chi, nv_vm, lam_par)
    chi_a, chi_b = fun(a), fun(b)
    r1 = bracketed_root(_g, _expand_down(fun, chi, a), a, args=args)
    r2 = bracketed_root(_g, a, b, args=args)
    r3 = bracketed_root(_g, b, _expand_up(fun, chi, b), args=args)
    r1 = np.where(chi <= chi_a, r1, np.nan)
    r2 = np.where((chi <= chi_a) & (chi >= chi_b), r2, np.nan)
    r3 = np.where(chi >= chi_b, r3, np.nan)
    return np.stack([r1, r2, r3], axis=-1)
