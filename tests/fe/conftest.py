"""Shared fixtures of the FE tests: the paper's parameters (phi_i = 0.125, alpha0 = 0.8,
Nv/Vm = 1e-4) and the stimulus path from Eq. 5."""

import numpy as np
import pytest

from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.theory.flory_rehner import chi_free

NV_VM = 1e-4
PHI_I = 0.125
ALPHA0 = 0.8
PHI_F = PHI_I / ALPHA0**3
CHI_I = float(chi_free(PHI_I, NV_VM))
CHI_F = float(chi_free(PHI_F, NV_VM))


@pytest.fixture
def model():
    return ConstantChi()


@pytest.fixture
def rng():
    return np.random.default_rng(20180314)
