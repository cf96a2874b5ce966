"""Plot labels that name a model and give the stimulus with its unit (shared by the scenes and
the FE output).

A model may set ``label`` (its name in plots, e.g. "PEO (Dormidontova)"), ``stimulus_unit``
("K") and ``stimulus_label`` ("T (K)", a :class:`gelkit.interfaces.MixingModelBase` trait);
without them the class name, the built-in units (T in K, chi dimensionless) and the
stimulus's name are used.
"""

from __future__ import annotations

from gelkit.interfaces import mixing_trait

#: units of the built-in stimuli
STIMULUS_UNITS = {"T": "K", "chi": ""}
#: how a stimulus is typeset in legends
STIMULUS_SYMBOLS = {"T": "T", "chi": r"$\chi$"}


def model_label(model) -> str:
    """The model's name for plot titles: its ``label``, else its class name."""
    return getattr(model, "label", None) or type(model).__name__


def stimulus_unit(model) -> str:
    """The stimulus's unit: the model's ``stimulus_unit``, else the built-in one ("" for chi)."""
    name = getattr(model, "stimulus", "stimulus")
    return getattr(model, "stimulus_unit", None) or STIMULUS_UNITS.get(name, "")


def stimulus_label(model) -> str:
    """Axis label of the stimulus with its unit: the model's ``stimulus_label`` trait ("T (K)")."""
    return mixing_trait(model, "stimulus_label")


def stimulus_value(model, s: float) -> str:
    """A stimulus value with its unit for legends: "T = 300 K", "chi = 0.5"."""
    name = getattr(model, "stimulus", "stimulus")
    unit = stimulus_unit(model)
    return f"{STIMULUS_SYMBOLS.get(name, name)} = {s:g}" + (f" {unit}" if unit else "")
