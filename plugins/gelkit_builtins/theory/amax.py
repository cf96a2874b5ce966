"""The A_max procedure of paper section 3.2 (Fig. 2) and 3.3 (Fig. 3), over grids: one procedure,
two back-ends.

For each (phi_i, eps_par): the free gel sits at phi_i at stimulus s_i; it is held at
lam_par = phi_i^(-1/3) (1 + eps_par) (Eq. 8), reaching phi'_i on the constrained relation (Eq. 6)
at s_i; the stimulus rises to s_f at which the free gel reaches phi_f = phi_i/alpha0^3; the held
gel reaches phi'_f, and A_max = (phi'_f/phi'_i)^(1/2) (Eq. 12 with alpha_par = 1).

Back-ends (:func:`amax_grid` picks one from the model's declared ``chi_bar_is_stimulus``):

- *constant chi* (:func:`amax_constant_chi`): the stimulus is chi itself; the closed forms of
  :mod:`gelkit_builtins.theory.flory_rehner` (Eq. 5-6 with their branch analysis), states are
  logits of phi.
- *phi-dependent chi* (:func:`amax_phi_dependent`): Eq. 5-6 with chi replaced by chi_bar
  (Eq. 14) for any model, through the equilibria of :mod:`gelkit_builtins.theory.generic`;
  for constant chi it reproduces the first back-end.

Branches: where the held-gel relation has several roots the state is followed continuously
(:func:`_follow`, shared by both back-ends), first in eps_par from the unstretched gel (where
phi'_i = phi_i) at s_i, then in the stimulus from s_i to s_f at lam_par, staying on a stable
branch until it ends (a volume transition: the point is kept, and flagged). The back-ends differ
only in how one step is taken: the constant-chi one solves Eq. 6 exactly at every step; the
phi-dependent one walks a table of P(phi) = n phi/2 + Pi_mix(phi, s) on a fine phi grid (a step
that crosses a stretch where P falls is a jump) and refines the end states exactly.
Missing points carry the reason; nothing is dropped silently; a model may add its own remarks
about the stimulus path (``path_notes``, :class:`gelkit.interfaces.MixingModelBase`).
"""

from __future__ import annotations

import numpy as np

from gelkit.interfaces import mixing_trait
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory import generic

#: substeps of each leg of the constant-chi continuation where several roots are possible
CONTINUATION_STEPS = 64
#: steps of the eps_par leg of the phi-dependent walk; points of its global stimulus grid
EPS_STEPS, STIM_STEPS = 40, 120
#: phi points of the table the phi-dependent walk steps on
WALK_SCAN = 400
#: free-curve samples between phi_i and phi_f for the monotonicity check
MONO_SAMPLES = 12

CANNOT_CONTRACT = "phi_f = phi_i/alpha0^3 >= 1: the free gel cannot contract that far"
BRANCH_JUMP = "volume transition on the path: branch jump"


def amax_grid(model, alpha0, nv_vm, phi_i, eps_par):
    """A_max and every intermediate of the protocol, broadcast over the inputs.

    Returns a dict of arrays: phi_i, eps_par, nv_vm, s_i, s_f, phi_f, lam_par, phi_ci, phi_cf,
    A_max, bound (= alpha0^-3/2), n_roots_i/n_roots_f (held-gel roots at s_i, s_f), reason
    (str, "" where the point is valid), note (str, e.g. a branch jump). Uses the closed forms
    where the model declares ``chi_bar_is_stimulus``, the phi-dependent back-end otherwise.
    """
    alpha0, nv_vm, phi_i, eps_par = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (alpha0, nv_vm, phi_i, eps_par)))
    shape = phi_i.shape
    flat = [a.ravel() for a in (alpha0, nv_vm, phi_i, eps_par)]
    if mixing_trait(model, "chi_bar_is_stimulus"):
        out = amax_constant_chi(*flat)
    else:
        out = amax_phi_dependent(model, *flat)
    out["bound"] = fr.a_bound(flat[0])
    return {k: (np.reshape(v, shape) if np.shape(v) == (phi_i.size,) else v) for k, v in out.items()}


def _start(alpha0, phi_i, eps_par):
    """The protocol's first steps, common to both back-ends: phi_f (Eq. 9), whether the free gel
    can reach it, lam_par (Eq. 8), and the reason column."""
    phi_f = phi_i / alpha0**3
    valid = phi_f < 1
    reason = np.full(phi_i.shape, "", dtype=object)
    reason[~valid] = CANNOT_CONTRACT
    return phi_f, valid, fr.lam_par_of(phi_i, eps_par), reason


