"""The contract every registered mixing model must pass (built-in and third-party alike).

Parametrised over the entry-point group ``gelkit.models`` (plus the built-ins, so a source
checkout without an install is covered, and two toy models whose stimuli are "pH" and "light":
the contract holds for any stimulus name). Each model is tested at its default parameters over
0 < phi < 1 and its declared ``stimulus_bounds``; the optional capabilities of
:class:`gelkit.interfaces.MixingModelBase` are checked for their types and, where a model makes
a claim (``chi_bar_is_stimulus``), for the claim itself. The toy pH model then runs through the
theory scenes (amax-map from a case file, t-phi, chi-curves) against closed forms of its own.
"""

import csv
from typing import ClassVar

import numpy as np
import pytest
from scipy.optimize import brentq

from gelkit import registry, thermo
from gelkit.interfaces import MIXING_TRAITS, MixingModelBase, mixing_trait
from gelkit.output import RunContext
from gelkit.schema import StrictModel
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory.amax import amax_grid


class ToyPH(MixingModelBase):
    """A gel that contracts as the pH rises: chi_eff = c0 + c1 pH + c2 phi.

    Its chi_bar (Eq. 14, osmotic form) is c0 + c1 pH + c2 (2 phi - 1) in closed form: the free
    gel's pH is (chi_free(phi) - c0 - c2 (2 phi - 1))/c1 and the held gel solves
    c0 + c1 pH + c2 (2 phi - 1) = chi_constrained(phi), both independent of gelkit's solvers.
    """

    class Params(StrictModel):
        c0: float = 0.25
        c1: float = 0.05
        c2: float = 0.1

    stimulus: ClassVar[str] = "pH"
    stimulus_label: ClassVar[str] = "pH"
    stimulus_bounds = (0.0, 14.0)
    probe_stimulus: ClassVar[float] = 7.0

    def __init__(self, params=None):
        self.params = params or self.Params()

    def chi_eff(self, phi, pH):
        p = self.params
        return p.c0 + p.c1 * pH + p.c2 * phi

    def chi_bar(self, phi, pH):
        p = self.params
        return p.c0 + p.c1 * pH + p.c2 * (2 * phi - 1)

    def f_mix(self, phi, pH):
        return (1 - phi) * np.log1p(-phi) + self.chi_eff(phi, pH) * phi * (1 - phi)

    def df_mix(self, phi, pH):
        p = self.params
        return (-np.log1p(-phi) - 1 + self.chi_eff(phi, pH) * (1 - 2 * phi)
                + p.c2 * phi * (1 - phi))

    def d2f_mix(self, phi, pH):
        p = self.params
        return 1 / (1 - phi) - 2 * self.chi_eff(phi, pH) + 2 * p.c2 * (1 - 2 * phi)

    def path_notes(self, s_i, s_f):
        return np.where(np.fmax(s_i, s_f) > 11.0, "pH above 11 (the gel hydrolyses)", "").astype(object)


class ToyLight:
    """Light-driven chi = 0.3 + 0.4 I/(1 + I) with f_mix only, and no MixingModelBase: every
    optional capability comes from the defaults (derivatives by finite differences)."""

    class Params(StrictModel):
        pass

    stimulus: ClassVar[str] = "light"
    stimulus_bounds = (0.0, 20.0)

    def __init__(self, params=None):
        self.params = params or self.Params()

    def f_mix(self, phi, intensity):
        chi = 0.3 + 0.4 * np.asarray(intensity) / (1 + np.asarray(intensity))
        return (1 - phi) * np.log1p(-phi) + chi * phi * (1 - phi)


def _models():
    found = {"constant-chi": ConstantChi, "peo": PEODormidontova, "toy-ph": ToyPH, "toy-light": ToyLight}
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
    # any stimulus name: chi, T, pH, salt, light, ...
    assert isinstance(model.stimulus, str) and model.stimulus.strip() == model.stimulus != ""
    lo, hi = model.stimulus_bounds
    assert lo < hi
    assert issubclass(type(model).Params, StrictModel)


def test_optional_capabilities_have_their_declared_types(model):
    lo, hi = model.stimulus_bounds
    assert isinstance(mixing_trait(model, "chi_bar_is_stimulus"), bool)
    assert isinstance(mixing_trait(model, "stimulus_label"), str) and mixing_trait(model, "stimulus_label")
    assert lo <= mixing_trait(model, "probe_stimulus") <= hi
    for value, what in mixing_trait(model, "stimulus_marks"):
        assert np.isfinite(value) and isinstance(what, str) and what
    s = _stimuli(model)
    notes = np.asarray(mixing_trait(model, "path_notes")(s[:, None], s[None, :]))
    assert notes.shape == (s.size, s.size)
    assert all(isinstance(n, str) for n in notes.ravel())


