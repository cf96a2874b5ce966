"""The hydrogel of paper Eq. 22: energy per reference volume, first Piola stress, tangent.

Units kT/v. The reference state is the free isotropic gel at ``phi0`` (stretch phi0^(-1/3) from
the molten state), stress-free at the initial stimulus. With F the deformation gradient from
the reference, I1 = tr(F^T F), J = det F and phi = phi0/J:

    W(F, s) = phi0 W_net(phi0^(-2/3) I1, J/phi0) + J f_mix(phi0/J, s)

where W_net is the network energy per molten volume (Gaussian: Eq. 2) and f_mix the model's
mixing energy per site (any :class:`gelkit.interfaces.MixingModel`: the mixing part comes from
:func:`gelkit.thermo.mixing_density`, so phi-dependent chi works unchanged, the stimulus ``s``
being chi or T). For a network linear in I1 (Gaussian) the stress splits as

    P = 2 c1 F + p(J) J F^-T,   c1 = phi0^(1/3) dW_net/dI1,   p = dW_net/dJ + dw_mix/dJ

and the tangent A_iJkL = dP_iJ/dF_kL is

    A = 2 c1 d_ik d_JL + J (p + J p') Fi_Ji Fi_Lk - p J Fi_Li Fi_Jk      (Fi = F^-1).

Arrays carry the tensor indices first and any trailing axes (quadrature point, cell) last:
``F_iJ...``. Everything broadcasts over the trailing axes.
"""

from __future__ import annotations

import numpy as np

from gelkit.thermo import mixing_density


def det3(F):
    """det of (3, 3, ...) arrays."""
    return (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
            - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
            + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))


def adj3(F):
    """The adjugate adj F = det F F^-1 (transposed cofactor matrix) of (3, 3, ...) arrays."""
    C = np.empty_like(F)
    C[0, 0] = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
    C[0, 1] = F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]
    C[0, 2] = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
    C[1, 0] = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
    C[1, 1] = F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]
    C[1, 2] = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
    C[2, 0] = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
    C[2, 1] = F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]
    C[2, 2] = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return C


def inv3(F):
    """(F^-1, det F) of (3, 3, ...) arrays by cofactors."""
    return adj3(F) / (J := det3(F)), J


class GelMaterial:
    """Eq. 22 for any mixing model and a network linear in I1 (Gaussian, Eq. 2).

    Contract: the tensor methods (``energy``, ``first_piola``, ``tangent``, ``cauchy``) define the
    material. The assembler (:mod:`gelkit_builtins.fe.assembly`) does not call them: for speed
    it rebuilds stress and tangent from the scalar pieces ``c1`` and ``pressure_terms`` (or
    ``network_pressure`` and ``mixing_pressure`` for the mixed formulation) with spatial
    gradients, using the split of the module docstring. A material whose stress is not of that
    form must change the assembler too; ``tests/fe/test_material_contract.py`` holds the two
    paths equal at random deformation gradients.

    Parameters
    ----------
    mixing : a :class:`gelkit.interfaces.MixingModel` (its f_mix, and d2f_mix when present).
    network : a network model (``energy``, ``dW_dI1``, ``dW_dJ``, ``d2W_dJ2`` per molten volume).
    phi0 : polymer fraction of the reference state.
    """

    def __init__(self, mixing, network, phi0: float):
        self.mixing, self.network, self.phi0 = mixing, network, float(phi0)

    # ------------------------------------------------------------------ scalar pieces
    @property
    def shear_modulus(self) -> float:
        """Small-strain shear modulus at the reference, 2 c1 (= nv_vm phi0^(1/3) for Eq. 2)."""
        phi0 = self.phi0
        return float(2 * phi0 ** (1 / 3) * self.network.dW_dI1(3 * phi0 ** (-2 / 3), 1 / phi0))

    def c1(self, I1, J):
        """Coefficient of I1 in the energy, phi0^(1/3) dW_net/dI1 (constant for Eq. 2)."""
        phi0 = self.phi0
        return phi0 ** (1 / 3) * self.network.dW_dI1(phi0 ** (-2 / 3) * I1, J / phi0)

    def network_pressure(self, I1, J):
        """(p, dp/dJ) of the network's J-dependent part, dW_net/dJ at fixed I1 (Eq. 2: the
        -ln J term, a barrier that keeps J > 0)."""
        phi0 = self.phi0
        Jm, I1m = J / phi0, phi0 ** (-2 / 3) * I1
        return self.network.dW_dJ(I1m, Jm), self.network.d2W_dJ2(I1m, Jm) / phi0

    def mixing_pressure(self, J, s):
        """(p, dp/dJ) of the mixing energy J f_mix(phi0/J, s) (Eq. 1/14 through the model)."""
        _, dw, d2w = mixing_density(self.mixing, J, self.phi0, s)
        return dw, d2w

    def pressure_terms(self, I1, J, s):
        """(p, dp/dJ) of the J-dependent part: p = dW/dJ at fixed I1 (network + mixing)."""
        p_net, dp_net = self.network_pressure(I1, J)
        p_mix, dp_mix = self.mixing_pressure(J, s)
        return p_net + p_mix, dp_net + dp_mix

    # ------------------------------------------------------------------ tensors
    def energy(self, F, s):
        """W(F, s) per reference volume (kT/v), F of shape (3, 3, ...)."""
        phi0 = self.phi0
        I1 = np.einsum("iJ...,iJ...->...", F, F)
        J = det3(F)
        w, _, _ = mixing_density(self.mixing, J, phi0, s)
        return phi0 * self.network.energy(phi0 ** (-2 / 3) * I1, J / phi0) + w

    def first_piola(self, F, s):
        """P_iJ = dW/dF_iJ, shape of F."""
        Fi, J = inv3(F)
        I1 = np.einsum("iJ...,iJ...->...", F, F)
        p, _ = self.pressure_terms(I1, J, s)
        return 2 * self.c1(I1, J) * F + (p * J) * np.swapaxes(Fi, 0, 1)

    def tangent(self, F, s):
        """A_iJkL = d^2W/dF_iJ dF_kL, shape (3, 3, 3, 3, ...)."""
        Fi, J = inv3(F)
        I1 = np.einsum("iJ...,iJ...->...", F, F)
        p, dp = self.pressure_terms(I1, J, s)
        c1 = self.c1(I1, J)
        eye = np.eye(3)
        extra = (1,) * (F.ndim - 2)
        A = 2 * c1 * np.einsum("ik,JL->iJkL", eye, eye).reshape((3, 3, 3, 3) + extra)
        A = A + J * (p + J * dp) * np.einsum("Ji...,Lk...->iJkL...", Fi, Fi)
        A = A - p * J * np.einsum("Li...,Jk...->iJkL...", Fi, Fi)
        return A

    def cauchy(self, F, s):
        """sigma_ij = P_iK F_jK / J (kT/v)."""
        return np.einsum("iK...,jK...->ij...", self.first_piola(F, s), F) / det3(F)

    def check_split(self):
        """Raise if the network is not linear in I1 (the split stress assumes it)."""
        I1 = np.array([3.0, 5.0])
        J = np.array([8.0, 8.0])
        w1 = self.network.dW_dI1(I1, J)
        if not np.allclose(w1[0], w1[1]) or not np.allclose(self.network.dW_dI1(3.0, 2.0), w1[0]):
            raise NotImplementedError(
                "GelMaterial needs a network energy linear in I1 with dW/dI1 independent of J "
                "(e.g. the Gaussian network of Eq. 2)")
