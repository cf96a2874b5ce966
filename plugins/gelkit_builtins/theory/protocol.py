"""The A_max protocol of paper section 3.2 (Fig. 2) and 3.3 (Fig. 3), over grids.

For each (phi_i, eps_par): the free gel sits at phi_i at stimulus s_i; it is held at
lam_par = phi_i^(-1/3) (1 + eps_par) (Eq. 8), reaching phi'_i on the constrained relation (Eq. 6)
at s_i; the stimulus rises to s_f at which the free gel reaches phi_f = phi_i/alpha0^3; the held
gel reaches phi'_f, and A_max = (phi'_f/phi'_i)^(1/2) (Eq. 12 with alpha_par = 1).

Branches: where Eq. 6 has several roots the state is followed continuously, first in eps_par
from the unstretched gel (where phi'_i = phi_i), then in the stimulus from s_i to s_f, staying on
a stable branch until it ends (a volume transition: the point is kept, and flagged).
Missing points carry the reason; nothing is dropped silently.
"""

from __future__ import annotations

import numpy as np

from gelkit_builtins.theory import flory_rehner as fr

#: substeps of the continuation paths where several roots are possible
CONTINUATION_STEPS = 64


def _is_constant_chi(model) -> bool:
    return getattr(model, "stimulus", None) == "chi" and getattr(model, "chi_bar_is_stimulus", False)


def amax_grid(model, alpha0, nv_vm, phi_i, eps_par):
    """A_max and every intermediate of the protocol, broadcast over the inputs.

    Returns a dict of arrays: phi_i, eps_par, nv_vm, s_i, s_f, phi_f, lam_par, phi_ci, phi_cf,
    A_max, bound (= alpha0^-3/2), reason (str, "" where the point is valid), note (str, e.g.
    a branch jump). Dispatches to the closed forms for constant chi, to the generic
    phi-dependent-chi solver otherwise.
    """
    alpha0, nv_vm, phi_i, eps_par = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (alpha0, nv_vm, phi_i, eps_par)))
    shape = phi_i.shape
    flat = [a.ravel() for a in (alpha0, nv_vm, phi_i, eps_par)]
    if _is_constant_chi(model):
        out = _amax_constant_chi(*flat)
    else:
        from gelkit_builtins.theory.generic import amax_grid_generic

        out = amax_grid_generic(model, *flat)
    out["bound"] = fr.a_bound(flat[0])
    return {k: (np.reshape(v, shape) if np.shape(v) == (phi_i.size,) else v) for k, v in out.items()}


def _amax_constant_chi(alpha0, nv_vm, phi_i, eps_par):
    phi_f = phi_i / alpha0**3
    reason = np.full(phi_i.shape, "", dtype=object)
    note = np.full(phi_i.shape, "", dtype=object)
    reason[phi_f >= 1] = "phi_f = phi_i/alpha0^3 >= 1: the free gel cannot contract that far"
    valid = phi_f < 1
    s_i = fr.chi_free(phi_i, nv_vm)
    s_f = np.where(valid, fr.chi_free(np.where(valid, phi_f, 0.5), nv_vm), np.nan)
    lam_par = fr.lam_par_of(phi_i, eps_par)
    x_i = fr.logit(phi_i)
    roots_i = fr.phi_constrained_roots_x(s_i, nv_vm, lam_par, guess=x_i)
    roots_f = fr.phi_constrained_roots_x(np.where(valid, s_f, s_i), nv_vm, lam_par,
                                         guess=np.where(valid, fr.logit(np.where(valid, phi_f, 0.5)), x_i))
    x_ci, x_cf = roots_i[..., 0].copy(), roots_f[..., 0].copy()
    multi = _multiple_on_path(nv_vm, phi_i, lam_par) & valid
    if multi.any():
        ci, cf, jumped = _follow(nv_vm[multi], x_i[multi], lam_par[multi], s_i[multi], s_f[multi])
        x_ci[multi], x_cf[multi] = ci, cf
        note[np.flatnonzero(multi)[jumped]] = "volume transition on the path: branch jump"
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


def _follow(nv_vm, x_i, lam_par, s_i, s_f, steps=CONTINUATION_STEPS):
    """Continuation in lam_par (at s_i) then in the stimulus (at lam_par) on stable branches;
    states are logits x of phi."""
    lam0 = fr.phi_of(x_i) ** (-1 / 3)
    x = x_i.copy()
    jumped = np.zeros(x.shape, dtype=bool)
    t = np.linspace(0.0, 1.0, steps + 1)[1:]
    for tk in t:  # (1 - t) a + t b: exactly b at t = 1
        lam = (1 - tk) * lam0 + tk * lam_par
        x, j = _nearest_stable(x, fr.phi_constrained_roots_x(s_i, nv_vm, lam))
        jumped |= j
    x_ci = x.copy()
    for tk in t:
        s = (1 - tk) * s_i + tk * s_f
        x, j = _nearest_stable(x, fr.phi_constrained_roots_x(s, nv_vm, lam_par))
        jumped |= j
    return x_ci, x, jumped


def _nearest_stable(prev, roots):
    """Pick the stable root (slot 0 or 2) nearest to ``prev`` (logits); flag a jump where the
    branch ``prev`` was on has ended, i.e. the nearest stable root is far from it."""
    stable = roots[..., [0, 2]]
    dist = np.abs(stable - prev[..., None])
    dist = np.where(np.isnan(dist), np.inf, dist)
    k = np.argmin(dist, axis=-1)
    new = np.take_along_axis(stable, k[..., None], axis=-1)[..., 0]
    return new, np.abs(new - prev) > 0.05