def _follow(state, legs, step, settle=(None, None)):
    """The continuation both back-ends share: the held gel followed leg by leg.

    ``legs`` is (eps_par leg at s_i, stimulus leg at lam_par), each a sequence of stations;
    ``step(state, previous_station, station) -> (state, jumped)`` moves every point one station
    on a stable branch (``previous_station`` is None at the very first step); ``settle[k]``
    refines the state at the end of leg k (None keeps it). Returns ([end of each leg], jumped).
    Vectorised over the points of ``state``.
    """
    jumped = np.zeros(np.shape(state), dtype=bool)
    prev, ends = None, []
    for leg, refine in zip(legs, settle):
        for station in leg:
            state, j = step(state, prev, station)
            jumped |= j
            prev = station
        state = state.copy() if refine is None else refine(state)
        ends.append(state)
    return ends, jumped


# ----------------------------------------------------------------------------- constant chi

def amax_constant_chi(alpha0, nv_vm, phi_i, eps_par):
    """The protocol with the stimulus chi itself (Eq. 5-6 in closed form), on flat inputs."""
    phi_f, valid, lam_par, reason = _start(alpha0, phi_i, eps_par)
    note = np.full(phi_i.shape, "", dtype=object)
    s_i = fr.chi_free(phi_i, nv_vm)
    s_f = np.where(valid, fr.chi_free(np.where(valid, phi_f, 0.5), nv_vm), np.nan)
    x_i = fr.logit(phi_i)
    roots_i = fr.phi_constrained_roots_x(s_i, nv_vm, lam_par, guess=x_i)
    roots_f = fr.phi_constrained_roots_x(np.where(valid, s_f, s_i), nv_vm, lam_par,
                                         guess=np.where(valid, fr.logit(np.where(valid, phi_f, 0.5)), x_i))
    x_ci, x_cf = roots_i[..., 0].copy(), roots_f[..., 0].copy()
    multi = _multiple_on_path(nv_vm, phi_i, lam_par) & valid
    if multi.any():
        ci, cf, jumped = _follow_constant_chi(nv_vm[multi], x_i[multi], lam_par[multi], s_i[multi],
                                              s_f[multi])
        x_ci[multi], x_cf[multi] = ci, cf
        note[np.flatnonzero(multi)[jumped]] = BRANCH_JUMP
    x_cf = np.where(valid, x_cf, np.nan)
    phi_ci, phi_cf = fr.phi_of(x_ci), fr.phi_of(x_cf)
    reason[valid & np.isnan(phi_ci)] = "no representable root of Eq. 6 at chi_i (phi rounds to 1)"
    reason[valid & ~np.isnan(phi_ci) & np.isnan(phi_cf)] = "no representable root of Eq. 6 at chi_f"
    return dict(phi_i=phi_i, eps_par=eps_par, nv_vm=nv_vm, alpha0=alpha0, s_i=s_i, s_f=s_f,
                phi_f=np.where(valid, phi_f, np.nan), lam_par=lam_par, phi_ci=phi_ci,
                phi_cf=phi_cf, x_ci=x_ci, x_cf=x_cf, A_max=fr.a_max(phi_ci, phi_cf),
                n_roots_i=np.sum(~np.isnan(roots_i), axis=-1),
                n_roots_f=np.where(valid, np.sum(~np.isnan(roots_f), axis=-1), 0),
                reason=reason, note=note)


def _multiple_on_path(nv_vm, phi_i, lam_par):
    """Can Eq. 6 have several roots anywhere on the eps path from 0 to eps_par?

    Several roots exist iff h(phi*) < 0, and h decreases with lam_par, so the largest lam_par on
    the path decides: the end point when stretched, the unstretched start when compressed.
    """
    lam_max = np.maximum(lam_par, phi_i ** (-1 / 3))
    return ~np.isnan(fr.critical_points(nv_vm, lam_max)[0])


