"""The contract every registered mixing model must pass (built-in and third-party alike).

Parametrised over the entry-point group ``gelkit.models`` (plus the built-ins, so a source
checkout without an install is covered). Each model is tested at its default parameters over
0 < phi < 1 and its declared ``stimulus_bounds``.
"""

import numpy as np
import pytest

from gelkit import registry, thermo
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova


def _models():
    found = {"constant-chi": ConstantChi, "peo": PEODormidontova}
    for name in registry.names("model"):
        try:
            found[name] = registry.load("model", name)
        except Exception as exc:  # a broken plugin fails its own test below
            found[name] = exc
    return found


MODELS = _models()
PHI = np.linspace(0.01, 0.95, 17)


@pytest.fixture(params=sorted(MODELS), ids=sorted(MODELS))
def model(request):
    cls = MODELS[request.param]
    if isinstance(cls, Exception):
        pytest.fail(f"model plugin {request.param!r} failed to load: {cls}")
    return cls(cls.Params())


def _stimuli(model):
    lo, hi = model.stimulus_bounds
    return np.linspace(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), 5)


def test_declares_the_protocol(model):
    assert model.stimulus in ("chi", "T")
    lo, hi = model.stimulus_bounds
    assert lo < hi
    assert issubclass(type(model).Params, __import__("gelkit.schema", fromlist=["StrictModel"]).StrictModel)


def test_vectorised_shapes_and_no_nan_inside_domain(model):
    P, S = np.meshgrid(PHI, _stimuli(model), indexing="ij")
    for fun in (thermo.f_mix, thermo.df_mix, thermo.d2f_mix, thermo.pi_mix, thermo.chi_eff, thermo.chi_bar):
        out = fun(model, P, S)
        assert out.shape == P.shape, fun.__name__
        assert np.isfinite(out).all(), fun.__name__
    # scalar in, scalar (0-d) out; broadcasting a row against a column
    assert np.ndim(thermo.f_mix(model, 0.3, S[0, 0])) == 0
    assert thermo.pi_mix(model, PHI[:, None], _stimuli(model)[None, :]).shape == P.shape


def test_pi_mix_is_phi_df_minus_f_by_finite_differences(model):
    for s in _stimuli(model):
        h = 1e-6 * np.minimum(PHI, 1 - PHI)
        dfd = (model.f_mix(PHI + h, s) - model.f_mix(PHI - h, s)) / (2 * h)
        ref = -(model.f_mix(PHI, s) - PHI * dfd)
        assert np.allclose(thermo.pi_mix(model, PHI, s), ref, rtol=1e-6, atol=1e-8)


def test_derivatives_match_finite_differences(model):
    for s in _stimuli(model):
        h = 1e-6 * np.minimum(PHI, 1 - PHI)
        if hasattr(model, "df_mix"):
            dfd = (model.f_mix(PHI + h, s) - model.f_mix(PHI - h, s)) / (2 * h)
            assert np.allclose(model.df_mix(PHI, s), dfd, rtol=1e-6, atol=1e-7)
        if hasattr(model, "d2f_mix"):
            d2 = (thermo.df_mix(model, PHI + h, s) - thermo.df_mix(model, PHI - h, s)) / (2 * h)
            assert np.allclose(model.d2f_mix(PHI, s), d2, rtol=1e-5, atol=1e-5)


def test_pure_components_have_zero_mixing_energy(model):
    for s in _stimuli(model):
        with np.errstate(all="ignore"):
            f0, f1 = model.f_mix(np.array([0.0]), s), model.f_mix(np.array([1.0]), s)
        if np.isfinite(f0).all():
            assert abs(f0[0]) < 1e-13
        if np.isfinite(f1).all():
            assert abs(f1[0]) < 1e-13