#: the models that claim chi_bar(phi, s) = s
CLAIMANTS = sorted(n for n, c in MODELS.items()
                   if not isinstance(c, Exception) and mixing_trait(c, "chi_bar_is_stimulus"))


@pytest.mark.parametrize("name", CLAIMANTS)
def test_a_declared_chi_bar_is_stimulus_holds(name):
    """A model that declares chi_bar_is_stimulus must have chi_bar(phi, s) = s (Eq. 14 derived
    from its own f_mix): the closed forms of Eq. 5-6 are then used with s as chi."""
    model = MODELS[name](MODELS[name].Params())
    P, S = np.meshgrid(PHI, _stimuli(model), indexing="ij")
    assert np.allclose(thermo.chi_bar(model, P, S), S, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("model", [ConstantChi(), PEODormidontova(), ToyPH()], ids=lambda m: type(m).__name__)
def test_builtin_models_describe_themselves(model):
    """repr names the class, every parameter and the stimulus with its bounds."""
    text = repr(model)
    assert text.startswith(type(model).__name__ + "(")
    for name, value in model.params.model_dump().items():
        assert f"{name}={value!r}" in text
    assert f"stimulus {model.stimulus} in" in text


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


# ----------------------------------------------------------------------------- defaults

def test_defaults_apply_to_a_model_without_the_base():
    m = ToyLight()
    assert not isinstance(m, MixingModelBase)
    assert mixing_trait(m, "chi_bar_is_stimulus") is False
    assert mixing_trait(ToyLight, "chi_bar_is_stimulus") is False      # the class works too
    assert mixing_trait(m, "stimulus_label") == "light"
    assert mixing_trait(m, "probe_stimulus") == 10.0                    # middle of the bounds
    assert mixing_trait(m, "stimulus_marks") == ()
    assert mixing_trait(m, "path_notes")(np.array([1.0, 2.0]), 3.0).tolist() == ["", ""]
    with pytest.raises(AttributeError, match="not a MixingModel capability"):
        mixing_trait(m, "stimulus_unit")


def test_the_builtins_declare_what_the_code_relies_on():
    assert mixing_trait(ConstantChi, "chi_bar_is_stimulus") is True
    assert mixing_trait(PEODormidontova, "chi_bar_is_stimulus") is False
    peo = PEODormidontova()
    assert mixing_trait(peo, "stimulus_label") == "T (K)"
    assert [v for v, _ in mixing_trait(peo, "stimulus_marks")] == [373.15]
    assert peo.path_notes(np.array([340.0, 360.0]), np.array([372.0, 380.0])).tolist() == \
        ["", "T above 373 K (pressurised water)"]


# ----------------------------------------------------------------------------- any stimulus, theory scenes

def _toy_amax_case(write_case, nv_vm):
    return write_case(f"""
        title = "A_max of a pH-driven gel"
        [scene]
        kind = "amax-map"
        alpha0 = 0.8
        nv_vm = [{nv_vm}]
        phi_i = {{ start = 0.05, stop = 0.3, num = 6 }}
        eps_par = {{ start = -0.3, stop = 0.5, num = 5 }}
        plot = false
        compare_constant_chi = true
        [model]
        kind = "toy-ph"
        """)


def test_a_ph_driven_gel_runs_through_amax_map(write_case, tmp_path):
    """The amax-map scene, from a case file, with a model whose stimulus is pH: every point
    solves the free and held relations of its own closed-form chi_bar (brentq, not gelkit's
    solvers), A_max = (phi'_f/phi'_i)^(1/2) (Eq. 12) and the model's own note is attached."""
    registry.register("model", "toy-ph", ToyPH)
    try:
        from gelkit.runner import run_case

        info = run_case(_toy_amax_case(write_case, 1e-3), out=tmp_path / "out")
    finally:
        registry.unregister("model", "toy-ph")
    assert info["status"] == "ok"
    rows = list(csv.DictReader(open(tmp_path / "out" / "amax_map.csv")))
    assert len(rows) == 30 and (tmp_path / "out" / "amax_map_constant_chi.csv").exists()
    toy, n = ToyPH(), 1e-3
    for r in rows:
        phi_i, phi_f, lam = float(r["phi_i"]), float(r["phi_f"]), float(r["lam_par"])
        assert r["reason"] == ""
        # the free gel's pH at phi_i and phi_f, in closed form
        for phi, s in ((phi_i, float(r["s_i"])), (phi_f, float(r["s_f"]))):
            pH = (fr.chi_free(phi, n) - 0.25 - 0.1 * (2 * phi - 1)) / 0.05
            assert s == pytest.approx(pH, rel=1e-10, abs=1e-10)
        # the held gel at lam_par, solved independently (one root: Eq. 6 is monotonic here)
        assert r["n_roots_i"] == "1" and r["n_roots_f"] == "1"
        for key, s in (("phi_ci", float(r["s_i"])), ("phi_cf", float(r["s_f"]))):
            ref = brentq(lambda p: toy.chi_bar(p, s) - fr.chi_constrained(p, n, lam), 1e-6, 1 - 1e-9,
                         xtol=1e-15, rtol=1e-14)
            assert float(r[key]) == pytest.approx(ref, rel=1e-9)
        assert float(r["A_max"]) == pytest.approx(np.sqrt(float(r["phi_cf"]) / float(r["phi_ci"])), rel=1e-12)
        assert ("pH above 11" in r["note"]) == (max(float(r["s_i"]), float(r["s_f"])) > 11.0)
    assert any("pH above 11" in r["note"] for r in rows)


def test_a_phi_independent_ph_model_gives_the_constant_chi_amax():
    """With c2 = 0 the pH model is constant chi in disguise (chi = c0 + c1 pH): the
    phi-dependent back-end must reproduce the closed-form A_max of Eq. 5-6, the stimulus
    mapping linearly (pH = (chi - c0)/c1)."""
    toy = ToyPH(ToyPH.Params(c2=0.0))
    phi, eps = np.meshgrid(np.linspace(0.05, 0.3, 7), np.linspace(-0.4, 0.8, 6), indexing="ij")
    g = amax_grid(toy, 0.8, 1e-3, phi, eps)
    c = amax_grid(ConstantChi(), 0.8, 1e-3, phi, eps)
    assert (g["reason"] == "").all() and (c["reason"] == "").all()
    assert np.allclose(g["A_max"], c["A_max"], rtol=1e-10)
    assert np.allclose(g["s_i"], (c["s_i"] - 0.25) / 0.05, rtol=1e-10, atol=1e-10)


def test_a_ph_driven_gel_runs_through_t_phi_and_chi_curves(tmp_path):
    from gelkit_builtins.scenes.peo_scenes import ChiCurves, TPhiCurves

    toy, n = ToyPH(), 2e-3
    sc = TPhiCurves(TPhiCurves.Params(nv_vm=n, phi={"start": 0.05, "stop": 0.5, "num": 12}, phi_c=[0.1]),
                    model=toy)
    out = sc.run(RunContext(tmp_path / "t"))
    assert out["free"]["non_monotonic_stretches"] == []
    assert any("free pH at phi" in k for k in out["headline"])
    rows = list(csv.DictReader(open(tmp_path / "t" / "t_phi.csv")))
    for r in rows:
        phi = float(r["phi"])
        pH = (fr.chi_free(phi, n) - 0.25 - 0.1 * (2 * phi - 1)) / 0.05
        assert float(r["s_free"]) == pytest.approx(pH, rel=1e-10, abs=1e-10)
    cc = ChiCurves(ChiCurves.Params(stimulus=[4.0, 9.0], phi={"start": 0.01, "stop": 0.7, "num": 9}), model=toy)
    cc.run(RunContext(tmp_path / "c"))
    rows = list(csv.DictReader(open(tmp_path / "c" / "chi_curves.csv")))
    assert len(rows) == 18
    for r in rows:
        phi, s = float(r["phi"]), float(r["stimulus"])
        assert float(r["chi_bar_osmotic"]) == pytest.approx(toy.chi_bar(phi, s), rel=1e-9)
        # the paper's printed form chi_eff - phi d chi_eff/d phi, in closed form
        assert float(r["chi_bar_printed"]) == pytest.approx(toy.chi_eff(phi, s) - 0.1 * phi, rel=1e-9)


def test_scenes_that_need_constant_chi_refuse_a_ph_model():
    from gelkit_builtins.scenes.chi_phi import ChiPhiCurves

    problems = ChiPhiCurves.check({"model": ("toy-ph", ToyPH, ToyPH.Params())})
    assert problems and problems[0].startswith("model.kind:") and "'toy-ph'" in problems[0]


def test_mixing_traits_are_all_documented():
    """Every capability mixing_trait knows has a default on MixingModelBase and is named in the
    MixingModel docstring, so the contract says everything the code relies on."""
    from gelkit.interfaces import MixingModel

    for name in MIXING_TRAITS:
        assert name in MixingModelBase.__dict__, name
        assert name in MixingModel.__doc__, name


def test_a_model_missing_a_required_member_is_named_before_any_work():
    from gelkit.case import probe_model
    from gelkit.errors import PluginError

    class NoBounds:
        stimulus = "salt"

        def f_mix(self, phi, s):
            return 0 * phi

    with pytest.raises(PluginError, match=r"model plugin 'nb' .*NoBounds\) lacks stimulus_bounds"):
        probe_model("nb", NoBounds())
    probe_model("toy-ph", ToyPH())   # a complete model passes, probed at its own pH 7
