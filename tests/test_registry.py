"""Plugin discovery: entry points built by hand, so no install is needed to test it."""

from importlib.metadata import EntryPoint

import pytest

from gelkit import registry
from gelkit.errors import PluginError


@pytest.fixture
def fake_eps(monkeypatch):
    """Replace the installed entry points of gelkit.models with hand-made ones."""
    eps = {"gelkit.models": [
        EntryPoint("good", "gelkit_builtins.models.constant_chi:ConstantChi", "gelkit.models"),
        EntryPoint("broken", "no_such_package.models:Model", "gelkit.models"),
        EntryPoint("good", "gelkit_builtins.models.peo:PEODormidontova", "gelkit.models"),
    ]}
    monkeypatch.setattr(registry, "entry_points", lambda group: eps.get(group, []))
    registry._loaded.clear()
    yield
    registry._loaded.clear()


def test_lookup_loads_lazily_and_duplicates_warn(fake_eps):
    with pytest.warns(UserWarning, match="two model plugins named 'good'"):
        cls = registry.load("model", "good")
    assert cls.__name__ == "ConstantChi"  # the first one wins


def test_broken_plugin_is_reported_by_name_and_breaks_nothing(fake_eps):
    with pytest.warns(UserWarning), pytest.raises(
            PluginError, match="'broken'.*no_such_package.*ModuleNotFoundError"):
        registry.load("model", "broken")
    with pytest.warns(UserWarning):
        rows = {r["name"]: r for r in registry.describe() if r["section"] == "model"}
    assert rows["broken"]["status"] == "error" and "ModuleNotFoundError" in rows["broken"]["summary"]
    assert rows["good"]["status"] == "ok"


def test_unknown_name_lists_choices_with_a_close_match(fake_eps):
    with pytest.warns(UserWarning), pytest.raises(PluginError) as err:
        registry.load("model", "godo")
    assert "did you mean 'good'" in str(err.value) and "'broken'" in str(err.value)


def test_in_process_registration_overrides_and_is_listed(fake_eps):
    from gelkit_builtins.models.constant_chi import ConstantChi

    class Mine(ConstantChi):
        """My model."""

    registry.register("model", "mine", Mine)
    try:
        assert registry.load("model", "mine") is Mine
        with pytest.warns(UserWarning):
            assert "mine" in registry.names("model")
    finally:
        registry.unregister("model", "mine")


def test_unknown_section():
    with pytest.raises(PluginError, match="sections are model, geometry, solver, scene, material"):
        registry.names("texture")


# ---------------------------------------------------------------- isolation and the contract

BROKEN_MODULES = {
    "exits_at_import": "import sys\nsys.exit(3)\n",
    "raises_base_exception": "raise BaseException('a plugin that raises BaseException')\n",
    "not_a_class": "def Model(params):\n    return None\n",
    "no_params": ("class Model:\n    stimulus = 'chi'\n    stimulus_bounds = (0, 1)\n"
                  "    def f_mix(self, phi, s):\n        return phi\n"),
    "plain_pydantic": ("from pydantic import BaseModel\nclass Model:\n    class Params(BaseModel):\n"
                       "        pass\n    stimulus = 'chi'\n    stimulus_bounds = (0, 1)\n"
                       "    def f_mix(self, phi, s):\n        return phi\n"),
    "no_f_mix": ("from gelkit.schema import StrictModel\nclass Model:\n    class Params(StrictModel):\n"
                 "        pass\n"),
}


@pytest.fixture
def broken_eps(monkeypatch, tmp_path):
    """gelkit.models entry points: the built-in constant-chi and one broken module each."""
    for mod, text in BROKEN_MODULES.items():
        (tmp_path / f"{mod}.py").write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = {"gelkit.models": [EntryPoint("constant-chi", "gelkit_builtins.models.constant_chi:ConstantChi",
                                        "gelkit.models")]
           + [EntryPoint(mod, f"{mod}:Model", "gelkit.models") for mod in BROKEN_MODULES]}
    real = registry.entry_points
    monkeypatch.setattr(registry, "entry_points", lambda group: eps.get(group) or real(group=group))
    registry._loaded.clear()
    yield
    registry._loaded.clear()


@pytest.mark.parametrize("mod,expect", [
    ("exits_at_import", "failed to load: SystemExit: 3"),
    ("raises_base_exception", "failed to load: BaseException: a plugin that raises BaseException"),
    ("not_a_class", "it needs a class (it is a function)"),
    ("no_params", "it needs a Params class (a subclass of gelkit.schema.StrictModel)"),
    ("plain_pydantic", "a Params that subclasses gelkit.schema.StrictModel (it is Model.Params)"),
    ("no_f_mix", "a method f_mix(); an attribute stimulus"),
])
def test_a_broken_plugin_is_reported_with_what_is_missing(broken_eps, mod, expect):
    with pytest.raises(PluginError) as err:
        registry.load("model", mod)
    assert f"model plugin {mod!r}" in str(err.value) and expect in str(err.value), str(err.value)


def test_plugins_lists_everything_although_one_calls_sys_exit_at_import(broken_eps):
    from typer.testing import CliRunner

    from gelkit.cli import app

    res = CliRunner().invoke(app, ["plugins"])
    assert res.exit_code == 0, res.output
    lines = {line.split()[2]: line for line in res.output.splitlines() if line.split()[1] == "model"}
    assert set(BROKEN_MODULES) | {"constant-chi"} <= set(lines), res.output
    assert lines["constant-chi"].startswith("ok ") and lines["exits_at_import"].startswith("ERR"), res.output
    assert "SystemExit" in lines["exits_at_import"], res.output
    assert all(line.split()[0] == "ok" for line in res.output.splitlines() if line.split()[1] == "scene")


def test_a_case_naming_a_broken_plugin_is_refused_with_exit_2(broken_eps, tmp_path):
    from typer.testing import CliRunner

    from gelkit.cli import app

    case = tmp_path / "c.toml"
    case.write_text('[scene]\nkind = "chi-curves"\n[model]\nkind = "no_params"\n')
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "model.kind: model plugin 'no_params'" in res.output, res.output
    assert "Params" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "out").exists()


def test_entry_points_are_read_once_until_rescan(monkeypatch):
    """The installed plugins are scanned once per process; rescan() reads them again."""
    calls = []
    eps = {"gelkit.models": [EntryPoint("good", "gelkit_builtins.models.constant_chi:ConstantChi",
                                        "gelkit.models")]}

    def fake(group):
        calls.append(group)
        return eps.get(group, [])

    monkeypatch.setattr(registry, "entry_points", fake)
    assert registry.names("model") == ["good"] and registry.names("model") == ["good"]
    assert calls == ["gelkit.models"]
    eps["gelkit.models"].append(EntryPoint("new", "gelkit_builtins.models.peo:PEODormidontova", "gelkit.models"))
    assert registry.names("model") == ["good"]             # installed later: not seen ...
    registry.rescan()
    assert registry.names("model") == ["good", "new"]      # ... until rescan()
    assert calls == ["gelkit.models", "gelkit.models"]
    registry.rescan()
