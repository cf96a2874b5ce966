"""Validation messages: one line per problem, with the dotted field, the allowed range and the
value given (``geometry.D: must be larger than d (got D = 8, d = 10)``,
``scene.alpha0: must be a number, not the string '0.7' (write it without quotes); allowed:
0 < alpha0 <= 1``).

Used by the case schema (gelkit.case) and the sweep spec (gelkit.sweep) alike; it imports neither.
"""

from __future__ import annotations

import difflib
import re
import types
import typing

from pydantic import BaseModel, ValidationError

#: pydantic error types that mean "wrong type", and what the field wants instead
EXPECTED = {
    "float_type": "a number", "float_parsing": "a number",
    "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
    "bool_type": "true or false", "bool_parsing": "true or false",
    "string_type": "a string (in quotes)",
    "list_type": "a list [...]", "tuple_type": "a list [...]",
    "dict_type": "a table {...}", "model_type": "a table {...}", "model_attributes_type": "a table {...}",
}


def close_match(word: str, options) -> str:
    m = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


def describe_value(v) -> str:
    """A value as the case file wrote it, for 'not ...' in a type error."""
    if isinstance(v, bool):
        return f"the boolean {'true' if v else 'false'}"
    if isinstance(v, str):
        hint = ""
        try:
            float(v)
            hint = " (write the number without quotes)"
        except ValueError:
            if v.lower() in ("true", "false", "yes", "no", "on", "off"):
                hint = " (write true or false without quotes)"
        return f"the string {v!r}{hint}"
    if isinstance(v, float):
        return f"the number {v!r}" + (f" (write {int(v)})" if v.is_integer() else "")
    if isinstance(v, dict):
        return "a table {...}"
    if isinstance(v, list):
        return "a list [...]"
    return repr(v)


def format_validation_error(exc: ValidationError, model: type[BaseModel], prefix: str) -> list[str]:
    """One line per pydantic error: dotted location, message, allowed range, the value given.

    Union alternatives are folded into one line per field: pydantic reports each member of
    ``int | float`` or ``list | Range`` apart; the user sees what the field accepts."""
    entries = []  # (cleaned loc, kind, message, field info, input)
    for err in exc.errors():
        loc, info, parent, reached = _walk(model, list(err["loc"]))
        entries.append((tuple(loc), err["type"], err["msg"].removeprefix("Value error, "), info,
                        parent if err["type"] != "value_error" else reached, err.get("input")))
    # a field typed ``Literal[...] | InstanceOf[X]`` (a name, or an object from Python) reports, for
    # a case file's bad name, also that X cannot be checked from JSON: say only what a file can give
    entries = [e for e in entries if e[1] != "needs_python_object"
               or not any(o[0] == e[0] and o[1] != "needs_python_object" for o in entries)]
    lines, typed = [], {}
    for loc, kind, msg, info, parent, given in entries:
        if kind in EXPECTED:
            if any(len(o[0]) > len(loc) and o[0][:len(loc)] == loc for o in entries):
                continue  # the user meant the alternative that has deeper problems (a table)
            typed.setdefault(loc, [[], info, given])[0].append(EXPECTED[kind])
            continue
        lines.append(_line(prefix, loc, kind, msg, info, parent, given))
    for loc, (wants, info, given) in typed.items():
        wants = list(dict.fromkeys(wants))
        if "a number" in wants and "an integer" in wants:
            wants.remove("an integer")
        msg = f"must be {' or '.join(wants)}, not {describe_value(given)}"
        rng = _range_text(info, loc)
        lines.append(f"{_where(prefix, loc)}: {msg}" + (f"; allowed: {rng}" if rng else ""))
    return list(dict.fromkeys(lines))


def _where(prefix: str, loc) -> str:
    return ".".join([prefix, *map(str, loc)]) if loc else prefix


