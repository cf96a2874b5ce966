"""Thermodynamics derived generically from any model's mixing free energy f_mix(phi, s).

Units: per lattice site (volume v) in kT; pressures in kT/v. For a gel,
F_mix = kT (V/v) f_mix(phi) with phi = V_m/V (Eq. 3-4), so the mixing part of the osmotic
pressure is Pi_mix = phi df_mix/dphi - f_mix, and

    Pi_mix = -ln(1-phi) - phi - chi_bar phi**2                          (defines chi_bar)

which is Eq. 5-6's chi replaced by chi_bar (paper Eq. 14). For constant chi,
chi_bar = chi_eff = chi. A model only supplies f_mix (and, if it can, df_mix and d2f_mix in
closed form); everything here works for any model.
"""

from __future__ import annotations

import numpy as np

#: relative step of the central differences used when a model has no closed-form derivative
FD_STEP = 1e-5
#: relative step of the second difference used when a model has f_mix only (truncation ~h^2, rounding ~eps/h^2)
FD_STEP2 = 1e-3


def minus_log1m_minus_x(phi):
    """-ln(1-phi) - phi, accurate also for tiny phi (a series below 1e-3)."""
    phi = np.asarray(phi, dtype=float)
    out = np.atleast_1d(-np.log1p(-phi) - phi)
    small = np.abs(phi) < 1e-3
    if small.any():
        p = phi[small]
        out[np.atleast_1d(small)] = p * p * (1 / 2 + p * (1 / 3 + p * (1 / 4 + p * (1 / 5 + p / 6))))
    return out.reshape(phi.shape)


def _fd(fun, phi, s, h=FD_STEP):
    """Central difference in phi with a step kept inside (0, 1)."""
    phi = np.asarray(phi, dtype=float)
    dh = h * np.minimum(phi, 1.0 - phi)
    return (fun(phi + dh, s) - fun(phi - dh, s)) / (2 * dh)


def f_mix(model, phi, s):
    """Mixing free energy per site, f_mix(phi, s) (Eq. 3 generalised)."""
    return np.asarray(model.f_mix(np.asarray(phi, dtype=float), s), dtype=float)


def df_mix(model, phi, s):
    """d f_mix / d phi at fixed stimulus (closed form if the model has one)."""
    if hasattr(model, "df_mix"):
        return np.asarray(model.df_mix(np.asarray(phi, dtype=float), s), dtype=float)
    return _fd(lambda p, t: f_mix(model, p, t), phi, s)


def d2f_mix(model, phi, s):
    """d^2 f_mix / d phi^2 at fixed stimulus (closed form if the model has one)."""
    if hasattr(model, "d2f_mix"):
        return np.asarray(model.d2f_mix(np.asarray(phi, dtype=float), s), dtype=float)
    if hasattr(model, "df_mix"):
        return _fd(lambda p, t: df_mix(model, p, t), phi, s)
    # only f_mix: one second difference (a difference of differences would lose ~1e-5)
    phi = np.asarray(phi, dtype=float)
    dh = FD_STEP2 * np.minimum(phi, 1.0 - phi)
    return (f_mix(model, phi + dh, s) - 2 * f_mix(model, phi, s) + f_mix(model, phi - dh, s)) / dh**2


def pi_mix(model, phi, s):
    """Mixing osmotic pressure Pi_mix = phi f' - f in kT/v (so that Pi = -dF/dV)."""
    phi = np.asarray(phi, dtype=float)
    return phi * df_mix(model, phi, s) - f_mix(model, phi, s)


def dpi_mix(model, phi, s):
    """d Pi_mix / d phi = phi f''."""
    phi = np.asarray(phi, dtype=float)
    return phi * d2f_mix(model, phi, s)


def chi_eff(model, phi, s):
    """chi_eff defined by f_mix = (1-phi) ln(1-phi) + chi_eff phi (1-phi)."""
    phi = np.asarray(phi, dtype=float)
    return (f_mix(model, phi, s) - (1 - phi) * np.log1p(-phi)) / (phi * (1 - phi))


def chi_bar(model, phi, s, form: str = "osmotic"):
    """The chi that replaces chi in Eq. 5 and 6 (paper Eq. 14).

    ``form="osmotic"`` (default) is defined from the osmotic pressure,
    chi_bar = (-ln(1-phi) - phi - Pi_mix)/phi^2 = chi_eff - (1-phi) d chi_eff/d phi; it is
    unchanged by adding c*phi to f_mix (which changes no osmotic property).
    ``form="printed"`` is the paper's printed Eq. 14, chi_eff - phi d chi_eff/d phi; it agrees
    with the osmotic form only at phi = 1/2 or where chi_eff does not depend on phi.
    """
    phi = np.asarray(phi, dtype=float)
    if form == "osmotic":
        return (minus_log1m_minus_x(phi) - pi_mix(model, phi, s)) / phi**2
    if form == "printed":
        # exact identity, no finite differences: the osmotic form gives
        # d chi_eff/d phi = (chi_eff - chi_bar_osmotic)/(1-phi)
        ce = chi_eff(model, phi, s)
        return ce - phi / (1 - phi) * (ce - chi_bar(model, phi, s, "osmotic"))
    raise ValueError(f"chi_bar form must be 'osmotic' or 'printed' (got {form!r})")


def mixing_density(model, J, phi0, s):
    """Mixing energy per reference volume and its J-derivatives (Eq. 22 generalised).

    The reference is the swollen state at phi0; J = det F from it, so phi = phi0/J and the
    energy per reference volume is w = J f_mix(phi0/J). Returns (w, dw/dJ, d2w/dJ2) with
    dw/dJ = -Pi_mix(phi) and d2w/dJ2 = (phi/J) dPi_mix/dphi. Requires J > phi0.
    """
    J = np.asarray(J, dtype=float)
    phi = phi0 / J
    w = J * f_mix(model, phi, s)
    dw = -pi_mix(model, phi, s)
    d2w = phi / J * dpi_mix(model, phi, s)
    return w, dw, d2w
