"""Case files: TOML, validated in two stages before any work is done.

Stage 1 checks the layout: known top-level keys, each plugin section a table with a ``kind``.
Stage 2 looks each ``kind`` up in the registry and validates the rest of the section with
that plugin's own ``Params`` model (``extra="forbid"``), re-prefixing error locations
(``geometry.D``). Every problem is reported at once, one line each:
``case.toml: geometry.D: D must be larger than d (got D = 8, d = 10)``.
Case files are data: nothing in them is evaluated or imported except installed plugins.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from gelkit import registry
from gelkit.errors import CaseError, PluginError
from gelkit.messages import close_match, format_validation_error
from gelkit.sizes import Estimate
from gelkit.sizes import check as check_memory

PLUGIN_SECTIONS = ("scene", "model", "geometry", "solver")
#: deepest nesting of tables and lists a case file may have (the shipped cases need 4)
MAX_DEPTH = 12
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
        _name, scene_cls, scene_params = self.sections["scene"]
        if "model" in instances:
            probe_model(self.sections["model"][0], instances["model"])
            if "solver" not in instances:  # a cell solver names a non-finite model itself, keeping its steps
                instances["model"] = watch_model(self.sections["model"][0], instances["model"])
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


#: the mixing-model methods whose values are watched during a run
WATCHED = ("f_mix", "df_mix", "d2f_mix")


def watch_model(name: str, model):
    """The same model, its f_mix, df_mix and d2f_mix watched: a non-finite value at a finite
    0 < phi < 1 and a stimulus inside its ``stimulus_bounds`` raises a PluginError naming the
    plugin, the method, phi and the stimulus (the model's fault, not "no root" of the physics).
    The instance keeps its class name, attributes and state (its class becomes a subclass)."""
    base = type(model)
    methods = {m: _watched(name, base, m) for m in WATCHED if callable(getattr(base, m, None))}
    watched = type(base.__name__, (base,), {**methods, "__module__": base.__module__,
                                            "__qualname__": base.__qualname__})
    try:
        model.__class__ = watched
    except TypeError:  # __slots__ or a built-in type: left unwatched
        pass
    return model


def _watched(plugin: str, base: type, method: str):
    fn = getattr(base, method)

    def checked(self, phi, s, *args, **kwargs):
        out = fn(self, phi, s, *args, **kwargs)
        try:
            import numpy as np

            with np.errstate(all="ignore"):
                phi_, s_, out_ = np.broadcast_arrays(np.asarray(phi, float), np.asarray(s, float),
                                                     np.asarray(out, float))
            lo, hi = getattr(self, "stimulus_bounds", (-np.inf, np.inf))
            bad = (~np.isfinite(out_) & np.isfinite(phi_) & (phi_ > 0) & (phi_ < 1)
                   & (s_ >= lo) & (s_ <= hi))
        except (TypeError, ValueError):
            return out  # shapes that do not broadcast: the probe reports those
        if bad.any():
            k = np.flatnonzero(bad.ravel())[0]
            stim = getattr(self, "stimulus", "s")
            raise PluginError(
                f"model plugin {plugin!r} ({base.__module__}.{base.__qualname__}) returned "
                f"{method} = {out_.ravel()[k]} at phi = {phi_.ravel()[k]:.10g}, {stim} = "
                f"{s_.ravel()[k]:.10g} ({int(bad.sum())} non-finite value(s) inside its domain "
                f"0 < phi < 1, {lo:g} <= {stim} <= {hi:g}); this is a fault of the model, not a "
                "missing root of the physics")
        return out

    checked.__name__ = checked.__qualname__ = method
    checked.__doc__ = fn.__doc__
    return checked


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
        params = validate_params(cls.Params, {k: v for k, v in table.items() if k != "kind"})
    except ValidationError as exc:
        raise ValueError("; ".join(format_validation_error(exc, cls.Params, prefix=kind))) from None
    return {"kind": kind, **params.model_dump()}


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise CaseError(f"case file {what}; give the path of a .toml case file", file=str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CaseError("not a UTF-8 text file; a case file is TOML text", file=str(path)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"TOML syntax error: {exc}", file=str(path)) from None
    except RecursionError:
        raise CaseError(f"{_deepest_line(text)}: nested more than {MAX_DEPTH} levels of lists or "
                        "tables; a case file needs only a few", file=str(path)) from None
    _check_depth(data, str(path))
    return data


def _check_depth(data: dict, file: str) -> None:
    """Refuse nesting deeper than MAX_DEPTH (walked without recursion), naming the field."""
    stack = [((), data)]
    while stack:
        where, node = stack.pop()
        if len(where) > MAX_DEPTH:
            raise CaseError(f"{'.'.join(map(str, where[:MAX_DEPTH]))}: nested more than {MAX_DEPTH} "
                            "levels of lists or tables; a case file needs only a few", file=file)
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        stack.extend(((*where, k), v) for k, v in items)


def _deepest_line(text: str) -> str:
    """'line N (key)' of the first line where brackets nest deeper than MAX_DEPTH (for a file
    the TOML parser could not read for its depth); strings are skipped."""
    depth, quote = 0, None
    for n, line in enumerate(text.splitlines(), 1):
        for i, ch in enumerate(line):
            if quote:
                quote = None if ch == quote and line[i - 1] != "\\" else quote
            elif ch in "\"'":
                quote = ch
            elif ch == "#":
                break
            elif ch in "[{":
                depth += 1
                if depth > MAX_DEPTH:
                    key = line.split("=", 1)[0].strip() if "=" in line else line.strip()[:40]
                    return f"line {n} ({key})"
            elif ch in "]}":
                depth -= 1
    return "the file"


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
    if not problems:
        problems.extend(_check_size(case.sections))
    if problems:
        raise CaseError(problems, file=file)
    return case


def estimate(sections: dict) -> Estimate | None:
    """The size of a case's job before any work: the scene's own ``estimate(sections)``, else,
    for a scene with a geometry and a solver, the solver's estimate on the geometry's mesh
    estimate (:func:`cell_estimate`); None when nothing can say."""
    scene_cls = sections["scene"][1]
    fn = getattr(scene_cls, "estimate", None)
    return fn(sections) if callable(fn) else cell_estimate(sections)


def cell_estimate(sections: dict, **geometry_update) -> Estimate | None:
    """Memory of a cell solve from ``geometry.estimate()`` (cells, nodes) and
    ``solver.estimate(mesh)`` (unknowns, bytes); ``geometry_update`` changes geometry parameters
    first (a convergence study's finer levels)."""
    if "geometry" not in sections or "solver" not in sections:
        return None
    _g, g_cls, g_params = sections["geometry"]
    _s, s_cls, s_params = sections["solver"]
    if not (callable(getattr(g_cls, "estimate", None)) and callable(getattr(s_cls, "estimate", None))):
        return None
    if geometry_update:
        g_params = g_params.model_copy(update=geometry_update)
    mesh = g_cls(g_params).estimate()
    solve = s_cls(s_params).estimate(mesh)
    return Estimate(solve["bytes"], f"{mesh['cells']:,} cells, {mesh['points']:,} nodes, "
                    f"{solve['unknowns']:,} unknowns", mesh.get("hint", "use a coarser mesh"),
                    field="geometry", unknowns=solve["unknowns"])


def _check_size(sections: dict) -> list[str]:
    try:
        est = estimate(sections)
    except Exception as exc:  # noqa: BLE001 - a plugin's estimate must not crash validation
        name, cls, _p = sections["scene"]
        return [f"scene: the size of the job could not be estimated ({type(exc).__name__}: {exc}); "
                f"check the parameters of scene {name!r} and its sections"]
    problem = check_memory(est)
    return [problem] if problem else []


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
        case.sections[sec] = (kind, cls, validate_params(cls.Params, params))
    except ValidationError as exc:
        problems.extend(format_validation_error(exc, cls.Params, prefix=sec))


def validate_params(model: type[BaseModel], params: dict) -> BaseModel:
    """Validate a case-file table as the JSON-like data it is: strictly typed (a string is not
    a number), with TOML's lists accepted where a field is a tuple."""
    return model.model_validate_json(json.dumps(params, allow_nan=True, default=str))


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
