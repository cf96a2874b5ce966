"""Flory-Huggins mixing with a phi-independent chi (paper Eq. 3); the stimulus is chi itself."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from gelkit.interfaces import MixingModelBase
from gelkit.schema import StrictModel


class ConstantChi(MixingModelBase):
    """f_mix = (1-phi) ln(1-phi) + chi phi (1-phi), the stimulus being chi (Eq. 3).

    chi_eff = chi_bar = chi, so Eq. 5 and 6 hold as printed.
    """

    class Params(StrictModel):
        """Constant chi has no parameters of its own: chi is the stimulus."""

    stimulus: ClassVar[str] = "chi"
    #: the model's name in plots
    label: ClassVar[str] = "constant chi"
    #: chi_bar = chi: the closed forms of Eq. 5-6 apply with the stimulus itself
    chi_bar_is_stimulus: ClassVar[bool] = True
    stimulus_label: ClassVar[str] = r"$\chi$"
    stimulus_bounds = (-50.0, 50.0)

    def __init__(self, params: "ConstantChi.Params | None" = None):
        self.params = params or self.Params()

    def f_mix(self, phi, chi):
        return (1 - phi) * np.log1p(-phi) + chi * phi * (1 - phi)

    def df_mix(self, phi, chi):
        return -np.log1p(-phi) - 1 + chi * (1 - 2 * phi)

    def d2f_mix(self, phi, chi):
        return 1 / (1 - phi) - 2 * chi * np.ones_like(phi)
