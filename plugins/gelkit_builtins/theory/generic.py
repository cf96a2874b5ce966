"""Free and constrained equilibria for any mixing model (phi-dependent chi).

The equilibrium relations are those of Eq. 5-6 with chi replaced by chi_bar (paper Eq. 14 in its
consistent, osmotic form; :func:`gelkit.thermo.chi_bar`):

    free gel              chi_bar(phi, s) = chi_free(phi)             (Pi_mix = n (phi^1/3 - phi/2))
    held at lam_par       chi_bar(phi, s) = chi_constrained(phi, lam_par)  (Pi_mix = n (1/lam_par - phi/2))

with n = Nv/V_m. Nothing here knows the model beyond ``f_mix`` (and its derivatives when it has
them) and ``stimulus_bounds``; for constant chi it reproduces the closed forms of
:mod:`gelkit_builtins.theory.flory_rehner`.

Branches
--------
*Free gel, stimulus as a function of phi.* At fixed phi, chi_bar(phi, s) - chi_free(phi) may cross
zero several times in s (PEO: the LCST branch and the upper branch of the closed loop). All roots
inside ``stimulus_bounds`` are found (scan, then bracketed refinement) and reported; the
*contracting* branch is the lowest root at which chi_bar rises through chi_free on raising s
(raising the stimulus beyond it makes the gel contract: heating, for PEO). Where ds/dphi <= 0 on that branch the free gel has a
volume transition and the point is flagged ("not monotonic").

*Held gel, phi at fixed (lam_par, s).* Write P(phi; s) = n phi/2 + Pi_mix(phi, s); the constrained
relation is P(phi) = n/lam_par. dP/dphi = n/2 + phi f_mix'' does not depend on lam_par: its zeros
(the critical points, a property of (s, n) alone) cut (0, 1) into stretches on which P is
monotonic, alternately stable (P rising: the first and last) and unstable. Each stretch holds at
most one root, found by a bracketed solver: roots are returned by stretch,
``(..., 3)`` = (swollen, unstable, collapsed) like :func:`flory_rehner.phi_constrained_roots`
(more slots if a model has several unstable stretches).

The A_max procedure built on these equilibria, with its continuation of the held gel through
several roots, is :mod:`gelkit_builtins.theory.amax`.
"""

from __future__ import annotations

import numpy as np

from gelkit import thermo
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory.roots import bracketed_root

#: points of the scan of the stimulus range for roots of the free (or held) relation
STIMULUS_SCAN = 161
#: phi scan for critical points: uniform in logit(phi) over [PHI_SCAN_LO, 1 - PHI_SCAN_HI_GAP]
PHI_SCAN = 400
PHI_SCAN_LO, PHI_SCAN_HI_GAP = 1e-5, 1e-7
#: smallest phi a held-gel root is sought at
PHI_LO = 1e-12


# ----------------------------------------------------------------------------- helpers

def _arr(*a):
    return np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in a))


def pressure(model, phi, s, nv_vm):
    """P = n phi/2 + Pi_mix(phi, s); the held gel at lam_par satisfies P = n/lam_par."""
    return 0.5 * nv_vm * phi + thermo.pi_mix(model, phi, s)


def phi_scan(num=None):
    """phi points uniform in logit(phi) over [PHI_SCAN_LO, 1 - PHI_SCAN_HI_GAP] (default PHI_SCAN)."""
    t = np.linspace(np.log(PHI_SCAN_LO / (1 - PHI_SCAN_LO)), np.log((1 - PHI_SCAN_HI_GAP) / PHI_SCAN_HI_GAP),
                    num or PHI_SCAN)
    return 1.0 / (1.0 + np.exp(-t))


def _compact_roots(values, idx, shape, nmax, order_by=None):
    """Scatter values (flat, with their element index) into (..., nmax), NaN-padded, in ascending
    order of ``order_by`` (default: the values) within each element."""
    out = np.full((int(np.prod(shape, dtype=int)), max(nmax, 1)), np.nan)
    roots_flat = values
    if idx.size:
        order = np.lexsort((values if order_by is None else order_by, idx))
        idx, roots_flat = idx[order], roots_flat[order]
        start = np.searchsorted(idx, idx, side="left")
        slot = np.arange(idx.size) - start
        out[idx, slot] = roots_flat
    return out.reshape(*shape, max(nmax, 1))


