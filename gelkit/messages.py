"""Validation messages: one line per pydantic error, with the dotted field, the allowed range
and the value given (``geometry.D: must be larger than d (got D = 8, d = 10)``).

Used by the case schema (gelkit.case) and the sweep spec (gelkit.sweep) alike; it imports neither.
"""

from __future__ import annotations

import difflib
import typing

from pydantic import BaseModel, ValidationError


def close_match(word: str, options) -> str:
    m = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


def format_validation_error(exc: ValidationError, model: type[BaseModel], prefix: str) -> list[str]:
    """One line per pydantic error: dotted location, message, allowed range, the value given."""
    lines = []
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        where = ".".join([prefix, *loc]) if loc else prefix
        kind, msg = err["type"], err["msg"].removeprefix("Value error, ")
        if kind == "value_error":
            where, msg = _locate_in_message(model, loc, where, msg)
        if kind == "extra_forbidden":
            keys = _field_names(model, loc[:-1])
            msg = (f"unknown key{close_match(loc[-1], keys)}; allowed keys: {', '.join(keys)}" if keys
                   else "unknown key; this section takes no parameters besides kind")
        elif kind == "missing":
            msg = "required, but missing"
        else:
            rng = _field_range(model, loc)
            if rng and rng not in msg:
                msg = f"{msg}; allowed: {rng}"
            if "input" in err and kind != "value_error":
                msg = f"{msg} (got {err['input']!r})"
        lines.append(f"{where}: {msg}")
    return lines


def _locate_in_message(model, loc, where, msg):
    """A model-level check whose message starts with a field name ("D must be larger than
    d ...") is reported at that field: ``geometry.D: must be larger than d ...``."""
    sub = _sub_model(model, loc) if loc else model
    head, _, rest = msg.partition(" ")
    if rest and head in (getattr(sub, "model_fields", None) or {}):
        return f"{where}.{head}", rest
    return where, msg


def _sub_model(model, loc):
    """Follow a location through nested pydantic models (and lists of them: ``refine.0``);
    None if it leaves them."""
    item = None
    for part in loc:
        if item is not None and str(part).isdigit():
            model, item = item, None
            continue
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            return None
        ann = fields[part].annotation
        args = typing.get_args(ann)
        if typing.get_origin(ann) is list and args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            model, item = None, args[0]
        else:
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _field_names(model, loc) -> list[str]:
    sub = _sub_model(model, loc) if loc else model
    return sorted(getattr(sub, "model_fields", {}) or [])


def _field_range(model, loc) -> str:
    """The numeric bounds declared on a field, as text (e.g. '0 < phi_i < 1')."""
    if not loc:
        return ""
    parent = _sub_model(model, loc[:-1])
    fields = getattr(parent, "model_fields", None) or {}
    if loc[-1] not in fields:
        return ""
    lo = hi = ""
    for m in fields[loc[-1]].metadata:
        for attr, sym in (("gt", "<"), ("ge", "<=")):
            if getattr(m, attr, None) is not None:
                lo = f"{getattr(m, attr)} {sym} "
        for attr, sym in (("lt", "<"), ("le", "<=")):
            if getattr(m, attr, None) is not None:
                hi = f" {sym} {getattr(m, attr)}"
    return f"{lo}{loc[-1]}{hi}" if (lo or hi) else ""
