"""Objects that describe themselves: a validated case, the registry's plugin records, the models."""

from gelkit import registry
from gelkit.runner import load_case
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova

from .conftest import CASES


def test_a_case_names_its_file_title_and_plugins():
    case = load_case(CASES / "fig3_peo_amax.toml")
    text = repr(case)
    assert text.startswith(f"Case({str(CASES / 'fig3_peo_amax.toml')!r}, {case.title!r}")
    assert "scene='amax-map'" in text and "model='peo'" in text


def test_a_plugin_record_names_section_target_origin_and_status():
    from gelkit_builtins.models.constant_chi import ConstantChi

    class Mine(ConstantChi):  # a plugin must keep the contract to be listed "ok"
        """My model."""

    registry.register("model", "mine", Mine)
    try:
        rec = {r.name: r for r in registry.describe() if r.section == "model"}["mine"]
    finally:
        registry.unregister("model", "mine")
    assert rec["status"] == rec.status == "ok" and rec.summary == "My model."
    assert rec.target.endswith(":test_a_plugin_record_names_section_target_origin_and_status.<locals>.Mine")
    assert repr(rec) == f"PluginRecord(model 'mine' = {rec.target} from registered in-process, ok)"
    assert rec.as_dict()["origin"] == "registered in-process"


def test_the_models_name_their_parameters():
    assert repr(ConstantChi()) == "ConstantChi(stimulus chi in (-50, 50))"
    peo = repr(PEODormidontova(PEODormidontova.Params(dE_w=-1900.0)))
    assert peo.startswith("PEODormidontova(dE_w=-1900.0, dS_w=-3.47,") and peo.endswith("; stimulus T in (200, 800))")
    assert "chi_B=156.5, f_v=0.46; " in peo