def _line(prefix, loc, kind, msg, info, parent, given) -> str:
    where = _where(prefix, loc)
    if kind == "value_error":  # ``parent`` is the model whose validator raised
        head, _, rest = msg.partition(" ")
        if rest and head in (getattr(parent, "model_fields", None) or {}):
            return f"{where}.{head}: {rest}"  # "D must be larger than d" -> geometry.D: ...
        return f"{where}: {msg}"
    if kind == "extra_forbidden":
        keys = sorted(getattr(parent, "model_fields", {}) or [])
        msg = (f"unknown key{close_match(str(loc[-1]), keys)}; allowed keys: {', '.join(keys)}" if keys
               else "unknown key; this section takes no parameters besides kind")
        return f"{where}: {msg}"
    if kind == "missing":
        return f"{where}: required, but missing"
    if kind == "literal_error" and isinstance(given, str):  # a misspelt name: offer the nearest
        names = re.findall(r"'([^']*)'", msg)
        return f"{where}: must be one of {', '.join(map(repr, names))}{close_match(given, names)} (got {given!r})"
    rng = _range_text(info, loc)
    if rng and kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        msg = f"must satisfy {rng}"
    elif rng and rng not in msg:
        msg = f"{msg}; allowed: {rng}"
    return f"{where}: {msg} (got {given!r})"


def _unwrap(ann):
    """Strip Annotated; return (annotation, metadata list)."""
    meta = []
    while typing.get_origin(ann) is typing.Annotated:
        ann, *extra = typing.get_args(ann)
        meta.extend(extra)
    return ann, meta


def _is_model(ann) -> bool:
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def _members(ann):
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(ann) if a is not type(None)]
    return None


def _walk(model, loc):
    """Follow a pydantic error location through the model's annotations.

    Returns the location without pydantic's union tags (``start.int`` -> ``start``), the
    field info (or element metadata) of the last part, the model the last part was looked up
    in, and the annotation reached (a model for an error raised by a model validator)."""
    ann, clean, info, parent = model, [], None, model
    for part in loc:
        ann, tagged = _through_unions(ann, str(part))
        if tagged:
            continue
        clean.append(part)
        origin = typing.get_origin(ann)
        if _is_model(ann):
            parent, info = ann, ann.model_fields.get(part)
            ann = info.annotation if info is not None else typing.Any
        elif origin in (list, tuple, set, frozenset):
            args = [a for a in typing.get_args(ann) if a is not Ellipsis]
            ann = args[0] if len(args) == 1 or origin is not tuple else typing.Any
            info, parent = _unwrap(ann)[1] or None, None
        elif origin is dict:
            args = typing.get_args(ann)
            ann, info, parent = (args[1] if len(args) == 2 else typing.Any), None, None
        else:
            ann, info, parent = typing.Any, None, None
    return clean, info, parent, _through_unions(ann, "")[0]


def _through_unions(ann, tag: str):
    """(annotation, whether ``tag`` was a union tag): Optional is unwrapped without a tag; a
    union of several members is tagged by pydantic with the member's name (``int``,
    ``list[any]``, ``function-after[..., Range]``)."""
    while True:
        ann, _meta = _unwrap(ann)
        members = _members(ann)
        if members is None:
            return ann, False
        if len(members) == 1:
            ann = members[0]
            continue
        if not tag:
            return ann, False
        for m in members:
            name = getattr(typing.get_origin(m) or m, "__name__", str(m))
            if tag == name or tag.startswith(name + "[") or (_is_model(m) and name in tag):
                return m, True
        return members[0], True


def _range_text(info, loc) -> str:
    """The numeric bounds declared on a field (or a list's elements), as text ('0 < phi_i < 1')."""
    if info is None or not loc:
        return ""
    meta = info if isinstance(info, list) else getattr(info, "metadata", [])
    name = str(loc[-1]) if not str(loc[-1]).isdigit() else (str(loc[-2]) if len(loc) > 1 else "value")
    lo = hi = ""
    for m in meta:
        for attr, sym in (("gt", "<"), ("ge", "<=")):
            if getattr(m, attr, None) is not None:
                lo = f"{getattr(m, attr)} {sym} "
        for attr, sym in (("lt", "<"), ("le", "<=")):
            if getattr(m, attr, None) is not None:
                hi = f" {sym} {getattr(m, attr)}"
    return f"{lo}{name}{hi}" if (lo or hi) else ""
