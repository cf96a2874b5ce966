"""Free and constrained equilibria, and the A_max protocol, for any mixing model (phi-dependent chi).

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
(heating beyond it makes the gel contract). Where ds/dphi <= 0 on that branch the free gel has a
volume transition and the point is flagged ("not monotonic").

*Held gel, phi at fixed (lam_par, s).* Write P(phi; s) = n phi/2 + Pi_mix(phi, s); the constrained
relation is P(phi) = n/lam_par. dP/dphi = n/2 + phi f_mix'' does not depend on lam_par: its zeros
(the critical points, a property of (s, n) alone) cut (0, 1) into stretches on which P is
monotonic, alternately stable (P rising: the first and last) and unstable. Each stretch holds at
most one root, found by a bracketed solver: roots are returned by stretch,
``(..., 3)`` = (swollen, unstable, collapsed) like :func:`flory_rehner.phi_constrained_roots`
(more slots if a model has several unstable stretches).

*Following the state.* Where several roots exist on the way, the held gel is followed
continuously, first in eps_par from the unstretched gel (phi'_i = phi_i at eps_par = 0) at s_i, then
in the stimulus from s_i to s_f at fixed lam_par, always on the stable root nearest the previous
state; the walk uses a table of P on a fine phi grid, the end states are then refined exactly.
A step that crosses a critical point (the previous stable branch has ended) is a jump, noted.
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
#: steps of the eps_par continuation; points of the global stimulus grid of the stimulus walk
EPS_STEPS, STIM_STEPS = 40, 120
#: phi points of the table the continuation walks on
WALK_SCAN = 400
#: boiling point of water at 1 atm: above it the experiment needs pressurised water
T_BOIL = 373.15
#: free-curve samples between phi_i and phi_f for the monotonicity check
MONO_SAMPLES = 12


# ----------------------------------------------------------------------------- helpers

def _arr(*a):
    return np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in a))


def _pressure(model, phi, s, nv_vm):
    """P = n phi/2 + Pi_mix(phi, s); the held gel at lam_par satisfies P = n/lam_par."""
    return 0.5 * nv_vm * phi + thermo.pi_mix(model, phi, s)


def _phi_scan(num=None):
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
    grid = _phi_scan()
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
            bad = ~(_pressure(model, 1 - gap, s, nv_vm) > v)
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
        Pe = _pressure(model, ends, ss[:, None], nn[:, None]) - vv[:, None]
    a, b = Pe[:, :-1], Pe[:, 1:]
    has = np.isfinite(a) & np.isfinite(b) & ((a <= 0) & (b >= 0) | (a >= 0) & (b <= 0))
    el, j = np.nonzero(has)
    out = np.full((flat, nslot), np.nan)
    if el.size:
        def fun(p, s_, n_, v_):
            return _pressure(model, p, s_, n_) - v_

        with np.errstate(all="ignore"):
            r = bracketed_root(fun, ends[el, j], ends[el, j + 1], args=(ss[el], nn[el], vv[el]))
        out[el, j] = r
    return out.reshape(*shape, nslot)


# ----------------------------------------------------------------------------- continuation

def _walk(tab, rows, v, phi0, row0):
    """Follow the stable root of P(phi) = v along steps (rows[:, k], v[:, k]) from phi0.

    ``tab["P"][r]`` is P on ``tab["grid"]`` at table row r; ``row0`` the row of the start. Returns (phi, jumped): the approximate
    final state and whether any step crossed a stretch where P falls (a critical point).
    Vectorised over cells.
    """
    grid, Ptab, dectab = tab["grid"], tab["P"], tab["dec"]
    ncell, nstep = rows.shape
    lg = np.log(grid)
    dlg = np.diff(lg)
    phi = phi0.copy()
    jumped = np.zeros(ncell, dtype=bool)
    ar = np.arange(ncell)
    for k in range(nstep):
        r = rows[:, k]
        D = Ptab[r] - v[:, k, None]
        up = (D[:, :-1] < 0) & (D[:, 1:] >= 0)   # rising crossings: stable roots
        with np.errstate(all="ignore"):
            t = np.clip(-D[:, :-1] / (D[:, 1:] - D[:, :-1]), 0, 1)
        lr = lg[:-1] + t * dlg
        dist = np.where(up, np.abs(lr - np.log(phi)[:, None]), np.inf)
        kbest = np.argmin(dist, axis=1)
        found = np.isfinite(dist[ar, kbest])
        new = np.where(found, np.exp(lr[ar, kbest]), phi)
        # a jump: P falls somewhere between the old and the new state, both at the previous and
        # at this step (the unstable stretch lay in the way: the old branch ended)
        # (grid intervals strictly between the two states: the end intervals may straddle a
        # critical point that the exact roots lie just beyond)
        i_old = np.searchsorted(grid, phi) - 1
        i_new = np.searchsorted(grid, new) - 1
        lo_i = np.clip(np.minimum(i_old, i_new) + 1, 0, grid.size - 1)
        hi_i = np.clip(np.maximum(i_old, i_new), 0, grid.size - 1)
        hi_i = np.maximum(hi_i, lo_i)
        prev_r = rows[:, k - 1] if k else row0
        cross = ((dectab[r][ar, hi_i] - dectab[r][ar, lo_i] > 0)
                 & (dectab[prev_r][ar, hi_i] - dectab[prev_r][ar, lo_i] > 0))
        jumped |= found & cross
        phi = new
    return phi, jumped


def _pick_nearest_stable(roots, target):
    stable = roots[..., 0::2]
    dist = np.abs(np.log(stable) - np.log(target)[..., None])
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=-1)
    out = np.take_along_axis(stable, k[..., None], axis=-1)[..., 0]
    return np.where(np.isfinite(np.min(dist, axis=-1)), out, np.nan)


def amax_grid_generic(model, alpha0, nv_vm, phi_i, eps_par):
    """The A_max protocol of :mod:`protocol` for any mixing model, vectorised over the grid.

    Returns the dict of :func:`protocol.amax_grid` (phi_i, eps_par, nv_vm, alpha0, s_i, s_f, phi_f,
    lam_par, phi_ci, phi_cf, A_max, reason, note) plus ``n_roots_i``/``n_roots_f`` (number of
    held-gel roots at s_i, s_f) and ``jump`` (bool).
    """
    alpha0, nv_vm, phi_i, eps_par = _arr(alpha0, nv_vm, phi_i, eps_par)
    shape = phi_i.shape
    phi_f = phi_i / alpha0**3
    reason = np.full(shape, "", dtype=object)
    notes = [[] for _ in range(phi_i.size)]
    valid = phi_f < 1
    reason[~valid] = "phi_f = phi_i/alpha0^3 >= 1: the free gel cannot contract that far"
    lam_par = fr.lam_par_of(phi_i, eps_par)

    # free gel: s_i, s_f on unique (phi, n)
    pf = np.where(valid, phi_f, 0.5)
    key = np.stack([np.concatenate([phi_i.ravel(), pf.ravel()]),
                    np.concatenate([nv_vm.ravel(), nv_vm.ravel()])], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    fs = free_stimulus(model, uk[:, 1], uk[:, 0])
    inv = inv.ravel()
    s_i = fs["s"][inv[:phi_i.size]].reshape(shape)
    s_f = np.where(valid, fs["s"][inv[phi_i.size:]].reshape(shape), np.nan)
    reason[valid & np.isnan(s_i)] = fs["reason"][inv[:phi_i.size]].reshape(shape)[valid & np.isnan(s_i)]
    bad_f = valid & ~np.isnan(s_i) & np.isnan(s_f)
    reason[bad_f] = "no contracting root of the free relation at phi_f"

    # monotonic free curve on [phi_i, phi_f] (per unique (phi_i, phi_f, n))
    k2 = np.stack([phi_i.ravel(), pf.ravel(), nv_vm.ravel()], axis=1)
    u2, inv2 = np.unique(k2, axis=0, return_inverse=True)
    t = np.linspace(0, 1, MONO_SAMPLES)
    ph = np.exp(np.log(u2[:, :1]) + t[None, :] * (np.log(u2[:, 1:2]) - np.log(u2[:, :1])))
    fm = free_stimulus(model, u2[:, 2:3], ph)
    mono_u = fm["monotonic"].all(axis=1) & (np.diff(fm["s"], axis=1) > 0).all(axis=1)
    mono = mono_u[inv2.ravel()].reshape(shape)
    ok = valid & np.isfinite(s_i) & np.isfinite(s_f)
    for i in np.flatnonzero((ok & ~mono).ravel()):
        notes[i].append("free T(phi) not monotonic on [phi_i, phi_f]" if model.stimulus == "T"
                        else f"free {model.stimulus}(phi) not monotonic on [phi_i, phi_f]")
    if model.stimulus == "T":
        for i in np.flatnonzero((ok & (np.fmax(s_i, s_f) > T_BOIL)).ravel()):
            notes[i].append("T above 373 K (pressurised water)")

    # held gel: exact roots at s_i and s_f
    si_, sf_ = np.where(ok, s_i, s_i[ok].mean() if ok.any() else 0.0), np.where(ok, s_f, 0.0)
    sf_ = np.where(ok, s_f, si_)
    crit_i = _crit_unique(model, nv_vm, si_)
    crit_f = _crit_unique(model, nv_vm, sf_)
    roots_i = constrained_phi_roots_generic(model, nv_vm, lam_par, si_, crit=crit_i)
    roots_f = constrained_phi_roots_generic(model, nv_vm, lam_par, sf_, crit=crit_f)
    n_i = np.isfinite(roots_i).sum(axis=-1)
    n_f = np.isfinite(roots_f).sum(axis=-1)
    phi_ci = roots_i[..., 0].copy()
    phi_cf = roots_f[..., 0].copy()
    jump = np.zeros(shape, dtype=bool)

    need = np.isfinite(crit_i).any(axis=-1) | np.isfinite(crit_f).any(axis=-1)
    if ok.any():
        ci, cf, jmp, fol = _follow_generic(model, nv_vm[ok], phi_i[ok], lam_par[ok], si_[ok], sf_[ok],
                                           roots_i[ok], roots_f[ok], need[ok])
        phi_ci[ok], phi_cf[ok], jump[ok] = ci, cf, jmp
        for i in np.flatnonzero(ok.ravel())[jmp]:
            notes[i].append("volume transition on the path: branch jump")
    phi_ci = np.where(ok, phi_ci, np.nan)
    phi_cf = np.where(ok, phi_cf, np.nan)
    reason[ok & np.isnan(phi_ci)] = "no representable root of the held-gel relation at s_i"
    reason[ok & ~np.isnan(phi_ci) & np.isnan(phi_cf)] = "no representable root of the held-gel relation at s_f"
    note = np.array(["; ".join(n) for n in notes], dtype=object).reshape(shape)
    return dict(phi_i=phi_i, eps_par=eps_par, nv_vm=nv_vm, alpha0=alpha0,
                s_i=np.where(valid, s_i, np.nan), s_f=s_f, phi_f=np.where(valid, phi_f, np.nan),
                lam_par=lam_par, phi_ci=phi_ci, phi_cf=phi_cf, A_max=fr.a_max(phi_ci, phi_cf),
                reason=reason, note=note, n_roots_i=np.where(ok, n_i, 0),
                n_roots_f=np.where(ok, n_f, 0), jump=jump)


def _crit_unique(model, nv_vm, s):
    """critical_points over the unique (s, n) pairs of the inputs, broadcast back."""
    key = np.stack([s.ravel(), nv_vm.ravel()], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    c = critical_points(model, uk[:, 1], uk[:, 0])
    return c[inv.ravel()].reshape(*s.shape, c.shape[-1])


def _stim_grid(lo, hi):
    return np.linspace(lo, hi, STIM_STEPS) if hi > lo else np.array([lo])


def _follow_table(model, n, s_i, s_f):
    """Table of P(phi_grid) at the unique s_i, a global stimulus grid, the unique s_f (one n)."""
    ui, inv_i = np.unique(s_i, return_inverse=True)
    uf, inv_f = np.unique(s_f, return_inverse=True)
    g = _stim_grid(min(ui.min(), uf.min()), max(ui.max(), uf.max()))
    svals = np.concatenate([ui, g, uf])
    grid = _phi_scan(WALK_SCAN)
    with np.errstate(all="ignore"):
        Ptab = _pressure(model, grid[None, :], svals[:, None], n)
    dec = np.concatenate([np.zeros((svals.size, 1), int), np.cumsum(np.diff(Ptab, axis=1) < 0, axis=1)],
                         axis=1)
    return dict(grid=grid, P=Ptab, dec=dec, g=g, row_i=inv_i.ravel(), row_f=ui.size + g.size + inv_f.ravel(),
                g0=ui.size)


def _follow_generic(model, nv_vm, phi_i, lam_par, s_i, s_f, roots_i, roots_f, need):
    """Continuation in eps_par at s_i, then in s at lam_par, where ``need`` or where the table shows
    a non-monotonic P on the path; returns exact (phi_ci, phi_cf, jump, followed)."""
    ncell = phi_i.size
    lam0 = phi_i ** (-1 / 3)
    phi_ci = roots_i[..., 0].copy()
    phi_cf = roots_f[..., 0].copy()
    jumped = np.zeros(ncell, dtype=bool)
    followed = np.zeros(ncell, dtype=bool)
    for n in np.unique(nv_vm):
        m = np.flatnonzero(nv_vm == n)
        tab = _follow_table(model, n, s_i[m], s_f[m])
        g, g0 = tab["g"], tab["g0"]
        a, b = s_i[m], s_f[m]
        between = (g[None, :] > np.minimum(a, b)[:, None]) & (g[None, :] < np.maximum(a, b)[:, None])
        nonmono_g = tab["dec"][g0:g0 + g.size, -1] > 0
        need_m = (need[m] | (between & nonmono_g[None, :]).any(axis=1)
                  | (tab["dec"][tab["row_i"], -1] > 0) | (tab["dec"][tab["row_f"], -1] > 0))
        m, a, b, between = m[need_m], a[need_m], b[need_m], between[need_m]
        if m.size == 0:
            continue
        row_i, row_f = tab["row_i"][need_m], tab["row_f"][need_m]
        # 1) eps_par from 0 to its value at s_i: v = n/lam from n/lam0 to n/lam_par
        tk = np.linspace(0, 1, EPS_STEPS + 1)[1:]
        lam_k = lam0[m, None] + tk[None, :] * (lam_par[m] - lam0[m])[:, None]
        rows = np.repeat(row_i[:, None], tk.size, axis=1)
        phi_a, j1 = _walk(tab, rows, n / lam_k, phi_i[m].copy(), row_i)
        ci = _pick_nearest_stable(roots_i[m], phi_a)
        # 2) s from s_i to s_f at lam_par: the global grid points strictly between, then s_f
        L = int(between.sum(axis=1).max()) + 1
        rows = np.empty((m.size, L), dtype=int)
        gi = np.arange(g.size)
        for c in range(m.size):
            idx = gi[between[c]]
            if b[c] < a[c]:
                idx = idx[::-1]
            seq = np.concatenate([g0 + idx, [row_f[c]]])
            rows[c] = np.concatenate([seq, np.full(L - seq.size, row_f[c])])
        v = np.repeat((n / lam_par[m])[:, None], L, axis=1)
        phi_b, j2 = _walk(tab, rows, v, ci.copy(), row_i)
        cf = _pick_nearest_stable(roots_f[m], phi_b)
        phi_ci[m], phi_cf[m], jumped[m], followed[m] = ci, cf, j1 | j2, True
    return phi_ci, phi_cf, jumped, followed
