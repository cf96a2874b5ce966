"""Case files: TOML, validated in two stages before any work is done.

Stage 1 checks the layout: known top-level keys, each plugin section a table with a ``kind``.
Stage 2 looks each ``kind`` up in the registry and validates the rest of the section with
that plugin's own ``Params`` model (``extra="forbid"``), re-prefixing error locations
(``geometry.D``). Every problem is reported at once, one line each:
``case.toml: geometry.D: D must be larger than d (got D = 8, d = 10)``.
Case files are data: nothing in them is evaluated or imported except installed plugins.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from gelkit import registry
from gelkit.errors import CaseError, PluginError
from gelkit.messages import close_match, format_validation_error

PLUGIN_SECTIONS = ("scene", "model", "geometry", "solver")
TOP_KEYS = {"title": str, "description": str}
#: handled by gelkit.sweep (the runner decides): each point is validated as a case of its own
SWEEP_KEY = "sweep"


@dataclass
class Case:
    """A validated case: the scene and each plugin section as (name, class, params)."""

    file: str
    title: str
    sections: dict[str, tuple[str, type, BaseModel]] = field(default_factory=dict)

    def __repr__(self) -> str:
        """The file, the title and the plugin of each section, e.g.
        ``Case('cases/fig2_amax_map.toml', 'Fig. 2: ...', scene='amax-map', model='constant-chi')``."""
        kinds = "".join(f", {sec}={name!r}" for sec, (name, _cls, _p) in self.sections.items())
        return f"Case({self.file!r}, {self.title!r}{kinds})"

    def resolved(self) -> dict[str, Any]:
        """The case with every default filled in (recorded in run.json)."""
        out: dict[str, Any] = {"title": self.title}
        for sec, (name, _cls, params) in self.sections.items():
            out[sec] = {"kind": name, **params.model_dump(mode="json")}
        return out

    def build(self):
        """Instantiate the plugins and the scene (which receives the ones it requires).

        A mixing model is probed once (shapes and finiteness on a few phi) so that a broken
        plugin is reported by name before any work, not as a NaN deep inside a solver."""
        instances = {}
        for sec, (name, cls, params) in self.sections.items():
            if sec == "scene":
                continue
            try:
                instances[sec] = cls(params)
            except Exception as exc:
                raise PluginError(f"{sec} plugin {name!r} ({cls.__module__}.{cls.__qualname__}) "
                                  f"failed to start: {type(exc).__name__}: {exc}") from exc
        if "model" in instances:
            probe_model(self.sections["model"][0], instances["model"])
        _name, scene_cls, scene_params = self.sections["scene"]
        return scene_cls(scene_params, **instances)


def probe_model(name: str, model) -> None:
    """Check a mixing model's output on a few phi at a mid stimulus: shape and finiteness."""
    import numpy as np

    from gelkit.interfaces import mixing_trait

    where = f"model plugin {name!r} ({type(model).__module__}.{type(model).__qualname__})"
    missing = [a for a in ("stimulus", "stimulus_bounds", "f_mix") if not hasattr(model, a)]
    if missing:
        raise PluginError(f"{where} lacks {', '.join(missing)}: a mixing model names its stimulus, "
                          "its stimulus_bounds (lo, hi) and gives f_mix(phi, s) (gelkit.interfaces.MixingModel)")
    s = mixing_trait(model, "probe_stimulus")
    phi = np.array([[1e-3, 0.1], [0.5, 0.9]])
    try:
        f = np.asarray(model.f_mix(phi, s))
    except Exception as exc:
        raise PluginError(f"{where} raised in f_mix: {type(exc).__name__}: {exc}") from exc
    if f.shape != phi.shape:
        raise PluginError(f"{where}: f_mix returned shape {f.shape} for phi of shape {phi.shape}; "
                          "it must be elementwise (vectorised over phi)")
    if not np.all(np.isfinite(f)):
        bad = phi[~np.isfinite(f)].tolist()
        raise PluginError(f"{where}: f_mix is not finite at phi = {bad} (stimulus {s:g}), inside "
                          "the domain 0 < phi < 1")