# ----------------------------------------------------------------------------- stimulus roots

def stimulus_roots(model, phi, chi_target, num: int = STIMULUS_SCAN):
    """All s in ``model.stimulus_bounds`` with chi_bar(phi, s) = chi_target, vectorised.

    Returns (roots, rising): arrays (..., K) ascending and NaN-padded; ``rising`` is True where
    chi_bar - chi_target increases through zero with s.
    """
    phi, chi_target = _arr(phi, chi_target)
    shape = phi.shape
    p, c = phi.ravel(), chi_target.ravel()
    lo, hi = model.stimulus_bounds
    grid = np.linspace(lo, hi, num)
    with np.errstate(all="ignore"):
        R = thermo.chi_bar(model, p[:, None], grid[None, :]) - c[:, None]
    pos = R >= 0
    ok = np.isfinite(R)
    sc = (pos[:, :-1] != pos[:, 1:]) & ok[:, :-1] & ok[:, 1:]
    el, j = np.nonzero(sc)
    if el.size:
        def fun(s, pp, cc):
            return thermo.chi_bar(model, pp, s) - cc

        with np.errstate(all="ignore"):
            r = bracketed_root(fun, grid[j], grid[j + 1], args=(p[el], c[el]))
    else:
        r = np.empty(0)
    good = np.isfinite(r)
    el, j, r = el[good], j[good], r[good]
    nmax = int(np.bincount(el, minlength=p.size).max()) if el.size else 1
    roots = _compact_roots(r, el, shape, nmax)
    rising = _compact_roots(np.where(pos[el, j + 1], 1.0, 0.0), el, shape, nmax, order_by=r) == 1.0
    return roots, rising


def _slope(model, phi, s, target_fun, rel=1e-6):
    """ds/dphi along chi_bar(phi, s) = target(phi), by central differences of the residual."""
    dp = rel * np.minimum(phi, 1 - phi)
    lo, hi = model.stimulus_bounds
    ds = rel * max(abs(lo), abs(hi), 1.0)
    with np.errstate(all="ignore"):
        r_phi = ((thermo.chi_bar(model, phi + dp, s) - target_fun(phi + dp))
                 - (thermo.chi_bar(model, phi - dp, s) - target_fun(phi - dp))) / (2 * dp)
        r_s = (thermo.chi_bar(model, phi, s + ds) - thermo.chi_bar(model, phi, s - ds)) / (2 * ds)
        return -r_phi / r_s


def _branch(model, phi, target_fun):
    roots, rising = stimulus_roots(model, phi, target_fun(phi))
    first = np.argmax(rising, axis=-1)
    has = rising.any(axis=-1)
    s = np.where(has, np.take_along_axis(roots, first[..., None], axis=-1)[..., 0], np.nan)
    slope = np.where(has, _slope(model, phi, np.where(has, s, np.mean(model.stimulus_bounds)),
                                 target_fun), np.nan)
    return dict(s=s, roots=roots, rising=rising, n_roots=np.isfinite(roots).sum(axis=-1),
                dsdphi=slope, monotonic=has & (slope > 0))


def free_stimulus(model, nv_vm, phi):
    """Stimulus of the free gel at phi, on the contracting branch; all roots and flags.

    Returns a dict of arrays (shape of the broadcast inputs unless noted):
    ``s`` the contracting-branch stimulus (NaN if none in ``stimulus_bounds``),
    ``roots`` (..., K) every root, ascending; ``rising`` (..., K) whether chi_bar rises through
    chi_free there; ``n_roots``; ``dsdphi`` the slope of the branch; ``monotonic`` (dsdphi > 0:
    heating contracts the gel continuously); ``reason`` ("" where s was found).
    """
    phi, nv_vm = _arr(phi, nv_vm)
    out = _branch(model, phi, lambda p: fr.chi_free(p, nv_vm))
    reason = np.full(phi.shape, "", dtype=object)
    reason[np.isnan(out["s"])] = (f"no contracting root of the free relation for "
                                  f"{model.stimulus} in {tuple(model.stimulus_bounds)}")
    out["reason"] = reason
    return out


