"""Eq. 22: stress and tangent in closed form against central differences; reference state."""

import numpy as np
import pytest

from gelkit_builtins.fe.material import GelMaterial, det3, inv3
from gelkit_builtins.theory.network import GaussianNetwork

from .conftest import CHI_F, CHI_I, NV_VM, PHI_I


@pytest.fixture
def mat(model):
    return GelMaterial(model, GaussianNetwork(NV_VM), PHI_I)


def test_reference_is_stress_free_and_moduli(mat):
    F = np.eye(3)[:, :, None]
    P = mat.first_piola(F, CHI_I)
    assert np.abs(P).max() < 1e-15
    assert mat.shear_modulus == pytest.approx(NV_VM * PHI_I ** (1 / 3), rel=1e-14)  # 5e-5
    A = mat.tangent(F, CHI_I)[..., 0]
    K = (A[0, 0, 0, 0] + 2 * A[0, 0, 1, 1]) / 3  # bulk modulus from the tangent at F = I
    assert K / mat.shear_modulus == pytest.approx(17.4, rel=0.02)  # fe-notes: K/mu ~ 17


def test_energy_matches_eq22(mat):
    rng = np.random.default_rng(1)
    F = np.eye(3)[:, :, None] + 0.1 * rng.standard_normal((3, 3, 5))
    I1 = np.einsum("iJq,iJq->q", F, F)
    J = det3(F)
    p0, n, chi = PHI_I, NV_VM, CHI_F
    eq22 = (0.5 * n * p0 * (p0 ** (-2 / 3) * I1 - 3 - np.log(J / p0))
            + (J - p0) * np.log(1 - p0 / J) + chi * p0 * (1 - p0 / J))
    np.testing.assert_allclose(mat.energy(F, chi), eq22, rtol=1e-13)


def test_stress_and_tangent_against_finite_differences(mat, rng):
    F = np.eye(3)[:, :, None] + 0.15 * rng.standard_normal((3, 3, 6))
    s, h = 0.57, 1e-6
    P, A = mat.first_piola(F, s), mat.tangent(F, s)
    P_fd, A_fd = np.zeros_like(P), np.zeros_like(A)
    for i in range(3):
        for J in range(3):
            dF = np.zeros_like(F)
            dF[i, J] = h
            P_fd[i, J] = (mat.energy(F + dF, s) - mat.energy(F - dF, s)) / (2 * h)
            A_fd[:, :, i, J] = (mat.first_piola(F + dF, s) - mat.first_piola(F - dF, s)) / (2 * h)
    # the energy is ~0.1 while stresses are ~1e-4: central differences carry ~1e-10/h^0 noise
    assert np.abs(P - P_fd).max() < 1e-7 * np.abs(P).max() + 1e-10
    assert np.abs(A - A_fd).max() < 1e-6 * np.abs(A).max()
    np.testing.assert_allclose(A, A.transpose(2, 3, 0, 1, 4), atol=1e-14 * np.abs(A).max())


def test_inverse_and_determinant(rng):
    F = np.eye(3)[:, :, None] + 0.3 * rng.standard_normal((3, 3, 7))
    Fi, J = inv3(F)
    np.testing.assert_allclose(J, np.linalg.det(np.moveaxis(F, -1, 0)), rtol=1e-13)
    np.testing.assert_allclose(np.einsum("iJq,Jkq->ikq", F, Fi), np.broadcast_to(np.eye(3)[:, :, None], F.shape),
                               atol=1e-13)
