"""Plot labels that name a model and give the stimulus with its unit (shared by the scenes).

A model may set ``label`` (its name in plots, e.g. "PEO (Dormidontova)") and ``stimulus_unit``
("K"); without them the class name and the built-in units (T in K, chi dimensionless) are used.
"""

from __future__ import annotations

#: units of the built-in stimuli
STIMULUS_UNITS = {"T": "K", "chi": ""}
#: how a stimulus is typeset
STIMULUS_SYMBOLS = {"T": "T", "chi": r"$\chi$"}


def model_label(model) -> str:
    """The model's name for plot titles: its ``label``, else its class name."""
    return getattr(model, "label", None) or type(model).__name__


def stimulus_unit(model) -> str:
    """The stimulus's unit: the model's ``stimulus_unit``, else the built-in one ("" for chi)."""
    name = getattr(model, "stimulus", "stimulus")
    return getattr(model, "stimulus_unit", None) or STIMULUS_UNITS.get(name, "")


def stimulus_label(model) -> str:
    """Axis label of the stimulus, with its unit: "T (K)", "chi"."""
    name = getattr(model, "stimulus", "stimulus")
    unit = stimulus_unit(model)
    return STIMULUS_SYMBOLS.get(name, name) + (f" ({unit})" if unit else "")


def stimulus_value(model, s: float) -> str:
    """A stimulus value with its unit for legends: "T = 300 K", "chi = 0.5"."""
    name = getattr(model, "stimulus", "stimulus")
    unit = stimulus_unit(model)
    return f"{STIMULUS_SYMBOLS.get(name, name)} = {s:g}" + (f" {unit}" if unit else "")