def _follow_constant_chi(nv_vm, x_i, lam_par, s_i, s_f, steps=CONTINUATION_STEPS):
    """:func:`_follow` with exact roots of Eq. 6 at every station; states are logits x of phi.
    Returns (x_ci, x_cf, jumped)."""
    lam0 = fr.phi_of(x_i) ** (-1 / 3)
    t = np.linspace(0.0, 1.0, steps + 1)[1:]
    # (1 - t) a + t b: exactly b at t = 1
    legs = ([(s_i, (1 - tk) * lam0 + tk * lam_par) for tk in t],
            [((1 - tk) * s_i + tk * s_f, lam_par) for tk in t])

    def step(x, _prev, station):
        s, lam = station
        return _nearest_stable(x, fr.phi_constrained_roots_x(s, nv_vm, lam))

    (x_ci, x_cf), jumped = _follow(x_i.copy(), legs, step)
    return x_ci, x_cf, jumped


def _nearest_stable(prev, roots):
    """Pick the stable root (slot 0 or 2) nearest to ``prev`` (logits); flag a jump where the
    branch ``prev`` was on has ended, i.e. the nearest stable root is far from it."""
    stable = roots[..., [0, 2]]
    dist = np.abs(stable - prev[..., None])
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=-1)
    new = np.take_along_axis(stable, k[..., None], axis=-1)[..., 0]
    return new, np.abs(new - prev) > 0.05


# ----------------------------------------------------------------------------- phi-dependent chi

