"""PEO in water: the hydrogen-bonding lattice model after Dormidontova (2002); stimulus T in kelvin.

Water and the ether oxygens of PEO compete as acceptors of water's hydrogen bonds (the
derivation follows below). Per lattice site (one water volume v), with
phi the EO volume fraction, f_v = v_water/v_EO, r = f_v phi/(1-phi):

    x  fraction of EO acceptors bonded to a water H
    y  fraction of water acceptors bonded to a water H
    z  = 1 - y - r x, the fraction of water H that are free

The bond fractions minimise the free energy; the stationarity conditions are the mass-action
laws x/((1-x) z) = K_p, y/((1-y) z) = K_w with K = 2(1-phi) exp(-dF), dF = dE/T - dS. They
reduce to one increasing, concave equation in z, G(z) = z + K_w z/(1+K_w z) + r K_p z/(1+K_p z) - 1,
whose root in (0, 1] is unique. At the solution the free energy simplifies to

    f_mix = (1-phi) ln(1-phi) + chi(T) phi (1-phi) + 2 f_v phi [ln(1-x) + x]
            + 2 (1-phi) [ln((1-y)/(1-y0)) + ln(z/z0) + y - y0]

(y0, z0 = 1 - y0: pure water, y0 = ((2K+1) - sqrt(4K+1))/(2K), K = 2 exp(-dF_w)), and by the
envelope theorem (derivative at fixed bond fractions)

    df_mix/dphi = -ln(1-phi) - 1 + chi (1-2 phi) + 2 f_v ln(1-x) - 2 ln((1-y) z/((1-y0) z0)) + 2 y0.

The second derivative follows from implicit differentiation of the mass-action laws:
with u = d ln z/dphi, dx/dphi = x(1-x)(u - 1/(1-phi)), dy/dphi = y(1-y)(u - 1/(1-phi)) and
u [z + y(1-y) + r x(1-x)] = [y(1-y) + r x(1-x)]/(1-phi) - f_v x/(1-phi)^2.

Numerics: the root is found for delta = z - z0 (the change from pure water) rather than z, so
that y - y0, ln(z/z0), ... and hence f_mix are accurate to a few ulps *relative to phi*; chi_bar
then stays accurate down to phi ~ 1e-8 (its phi -> 0 limit is finite).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.special import xlog1py, xlogy

from pydantic import Field

from gelkit.interfaces import MixingModelBase
from gelkit.schema import StrictModel

#: Newton iterations of the z equation (monotone from the lower bound; ~6 are used)
_MAX_NEWTON = 60
#: boiling point of water at 1 atm (K): above it the experiment needs pressurised water
T_BOIL = 373.15


class PEODormidontova(MixingModelBase):
    """Mixing free energy of PEO/water with water-water and water-EO hydrogen bonds.

    Stimulus: temperature T in kelvin. The parameter defaults are PROVISIONAL (Dormidontova's
    published values could not be obtained); see :class:`PEODormidontova.Params`.
    """

    class Params(StrictModel):
        """Bond energies/entropies and the non-H-bond Flory parameter of the PEO model.

        PROVISIONAL defaults. They were chosen to reproduce the known phase behaviour of PEO/water
        (calibration targets): theta temperatures of about 370 K (the LCST, near 100 C) and
        510 K (top of the closed loop), and a free gel with Nv/V_m = 0.002 that contracts
        continuously on heating over 0.05 <= phi <= 0.54. Override any of them directly in the
        case file's ``[model]`` section (``dE_w = -1800.0``). Ranges: |dE| <= 2e4 K and
        |dS| <= 50 keep the bond constants exp(-(dE/T - dS)) finite over the model's 200-800 K.
        """

        dE_w: float = Field(-1800.0, ge=-2e4, le=2e4)
        """water-water bond energy over k, in kelvin (provisional; negative is favourable)"""
        dS_w: float = Field(-3.47, ge=-50, le=50)
        """water-water bond entropy in units of k (provisional)"""
        dE_p: float = Field(-2800.0, ge=-2e4, le=2e4)
        """water-EO bond energy over k, in kelvin (provisional)"""
        dS_p: float = Field(-7.0, ge=-50, le=50)
        """water-EO bond entropy in units of k (provisional)"""
        chi_A: float = Field(-0.365, ge=-100, le=100)
        """constant part of the non-hydrogen-bond Flory parameter chi(T) = chi_A + chi_B/T (provisional)"""
        chi_B: float = Field(156.5, ge=-1e5, le=1e5)
        """temperature part of chi(T) = chi_A + chi_B/T, in kelvin (provisional)"""
        f_v: float = Field(0.46, gt=0, le=10)
        """volume ratio v_water/v_EO = 18.07/39.0 (cm^3/mol): EO monomers per site are f_v phi"""

    stimulus: ClassVar[str] = "T"
    stimulus_unit: ClassVar[str] = "K"
    stimulus_label: ClassVar[str] = "T (K)"
    #: the model's name in plots
    label: ClassVar[str] = "PEO (Dormidontova)"
    #: temperatures (K) where roots of the stimulus are sought; the model itself holds for T > 0
    stimulus_bounds = (200.0, 800.0)
    stimulus_marks: ClassVar[tuple[tuple[float, str], ...]] = ((T_BOIL, "water boils (1 atm)"),)

    def path_notes(self, T_i, T_f):
        """A path that heats above water's boiling point needs pressurised water (Fig. 3 window)."""
        hot = np.fmax(T_i, T_f) > T_BOIL
        return np.where(hot, "T above 373 K (pressurised water)", "").astype(object)

    def __init__(self, params: "PEODormidontova.Params | None" = None):
        self.params = params or self.Params()
        self._last = None   # (phi, T, state) of the last solve: f_mix and df_mix at the same point

    def _state(self, phi, T):
        """The bond state, reusing the last solve when called again at the same (phi, T)."""
        phi, T = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(T, dtype=float))
        last = self._last
        if last is not None and last[0].shape == phi.shape and np.array_equal(last[0], phi) \
                and np.array_equal(last[1], T):
            return last[2]
        st = self._solve(phi, T)
        self._last = (phi.copy(), T.copy(), st)
        return st

    # ------------------------------------------------------------------ parameters of T
    def chi(self, T):
        """Non-hydrogen-bond Flory parameter chi(T) = chi_A + chi_B/T."""
        p = self.params
        return p.chi_A + p.chi_B / np.asarray(T, dtype=float)

    def _consts(self, T):
        """(k_p, k_w, K, y0, z0): e^-dF_p, e^-dF_w per 2(1-phi) bond site, pure-water K and y0."""
        p = self.params
        T = np.asarray(T, dtype=float)
        k_p = 2.0 * np.exp(-(p.dE_p / T - p.dS_p))
        k_w = 2.0 * np.exp(-(p.dE_w / T - p.dS_w))
        K = k_w
        # y0 = ((2K+1) - sqrt(4K+1))/(2K), written without cancellation
        y0 = 2.0 * K / ((2 * K + 1) + np.sqrt(4 * K + 1))
        return k_p, k_w, K, y0, 1.0 - y0

    def pure_water_y0(self, T):
        """Closed-form bonded fraction of water acceptors in pure water."""
        return self._consts(T)[3]

    # ------------------------------------------------------------------ bond fractions
    def _solve(self, phi, T):
        """Bond state at (phi, T): dict of phi, w = 1-phi, x, y, z, delta = z - z0, y - y0, ...

        Solves G(z) = 0 for delta = z - z0 by Newton from the lower bound z_lo = 1/(1+K_w+c),
        c = r K_p (G(z_lo) <= 0). G is increasing and concave in z, so the iterates increase
        monotonically to the unique root and stay bracketed in [z_lo, root]. Vectorised.
        """
        phi, T = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(T, dtype=float))
        k_p, k_w, K, y0, z0 = self._consts(T)
        f_v = self.params.f_v
        w = 1.0 - phi
        Kp = w * k_p                    # K_p = 2(1-phi) e^-dF_p
        Kw = w * k_w                    # K_w = 2(1-phi) e^-dF_w
        c = f_v * phi * k_p             # r K_p, finite at phi = 1
        b0 = K * z0                     # pure water: y0 = b0/(1+b0)

        def H(d):
            z = z0 + d
            # G(z) with the pure-water identity 1 = z0 + b0/(1+b0) subtracted
            dy = K * (d - phi * z) / ((1 + Kw * z) * (1 + b0))        # y - y0
            return d + dy + c * z / (1 + Kp * z), z, dy

        def dH(z):
            return 1 + Kw / (1 + Kw * z) ** 2 + c / (1 + Kp * z) ** 2

        d = 1.0 / (1.0 + Kw + c) - z0     # G(z_lo) <= 0: the iterates rise to the root
        for _ in range(_MAX_NEWTON):
            h, z, _dy = H(d)
            step = h / dH(z)
            d_new = d - step
            # from the left the iterates rise monotonically: stop once the step is at rounding
            # level or the residual has turned non-negative (the root up to rounding)
            done = (h >= 0) | ~(np.abs(step) > 4 * np.finfo(float).eps * np.abs(d_new) + 1e-300)
            d = np.where(h >= 0, d, d_new)
            if np.all(done):
                break
        h, z, dy = H(d)
        a = Kp * z
        x = a / (1 + a)
        b = Kw * z
        y = b / (1 + b)                 # equals y0 + dy; this form is accurate when y is small
        return dict(phi=phi, T=T, w=w, x=x, y=y, z=z, delta=d, dy=dy, y0=y0, z0=z0, b0=b0,
                    Kp=Kp, Kw=Kw, a=a, chi=self.chi(T))

    def bond_fractions(self, phi, T):
        """Equilibrium (x, y, z) at (phi, T), vectorised."""
        st = self._solve(phi, T)
        return st["x"], st["y"], st["z"]

    @staticmethod
    def _log_ratio(st):
        """ln((1-y)/(1-y0)) + ln(z/z0), accurate when phi is small."""
        # 1 - y = 1/(1+b), b = K_w z; (1+b)/(1+b0) = 1 + (b-b0)/(1+b0) and (b-b0)/(1+b0) = (y-y0)(1+b)
        b = st["Kw"] * st["z"]
        return -np.log1p(st["dy"] * (1 + b)) + np.log1p(st["delta"] / st["z0"])

    # ------------------------------------------------------------------ free energy
    def f_mix(self, phi, T):
        """Mixing free energy per site (kT), from pure water and the unbonded melt."""
        st = self._state(phi, T)
        phi, w, x = st["phi"], st["w"], st["x"]
        f_v = self.params.f_v
        return (xlog1py(w, -phi) + st["chi"] * phi * w + 2 * f_v * phi * (x - np.log1p(st["a"]))
                + 2 * w * (self._log_ratio(st) + st["dy"]))

    def df_mix(self, phi, T):
        """d f_mix/d phi at fixed T (envelope theorem: taken at fixed bond fractions)."""
        return self._df(self._state(phi, T))

    def _df(self, st):
        phi = st["phi"]
        f_v = self.params.f_v
        return (-np.log1p(-phi) - 1 + st["chi"] * (1 - 2 * phi) - 2 * f_v * np.log1p(st["a"])
                - 2 * self._log_ratio(st) + 2 * st["y0"])

    def bond_derivatives(self, phi, T):
        """(dx/dphi, dy/dphi, dz/dphi) at fixed T by implicit differentiation of the mass-action laws."""
        st = self._solve(phi, T)
        u = self._dlnz(st)
        x, y, z, w = st["x"], st["y"], st["z"], st["w"]
        return x * (1 - x) * (u - 1 / w), y * (1 - y) * (u - 1 / w), z * u

    def _dlnz(self, st):
        phi, w, x, y, z = st["phi"], st["w"], st["x"], st["y"], st["z"]
        f_v = self.params.f_v
        rx = f_v * phi * x * (1 - x) / w
        q = y * (1 - y) + rx
        return (q / w - f_v * x / w**2) / (z + q)

    def d2f_mix(self, phi, T):
        """d^2 f_mix/d phi^2 at fixed T (closed form, implicit differentiation)."""
        st = self._state(phi, T)
        u = self._dlnz(st)
        w, x, y = st["w"], st["x"], st["y"]
        f_v = self.params.f_v
        return 1 / w - 2 * st["chi"] - 2 * f_v * x * (u - 1 / w) + 2 * y * (u - 1 / w) - 2 * u

    def free_energy_at(self, phi, T, x, y):
        """The unminimised f(phi; x, y) of the spec (for the envelope-theorem and stationarity tests)."""
        p = self.params
        phi, T, x, y = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (phi, T, x, y)))
        w = 1 - phi
        f_v = p.f_v
        dFp = p.dE_p / T - p.dS_p
        dFw = p.dE_w / T - p.dS_w
        z = 1 - y - f_v * phi * x / w

        def s(u):
            return xlogy(u, u) + xlogy(1 - u, 1 - u)

        n_b = 2 * f_v * phi * x + 2 * w * y
        return (xlogy(w, w) + self.chi(T) * phi * w + 2 * f_v * phi * (s(x) + x * dFp)
                + 2 * w * (s(y) + y * dFw) + 2 * w * xlogy(z, z) - n_b * (np.log(2 * w) - 1))

    def g_w(self, T):
        """Bonding free energy per site of pure water, 4 ln(1-y0) + 2 y0."""
        y0 = self.pure_water_y0(T)
        return 4 * np.log1p(-y0) + 2 * y0