def plugin_table(section: str, table: Any) -> dict:
    """Validate a nested table naming a plugin of ``section`` (``{kind = "neo-hookean", ...}``, as
    a geometry's ``fiber``) through that plugin's own ``Params``; returns the table with every
    default filled in. Raises ValueError, one problem per "; "-separated part, each located at
    the plugin's field (``neo-hookean.contrast: ...``)."""
    if not isinstance(table, dict) or not isinstance(table.get("kind"), str):
        raise ValueError(f"must be a table with kind = one of {', '.join(registry.names(section))} "
                         f"(got {table!r})")
    kind = table["kind"]
    try:
        cls = registry.load(section, kind)
    except PluginError as exc:
        raise ValueError(f"kind: {exc}") from None
    try:
        params = cls.Params(**{k: v for k, v in table.items() if k != "kind"})
    except ValidationError as exc:
        raise ValueError("; ".join(format_validation_error(exc, cls.Params, prefix=kind))) from None
    return {"kind": kind, **params.model_dump()}


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise CaseError(f"case file {what}; give the path of a .toml case file", file=str(path))
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"TOML syntax error: {exc}", file=str(path)) from None
    except UnicodeDecodeError:
        raise CaseError("not a UTF-8 text file; a case file is TOML text", file=str(path)) from None


def validate_case(data: dict, file: str = "<case>") -> Case:
    problems: list[str] = []
    allowed = set(TOP_KEYS) | set(PLUGIN_SECTIONS) | {SWEEP_KEY}
    for key, value in data.items():
        if key == SWEEP_KEY:
            continue
        if key not in allowed:
            problems.append(f"{key}: unknown top-level key{close_match(key, allowed)}; allowed: "
                            + ", ".join(sorted(allowed)))
        elif key in TOP_KEYS and not isinstance(value, TOP_KEYS[key]):
            problems.append(f"{key}: must be a string (got {value!r})")
    if "scene" not in data:
        problems.append("scene: missing section [scene] with kind = one of "
                        + ", ".join(registry.names("scene")))
    case = Case(file=file, title=str(data.get("title", Path(file).stem)))
    for sec in PLUGIN_SECTIONS:
        if sec in data:
            _validate_section(sec, data[sec], case, problems)
    if "scene" in case.sections:
        _check_requires(data, case, problems)
        check = getattr(case.sections["scene"][1], "check", None)
        if check is not None and not problems:
            problems.extend(check(case.sections))
    if problems:
        raise CaseError(problems, file=file)
    return case


def _validate_section(sec: str, table: Any, case: Case, problems: list[str]) -> None:
    if not isinstance(table, dict):
        problems.append(f"{sec}: must be a table [{sec}] (got {table!r})")
        return
    kind = table.get("kind")
    if not isinstance(kind, str):
        problems.append(f"{sec}.kind: required, a string naming the {sec} plugin; available: "
                        + ", ".join(registry.names(sec)))
        return
    try:
        cls = registry.load(sec, kind)
    except PluginError as exc:
        problems.append(f"{sec}.kind: {exc}")
        return
    missing = registry.missing_extra(getattr(cls, "requires_modules", ()))
    if missing:
        problems.append(f"{sec}.kind: {sec} plugin {kind!r} {missing}")
        return
    params = {k: v for k, v in table.items() if k != "kind"}
    try:
        case.sections[sec] = (kind, cls, cls.Params(**params))
    except ValidationError as exc:
        problems.extend(format_validation_error(exc, cls.Params, prefix=sec))


def _check_requires(data: dict, case: Case, problems: list[str]) -> None:
    name, scene_cls, _ = case.sections["scene"]
    requires = tuple(getattr(scene_cls, "requires", ()))
    for sec in PLUGIN_SECTIONS[1:]:
        if sec in requires and sec not in data:
            problems.append(f"{sec}: scene {name!r} needs a [{sec}] section with kind = one of "
                            + ", ".join(registry.names(sec)))
        elif sec in data and sec not in requires:
            problems.append(f"{sec}: scene {name!r} does not use a [{sec}] section; remove it"
                            + (f" (it uses: {', '.join(requires)})" if requires else ""))