def amax_phi_dependent(model, alpha0, nv_vm, phi_i, eps_par):
    """The protocol for any mixing model (Eq. 5-6 with chi_bar, Eq. 14), vectorised over the grid.

    Returns the dict of :func:`amax_grid` (without ``bound``) plus ``jump`` (bool).
    """
    alpha0, nv_vm, phi_i, eps_par = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (alpha0, nv_vm, phi_i, eps_par)))
    shape = phi_i.shape
    phi_f, valid, lam_par, reason = _start(alpha0, phi_i, eps_par)
    notes = [[] for _ in range(phi_i.size)]

    # free gel: s_i, s_f on unique (phi, n)
    pf = np.where(valid, phi_f, 0.5)
    key = np.stack([np.concatenate([phi_i.ravel(), pf.ravel()]),
                    np.concatenate([nv_vm.ravel(), nv_vm.ravel()])], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    fs = generic.free_stimulus(model, uk[:, 1], uk[:, 0])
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
    fm = generic.free_stimulus(model, u2[:, 2:3], ph)
    mono_u = fm["monotonic"].all(axis=1) & (np.diff(fm["s"], axis=1) > 0).all(axis=1)
    mono = mono_u[inv2.ravel()].reshape(shape)
    ok = valid & np.isfinite(s_i) & np.isfinite(s_f)
    for i in np.flatnonzero((ok & ~mono).ravel()):
        notes[i].append(f"free {model.stimulus}(phi) not monotonic on [phi_i, phi_f]")
    path_notes = np.broadcast_to(mixing_trait(model, "path_notes")(s_i, s_f), shape)
    for i in np.flatnonzero((ok & (path_notes != "")).ravel()):
        notes[i].append(path_notes.flat[i])

    # held gel: exact roots at s_i and s_f
    si_, sf_ = np.where(ok, s_i, s_i[ok].mean() if ok.any() else 0.0), np.where(ok, s_f, 0.0)
    sf_ = np.where(ok, s_f, si_)
    crit_i = _crit_unique(model, nv_vm, si_)
    crit_f = _crit_unique(model, nv_vm, sf_)
    roots_i = generic.constrained_phi_roots_generic(model, nv_vm, lam_par, si_, crit=crit_i)
    roots_f = generic.constrained_phi_roots_generic(model, nv_vm, lam_par, sf_, crit=crit_f)
    n_i = np.isfinite(roots_i).sum(axis=-1)
    n_f = np.isfinite(roots_f).sum(axis=-1)
    phi_ci = roots_i[..., 0].copy()
    phi_cf = roots_f[..., 0].copy()
    jump = np.zeros(shape, dtype=bool)

    need = np.isfinite(crit_i).any(axis=-1) | np.isfinite(crit_f).any(axis=-1)
    if ok.any():
        ci, cf, jmp, fol = _follow_phi_dependent(model, nv_vm[ok], phi_i[ok], lam_par[ok], si_[ok],
                                                 sf_[ok], roots_i[ok], roots_f[ok], need[ok])
        phi_ci[ok], phi_cf[ok], jump[ok] = ci, cf, jmp
        for i in np.flatnonzero(ok.ravel())[jmp]:
            notes[i].append(BRANCH_JUMP)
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
    c = generic.critical_points(model, uk[:, 1], uk[:, 0])
    return c[inv.ravel()].reshape(*s.shape, c.shape[-1])


def _stim_grid(lo, hi):
    return np.linspace(lo, hi, STIM_STEPS) if hi > lo else np.array([lo])


def _follow_table(model, n, s_i, s_f):
    """Table of P(phi_grid) at the unique s_i, a global stimulus grid, the unique s_f (one n)."""
    ui, inv_i = np.unique(s_i, return_inverse=True)
    uf, inv_f = np.unique(s_f, return_inverse=True)
    g = _stim_grid(min(ui.min(), uf.min()), max(ui.max(), uf.max()))
    svals = np.concatenate([ui, g, uf])
    grid = generic.phi_scan(WALK_SCAN)
    with np.errstate(all="ignore"):
        Ptab = generic.pressure(model, grid[None, :], svals[:, None], n)
    dec = np.concatenate([np.zeros((svals.size, 1), int), np.cumsum(np.diff(Ptab, axis=1) < 0, axis=1)],
                         axis=1)
    return dict(grid=grid, P=Ptab, dec=dec, g=g, row_i=inv_i.ravel(), row_f=ui.size + g.size + inv_f.ravel(),
                g0=ui.size)


def _table_step(tab):
    """One station of the tabulated walk: ``step(phi, prev, (rows, v))`` follows the stable root
    of P(phi) = v at table rows ``rows`` (one per point) from phi, for :func:`_follow`.

    A step jumps where P falls somewhere between the old and the new state both at the previous
    and at this station (the unstable stretch lay in the way: the old branch ended); only grid
    intervals strictly between the two states count (the end intervals may straddle a critical
    point that the exact roots lie just beyond)."""
    grid, Ptab, dectab = tab["grid"], tab["P"], tab["dec"]
    lg = np.log(grid)
    dlg = np.diff(lg)

    def step(phi, prev, station):
        r, v = station
        ar = np.arange(r.size)
        D = Ptab[r] - v[:, None]
        up = (D[:, :-1] < 0) & (D[:, 1:] >= 0)   # rising crossings: stable roots
        with np.errstate(all="ignore"):
            t = np.clip(-D[:, :-1] / (D[:, 1:] - D[:, :-1]), 0, 1)
        lr = lg[:-1] + t * dlg
        dist = np.where(up, np.abs(lr - np.log(phi)[:, None]), np.inf)
        kbest = np.argmin(dist, axis=1)
        found = np.isfinite(dist[ar, kbest])
        new = np.where(found, np.exp(lr[ar, kbest]), phi)
        i_old = np.searchsorted(grid, phi) - 1
        i_new = np.searchsorted(grid, new) - 1
        lo_i = np.clip(np.minimum(i_old, i_new) + 1, 0, grid.size - 1)
        hi_i = np.clip(np.maximum(i_old, i_new), 0, grid.size - 1)
        hi_i = np.maximum(hi_i, lo_i)
        prev_r = r if prev is None else prev[0]
        cross = ((dectab[r][ar, hi_i] - dectab[r][ar, lo_i] > 0)
                 & (dectab[prev_r][ar, hi_i] - dectab[prev_r][ar, lo_i] > 0))
        return new, found & cross

    return step


def _pick_nearest_stable(roots, target):
    stable = roots[..., 0::2]
    dist = np.abs(np.log(stable) - np.log(target)[..., None])
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=-1)
    out = np.take_along_axis(stable, k[..., None], axis=-1)[..., 0]
    return np.where(np.isfinite(np.min(dist, axis=-1)), out, np.nan)


def _follow_phi_dependent(model, nv_vm, phi_i, lam_par, s_i, s_f, roots_i, roots_f, need):
    """:func:`_follow` on the tabulated P, where ``need`` or where the table shows a non-monotonic
    P on the path; end states refined onto the exact roots. Returns (phi_ci, phi_cf, jump, followed)."""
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
        leg_eps = [(row_i, n / lam_k[:, k]) for k in range(tk.size)]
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
        v = n / lam_par[m]
        leg_s = [(rows[:, k], v) for k in range(L)]
        (ci, cf), jmp = _follow(phi_i[m].copy(), (leg_eps, leg_s), _table_step(tab),
                                settle=(lambda phi: _pick_nearest_stable(roots_i[m], phi),
                                        lambda phi: _pick_nearest_stable(roots_f[m], phi)))
        phi_ci[m], phi_cf[m], jumped[m], followed[m] = ci, cf, jmp, True
    return phi_ci, phi_cf, jumped, followed
