"""The contract every registered solid material (entry-point group ``gelkit.materials``) must pass.

Parametrised over the group (plus the built-in neo-Hookean, so a source checkout without an
install is covered), each at a contrast of 1e3 unless its ``Params`` need nothing: the reference
is stress-free, P = dW/dF and A = dP/dF (central differences), major symmetry of A (a
hyperelastic tangent), frame indifference, vectorised trailing axes, a ``__repr__``.
"""

import numpy as np
import pytest

from gelkit import registry
from gelkit.interfaces import SolidMaterial
from gelkit.schema import StrictModel
from gelkit.case import plugin_table
from gelkit_builtins.fe.fiber_material import NeoHookean

from .conftest import assert_stress_and_tangent_are_derivatives

MU_REF = 1e-4 * 0.125 ** (1 / 3)          # the gel of the paper's cells: (Nv/V_m) phi_i^(1/3)


MATERIALS = {"neo-hookean": NeoHookean, **registry.load_each("material")}


@pytest.fixture
def rng():
    return np.random.default_rng(20180314)


@pytest.fixture(params=sorted(MATERIALS), ids=sorted(MATERIALS))
def material(request):
    cls = MATERIALS[request.param]
    if isinstance(cls, Exception):
        pytest.fail(f"material plugin {request.param!r} failed to load: {cls}")
    fields = cls.Params.model_fields
    kw = {"contrast": 1e3} if "contrast" in fields else {}
    return cls(cls.Params(**kw))


def _H(rng, *trailing, size=0.2):
    return size * rng.standard_normal((3, 3, *trailing))


def test_declares_the_protocol(material):
    assert isinstance(material, SolidMaterial)
    assert issubclass(type(material).Params, StrictModel)
    assert type(material).__name__ in repr(material) or "(" in repr(material)
    assert material.shear_modulus(MU_REF) > 0


def test_reference_is_stress_free(material):
    H0 = np.zeros((3, 3, 4))
    assert np.abs(material.first_piola(H0, MU_REF)).max() == 0
    assert np.abs(material.energy(H0, MU_REF)).max() < 1e-15 * material.shear_modulus(MU_REF)


def test_stress_and_tangent_are_the_derivatives_of_the_energy(material, rng):
    H = _H(rng, 5)
    mu = material.shear_modulus(MU_REF)
    P, A = assert_stress_and_tangent_are_derivatives(material, H, MU_REF, atol_P=1e-8 * mu, atol_A=1e-7 * mu)
    assert P.shape == (3, 3, 5) and A.shape == (3, 3, 3, 3, 5)
    np.testing.assert_allclose(A, A.transpose(2, 3, 0, 1, 4), rtol=1e-12, atol=1e-12 * mu)


def test_frame_indifference(material, rng):
    H = _H(rng, 3)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    F = H + np.eye(3)[:, :, None]
    QH = np.einsum("ij,jK...->iK...", Q, F) - np.eye(3)[:, :, None]
    mu = material.shear_modulus(MU_REF)
    np.testing.assert_allclose(material.energy(QH, MU_REF), material.energy(H, MU_REF), rtol=1e-10, atol=1e-14 * mu)
    np.testing.assert_allclose(material.first_piola(QH, MU_REF),
                               np.einsum("ij,jK...->iK...", Q, material.first_piola(H, MU_REF)),
                               rtol=1e-10, atol=1e-12 * mu)


def test_broadcasts_over_any_trailing_axes(material, rng):
    H = _H(rng, 2, 4)
    P = material.first_piola(H, MU_REF)
    assert P.shape == H.shape and material.energy(H, MU_REF).shape == (2, 4)
    np.testing.assert_allclose(P[..., 1, 2], material.first_piola(H[..., 1, 2], MU_REF), rtol=1e-14)


# ---------------------------------------------------------------- the built-in neo-Hookean

def test_neo_hookean_small_strain_limit_is_isotropic_linear_elasticity():
    """A(0) = lambda d_iJ d_kL + mu (d_ik d_JL + d_iL d_Jk), mu = c mu_gel, lambda = 2 mu nu/(1-2 nu)."""
    nh = NeoHookean(NeoHookean.Params(contrast=250.0, nu=0.3))
    mu, lam = 250.0 * MU_REF, 2 * 250.0 * MU_REF * 0.3 / 0.4
    d = np.eye(3)
    A0 = (lam * np.einsum("ij,kl->ijkl", d, d) + mu * (np.einsum("ik,jl->ijkl", d, d)
                                                     + np.einsum("il,jk->ijkl", d, d)))
    np.testing.assert_allclose(nh.tangent(np.zeros((3, 3)), MU_REF), A0, rtol=1e-14, atol=1e-20)
    assert nh.lame(MU_REF) == pytest.approx((mu, lam), rel=1e-14)


@pytest.mark.parametrize("size", [1e-6, 1e-10, 1e-13])
def test_neo_hookean_stress_has_no_cancellation_at_tiny_strain(size, rng):
    """A 1e6-stiff fiber is strained ~1e-6: its stress must keep full relative precision (the
    naive mu (F - F^-T) loses ~1e-16/|H| of it). Against the linear-elastic stress plus its
    first nonlinear correction, computed from A at H/2 (exact to O(H^3))."""
    nh = NeoHookean(NeoHookean.Params(contrast=1e6))
    H = size * rng.standard_normal((3, 3))
    P = nh.first_piola(H, MU_REF)
    P_mid = np.einsum("iJkL,kL->iJ", nh.tangent(H / 2, MU_REF), H)     # midpoint rule
    assert np.abs(P - P_mid).max() <= 1e-9 * np.abs(P).max()


def test_a_fiber_table_is_validated_by_its_plugin():
    assert plugin_table("material", {"kind": "neo-hookean", "contrast": 10}) == {
        "kind": "neo-hookean", "contrast": 10.0, "nu": 0.3}
    with pytest.raises(ValueError, match=r"neo-hookean.nu: must satisfy -1 < nu < 0.5 \(got 0.5\)"):
        plugin_table("material", {"kind": "neo-hookean", "contrast": 10, "nu": 0.5})
    with pytest.raises(ValueError, match="unknown material 'rubber'"):
        plugin_table("material", {"kind": "rubber"})
