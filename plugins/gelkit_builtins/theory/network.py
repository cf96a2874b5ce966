"""The Gaussian network of Wall and Flory (paper Eq. 2), per molten polymer volume in kT/v."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GaussianNetwork:
    """W(I1, J) = nv_vm/2 (I1 - 3 - ln J) (Eq. 2 with Eq. 18), stretches from the molten state.

    ``nv_vm`` is Nv/V_m: the number of network strands per solvent-molecule volume of dry
    polymer, the gel's stiffness in units of kT/v.
    """

    nv_vm: float

    def energy(self, I1, J):
        return 0.5 * self.nv_vm * (np.asarray(I1) - 3.0 - np.log(J))

    def dW_dI1(self, I1, J):
        return 0.5 * self.nv_vm * np.ones_like(np.asarray(I1, dtype=float))

    def dW_dJ(self, I1, J):
        return -0.5 * self.nv_vm / np.asarray(J, dtype=float)

    def d2W_dJ2(self, I1, J):
        return 0.5 * self.nv_vm / np.asarray(J, dtype=float) ** 2
