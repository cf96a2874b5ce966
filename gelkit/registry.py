"""Plugin registry: entry-point groups, loaded lazily by name.

Built-in plugins register through the same entry points a third-party package uses
(``[project.entry-points."gelkit.models"]`` in its pyproject.toml). :func:`register` adds a
plugin in-process (tests, notebooks). An unknown name fails with the available names and a
close match; a plugin that fails to import (whatever it raises, SystemExit included; only
Ctrl-C goes through) is reported by name and breaks nothing else. Every plugin is held to the
contract of its group when it loads (:data:`CONTRACT`): a class with a ``Params`` that subclasses
:class:`gelkit.schema.StrictModel` and the members of its interface; one message names all
that is missing.
"""

from __future__ import annotations

import difflib
import importlib.util
import warnings
from dataclasses import asdict, dataclass
from email.message import Message
from email.parser import HeaderParser
from importlib.metadata import Distribution, EntryPoint, entry_points

from gelkit.errors import PluginError

#: case-file section -> entry-point group
GROUPS = {
    "model": "gelkit.models",
    "geometry": "gelkit.geometries",
    "solver": "gelkit.solvers",
    "scene": "gelkit.scenes",
    "material": "gelkit.materials",   # solid materials of an elastic fiber (geometry.fiber)
}

#: what each group's plugins must have besides a class with a StrictModel ``Params``
#: (gelkit/interfaces.py): methods, then class attributes (a model's ``stimulus_bounds`` may be
#: set per instance: the start-up probe checks it)
CONTRACT = {
    "model": (("f_mix",), ("stimulus",)),
    "geometry": (("build",), ()),
    "solver": (("solve",), ()),
    "scene": (("run",), ()),
    "material": (("energy", "first_piola", "tangent"), ()),
}
#: optional dependencies of the built-in plugins: extra -> modules (pyproject.toml's extras)
EXTRAS = {"fe": ("pyamg", "vtk", "meshio")}

_local: dict[str, dict[str, object]] = {section: {} for section in GROUPS}
_loaded: dict[tuple[str, str], object] = {}
#: entry points per (lookup function, section): the installed plugins are read once per process
#: (each ``entry_points()`` call scans every installed distribution's metadata)
_found: dict[tuple[object, str], tuple[dict[str, EntryPoint], list[str]]] = {}
_origins: dict[EntryPoint, str] = {}
#: every installed entry point, from one scan of the distributions' metadata (a run looks up
#: four sections: one scan instead of four, 8 ms each with 140 distributions installed)
_every: list = []
_installed = entry_points


def register(section: str, name: str, cls: object) -> None:
    """Register ``cls`` under ``name`` for ``section`` in this process (overrides entry points)."""
    _check_section(section)
    _local[section][name] = cls


def unregister(section: str, name: str) -> None:
    _local[section].pop(name, None)
    _loaded.pop((section, name), None)


def _check_section(section: str) -> None:
    if section not in GROUPS:
        raise PluginError(f"unknown plugin section {section!r}; sections are {', '.join(GROUPS)}")


def entry_points_of(section: str) -> dict[str, EntryPoint]:
    """Installed entry points of a section by name; duplicates warn, the first one wins.
    Read once per process (and per ``entry_points`` function, which the tests replace)."""
    _check_section(section)
    key = (entry_points, section)
    if key not in _found:
        _found[key] = _scan(section)
    found, duplicates = _found[key]
    for text in duplicates:
        warnings.warn(text, stacklevel=2)
    return dict(found)


def rescan() -> None:
    """Forget the installed plugins read so far (after installing one into a running process)."""
    _found.clear()
    _origins.clear()
    _loaded.clear()
    _every.clear()


def _group(name: str):
    """The entry points of group ``name``: from one scan of every group when ``entry_points`` is
    importlib's (the tests replace it with a lookup by group)."""
    if entry_points is not _installed:
        return entry_points(group=name)
    if not _every:
        _every.append(entry_points())
    return _every[0].select(group=name)


def _scan(section: str) -> tuple[dict[str, EntryPoint], list[str]]:
    found: dict[str, EntryPoint] = {}
    duplicates = []
    for ep in _group(GROUPS[section]):
        if ep.name in found and found[ep.name].value != ep.value:
            duplicates.append(f"gelkit: two {section} plugins named {ep.name!r} "
                              f"({found[ep.name].value} and {ep.value}); using the first")
            continue
        found.setdefault(ep.name, ep)
    return found, duplicates


def metadata_headers(dist: Distribution) -> Message:
    """The header fields (Name, Version, ...) of an installed distribution's metadata.

    Only the headers are parsed: ``Distribution.name`` and ``.version`` parse the whole file,
    long description included (gelkit's is its README), on every access."""
    text = dist.read_text("METADATA") or dist.read_text("PKG-INFO") or ""
    return HeaderParser().parsestr(text.replace("\r\n", "\n").partition("\n\n")[0])


def origin(ep: EntryPoint) -> str | None:
    """"name version" of the distribution that installs ``ep`` (None if unknown); its metadata is
    read once per process."""
    if ep not in _origins:
        head = metadata_headers(ep.dist) if ep.dist else None
        _origins[ep] = f"{head['Name']} {head['Version']}" if head is not None else None
    return _origins[ep]


def names(section: str) -> list[str]:
    """Every plugin name available for ``section`` (installed and registered in-process)."""
    return sorted(set(entry_points_of(section)) | set(_local[section]))


