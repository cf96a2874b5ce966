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
    class Mine:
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
