"""Solid materials of an elastic fiber (entry-point group ``gelkit.materials``), and the
built-in compressible neo-Hookean solid.

A fiber material is a :class:`gelkit.interfaces.SolidMaterial`: energy, first Piola stress and
tangent per reference volume (kT/v) as functions of the displacement gradient H = F - I, its
moduli given relative to the gel's small-strain shear modulus mu_ref = (Nv/V_m) phi_i^(1/3)
(the shear modulus of Eq. 22's network in the reference state). A case names one in its
geometry section, ``fiber = {kind = "neo-hookean", contrast = 1e3}``, validated through the
plugin's own ``Params`` (:func:`gelkit.case.plugin_table`); :func:`build_material` makes the
material from the validated table.

Neo-Hookean (``kind = "neo-hookean"``), with mu_f = contrast * mu_ref and
lambda_f = 2 mu_f nu / (1 - 2 nu):

    W = mu_f/2 (I1 - 3 - 2 ln J) + lambda_f/2 (ln J)^2
    P = mu_f (F - F^-T) + lambda_f ln J F^-T
    A_iJkL = mu_f d_ik d_JL + (mu_f - lambda_f ln J) Fi_Li Fi_Jk + lambda_f Fi_Ji Fi_Lk

(Fi = F^-1). It is formed from H without cancellation: F - F^-T = H + F^-T H^T,
J - 1 = tr H + ((tr H)^2 - tr H^2)/2 + det H and ln J = log1p(J - 1), so a fiber 1e6 times
stiffer than the gel, strained by ~1e-6, still gives forces accurate to round-off of the gel's.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from gelkit import registry
from gelkit.schema import StrictModel
from gelkit_builtins.fe.material import det3, inv3


def jacobian_minus_one(H):
    """J - 1 = det(I + H) - 1 without cancellation: tr H + ((tr H)^2 - tr H^2)/2 + det H."""
    tr = H[0, 0] + H[1, 1] + H[2, 2]
    tr2 = np.einsum("iJ...,Ji...->...", H, H)
    return tr + 0.5 * (tr * tr - tr2) + det3(H)


def identity_plus(H):
    """F = I + H (a copy)."""
    F = np.array(H, dtype=float, copy=True)
    for i in range(3):
        F[i, i] += 1.0
    return F


class NeoHookean:
    """Compressible neo-Hookean solid, mu_f = contrast * mu_ref, Poisson ratio nu."""

    class Params(StrictModel):
        """An elastic fiber of compressible neo-Hookean material."""

        contrast: float = Field(gt=0, le=1e12)
        """stiffness contrast c = mu_f / mu_gel, mu_gel = (Nv/V_m) phi_i^(1/3) the gel's
        small-strain shear modulus in the reference state (1 to 1e6 and beyond)"""
        nu: float = Field(0.3, gt=-1, lt=0.5)
        """Poisson ratio of the fiber (lambda_f = 2 mu_f nu / (1 - 2 nu))"""

    def __init__(self, params: "NeoHookean.Params"):
        self.params = params

    def __repr__(self):
        return f"NeoHookean(contrast={self.params.contrast:g}, nu={self.params.nu:g})"

    def shear_modulus(self, mu_ref: float) -> float:
        return self.params.contrast * float(mu_ref)

    def lame(self, mu_ref: float) -> tuple[float, float]:
        """(mu_f, lambda_f) in kT/v."""
        mu = self.shear_modulus(mu_ref)
        nu = self.params.nu
        return mu, 2 * mu * nu / (1 - 2 * nu)

    def energy(self, H, mu_ref):
        mu, lam = self.lame(mu_ref)
        lnJ = np.log1p(jacobian_minus_one(H))
        I1m3 = 2 * (H[0, 0] + H[1, 1] + H[2, 2]) + np.einsum("iJ...,iJ...->...", H, H)
        return 0.5 * mu * (I1m3 - 2 * lnJ) + 0.5 * lam * lnJ ** 2

    def first_piola(self, H, mu_ref):
        mu, lam = self.lame(mu_ref)
        FiT = np.swapaxes(inv3(identity_plus(H))[0], 0, 1)
        lnJ = np.log1p(jacobian_minus_one(H))
        return mu * (H + np.einsum("iK...,JK...->iJ...", FiT, H)) + lam * lnJ * FiT

    def tangent(self, H, mu_ref):
        mu, lam = self.lame(mu_ref)
        Fi = inv3(identity_plus(H))[0]
        lnJ = np.log1p(jacobian_minus_one(H))
        extra = (1,) * (H.ndim - 2)
        eye = np.eye(3)
        A = mu * np.einsum("ik,JL->iJkL", eye, eye).reshape((3, 3, 3, 3) + extra)
        A = A + (mu - lam * lnJ) * np.einsum("Li...,Jk...->iJkL...", Fi, Fi)
        return A + lam * np.einsum("Ji...,Lk...->iJkL...", Fi, Fi)


def build_material(spec: dict):
    """The material plugin instance of a validated ``fiber`` table."""
    cls = registry.load("material", spec["kind"])
    return cls(cls.Params(**{k: v for k, v in spec.items() if k != "kind"}))