def unknown_name_message(section: str, name: str) -> str:
    avail = names(section)
    close = difflib.get_close_matches(name, avail, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    listing = ", ".join(repr(a) for a in avail) or "none installed"
    return f"unknown {section} {name!r}{hint} Available: {listing}"


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing_extra(modules) -> str | None:
    """None if every module imports, else what to install: "needs pyamg, vtk (the finite-element
    extra): pip install 'gelkit[fe]'". A plugin names its optional modules in ``requires_modules``."""
    missing = [m for m in modules if not _importable(m)]
    if not missing:
        return None
    extras = sorted({e for e, mods in EXTRAS.items() for m in missing if m in mods})
    names = ",".join(extras)
    how = (f" (the finite-element extra): pip install 'gelkit[{names}]' (from a checkout of gelkit: "
           f"pip install -e '.[{names}]')" if extras else f": pip install {' '.join(missing)}")
    return f"needs {', '.join(missing)}, not installed{how}"


def load(section: str, name: str):
    """The plugin class registered as ``name`` in ``section``."""
    _check_section(section)
    if name in _local[section]:
        obj = _local[section][name]
        _hold_to_contract(section, name, obj, "registered in-process")
        return obj
    key = (section, name)
    if key in _loaded:
        return _loaded[key]
    eps = entry_points_of(section)
    if name not in eps:
        raise PluginError(unknown_name_message(section, name))
    ep = eps[name]
    dist = f" from {origin(ep)}" if ep.dist else ""
    try:
        obj = ep.load()
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - a broken plugin (even sys.exit) must not take others down
        hint = missing_extra([exc.name]) if isinstance(exc, ModuleNotFoundError) and exc.name else None
        raise PluginError(f"{section} plugin {name!r} ({ep.value}{dist}) failed to load: "
                          f"{type(exc).__name__}: {exc}" + (f"; it {hint}" if hint else "")) from None
    _hold_to_contract(section, name, obj, f"{ep.value}{dist}")
    _loaded[key] = obj
    return obj


def contract_problems(section: str, obj) -> list[str]:
    """What ``obj`` lacks to be a plugin of ``section`` (empty when it has everything)."""
    from gelkit.schema import StrictModel

    if not isinstance(obj, type):
        return [f"a class (it is a {type(obj).__name__})"]
    missing = []
    params = getattr(obj, "Params", None)
    if params is None:
        missing.append("a Params class (a subclass of gelkit.schema.StrictModel)")
    elif not (isinstance(params, type) and issubclass(params, StrictModel)):
        missing.append("a Params that subclasses gelkit.schema.StrictModel (it is "
                       f"{getattr(params, '__qualname__', type(params).__name__)})")
    methods, attributes = CONTRACT[section]
    missing += [f"a method {m}()" for m in methods if not callable(getattr(obj, m, None))]
    missing += [f"an attribute {a}" for a in attributes if not hasattr(obj, a)]
    return missing


def _hold_to_contract(section: str, name: str, obj, where: str) -> None:
    missing = contract_problems(section, obj)
    if missing:
        raise PluginError(f"{section} plugin {name!r} ({where}) breaks the plugin contract of "
                          f"gelkit.{GROUPS[section].split('.')[1]}: it needs " + "; ".join(missing)
                          + " (see gelkit/interfaces.py)")


@dataclass(frozen=True)
class PluginRecord:
    """One installed plugin: its section and name, what it points to, where it comes from, and
    whether it loads (``summary``: the first docstring line, or the load error).
    Reads like a dict too (``record["name"]``) for table printing."""

    section: str
    name: str
    target: str
    origin: str
    status: str
    summary: str

    def __getitem__(self, key: str) -> str:
        return getattr(self, key)

    def as_dict(self) -> dict[str, str]:
        return asdict(self)

    def __repr__(self) -> str:
        return (f"PluginRecord({self.section} {self.name!r} = {self.target} from {self.origin}, "
                f"{self.status})")


def load_each(section: str) -> dict[str, object]:
    """Every plugin of ``section`` by name: its class, or the PluginError it failed to load with
    (contract tests run each installed plugin and fail the broken ones by name)."""
    found: dict[str, object] = {}
    for name in names(section):
        try:
            found[name] = load(section, name)
        except PluginError as exc:
            found[name] = exc
    return found


def describe() -> list[PluginRecord]:
    """Every plugin with its origin and whether it loads (for ``gelkit plugins`` and run.json)."""
    rows = []
    for section in GROUPS:
        eps = entry_points_of(section)
        for name in names(section):
            ep = eps.get(name)
            status, summary = "ok", ""
            try:
                obj = load(section, name)
                doc = (getattr(obj, "__doc__", "") or "").strip().splitlines()
                summary = doc[0] if doc else ""
                missing = missing_extra(getattr(obj, "requires_modules", ()))
                if missing:
                    status, summary = "error", f"{summary} ({missing})"
            except PluginError as exc:
                status, summary = "error", str(exc)
            target = ep.value if ep else _target(_local[section].get(name))
            where = origin(ep) if ep and ep.dist else "registered in-process"
            rows.append(PluginRecord(section, name, target, where, status, summary))
    return rows


def _target(obj) -> str:
    """``module:qualname`` of an in-process plugin (the form of an entry point's value)."""
    module, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    return f"{module}:{qual}" if module and qual else repr(obj)