def constrained_stimulus(model, nv_vm, lam_par, phi):
    """Stimulus of a gel held at lam_par at phi: like :func:`free_stimulus`, for Eq. 6."""
    phi, nv_vm, lam_par = _arr(phi, nv_vm, lam_par)
    return _branch(model, phi, lambda p: fr.chi_constrained(p, nv_vm, lam_par))


# ----------------------------------------------------------------------------- held-gel roots

def critical_points(model, nv_vm, s):
    """Zeros in phi of dP/dphi = n/2 + phi f_mix''(phi, s): array (..., K), ascending, NaN-padded.

    They depend on (s, nv_vm) only; between them P(phi) is monotonic (see module docstring).
    """
    s, nv_vm = _arr(s, nv_vm)
    shape = s.shape
    ss, nn = s.ravel(), nv_vm.ravel()
    grid = phi_scan()
    with np.errstate(all="ignore"):
        C = 0.5 * nn[:, None] + grid[None, :] * thermo.d2f_mix(model, grid[None, :], ss[:, None])
    neg = C < 0
    sc = neg[:, :-1] != neg[:, 1:]
    el, j = np.nonzero(sc)
    if el.size:
        def fun(p, s_, n_):
            return 0.5 * n_ + p * thermo.d2f_mix(model, p, s_)

        with np.errstate(all="ignore"):
            r = bracketed_root(fun, grid[j], grid[j + 1], args=(ss[el], nn[el]))
        good = np.isfinite(r)
        el, r = el[good], r[good]
    else:
        r = np.empty(0)
    nmax = int(np.bincount(el, minlength=ss.size).max()) if el.size else 0
    out = _compact_roots(r, el, shape, nmax)
    return out if nmax else out[..., :0]


def _upper_end(model, nv_vm, s, v):
    """phi_hi < 1 with P(phi_hi) > v (P -> +inf as phi -> 1)."""
    gap = np.full(np.shape(v), 1e-3)
    for _ in range(40):
        with np.errstate(all="ignore"):
            bad = ~(pressure(model, 1 - gap, s, nv_vm) > v)
        if not bad.any():
            break
        gap = np.where(bad, gap * 0.125, gap)
    return np.minimum(1 - gap, fr.PHI_MAX)


def constrained_phi_roots_generic(model, nv_vm, lam_par, s, crit=None):
    """All roots of the held-gel relation at (lam_par, s): (..., max(3, K+1)), one slot per stretch.

    Slot j holds the root on the j-th monotonic stretch of P (NaN if none): slot 0 the swollen
    branch, then alternately unstable (odd) and stable (even) branches. ``crit`` may pass
    precomputed :func:`critical_points` (broadcastable to the inputs).
    """
    nv_vm, lam_par, s = _arr(nv_vm, lam_par, s)
    shape = s.shape
    if crit is None:
        crit = critical_points(model, nv_vm, s)
    crit = np.broadcast_to(crit, shape + crit.shape[-1:])
    K = crit.shape[-1]
    nslot = max(3, K + 1)
    v = nv_vm / lam_par
    flat = int(np.prod(shape, dtype=int))
    vv, nn, ss = v.ravel(), nv_vm.ravel(), s.ravel()
    cc = crit.reshape(flat, K)
    hi = _upper_end(model, nn, ss, vv)
    ends = np.concatenate([np.full((flat, 1), PHI_LO), cc, np.full((flat, 1), np.nan)], axis=1)
    kc = np.isfinite(cc).sum(axis=1)
    ends[np.arange(flat), kc + 1] = hi
    with np.errstate(all="ignore"):
        Pe = pressure(model, ends, ss[:, None], nn[:, None]) - vv[:, None]
    a, b = Pe[:, :-1], Pe[:, 1:]
    has = np.isfinite(a) & np.isfinite(b) & ((a <= 0) & (b >= 0) | (a >= 0) & (b <= 0))
    el, j = np.nonzero(has)
    out = np.full((flat, nslot), np.nan)
    if el.size:
        def fun(p, s_, n_, v_):
            return pressure(model, p, s_, n_) - v_

        with np.errstate(all="ignore"):
            r = bracketed_root(fun, ends[el, j], ends[el, j + 1], args=(ss[el], nn[el], vv[el]))
        out[el, j] = r
    return out.reshape(*shape, nslot)
