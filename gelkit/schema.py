"""Base pydantic model for every case-file section: strict types, unknown keys refused.

Strict means a number is a number: ``alpha0 = "0.7"`` (a string) and ``alpha0 = true`` (a
boolean) are refused where a float is expected, ``num = 4.0`` where an integer is expected and
``plot = "yes"`` where a boolean is; an integer where a float is expected is fine (TOML writes
``D_over_d = 2``).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

#: one or more volume fractions, each strictly inside (0, 1)
Fractions = Annotated[list[Annotated[float, Field(gt=0, lt=1)]], Field(min_length=1)]

#: files and folders gelkit writes into a run folder for itself (the run record, a sweep's
#: point folders and tables): an output named by a case may not take one of these names
RESERVED_NAMES = frozenset({"run.json", "points", "sweep.csv", "refined.csv", "sweep.png"})
#: what a plugin appends to an output base name (NAME.csv, NAME.pvd, the folder NAME/)
OUTPUT_SUFFIXES = ("", ".csv", ".pvd")


def _not_reserved(name: str) -> str:
    # compared without case: on a case-insensitive file system RUN.JSON is run.json
    taken = sorted(name + sfx for sfx in OUTPUT_SUFFIXES if (name + sfx).lower() in RESERVED_NAMES)
    if taken:
        raise ValueError(f"{name!r} would write {', '.join(taken)}, a name gelkit keeps for its own "
                         f"records ({', '.join(sorted(RESERVED_NAMES))}); choose another name")
    return name


#: a plain output file name (no folders, no leading dot): outputs cannot escape the run folder,
#: and cannot overwrite gelkit's own records (RESERVED_NAMES)
FileStem = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$"),
                     AfterValidator(_not_reserved)]


class StrictModel(BaseModel):
    """Case-file section. Field docstrings are the documentation users see.

    ``extra="forbid"`` refuses unknown keys; ``strict=True`` refuses a string or a boolean where
    a number is expected (and a float where an integer is); an integer is still a float.
    Non-finite numbers (nan, inf) are refused.

    The field docstrings stay in the source: pydantic's ``use_attribute_docstrings`` (copying
    them into ``FieldInfo.description``) is off, because on Python < 3.13 it finds each class's
    source by walking frames and ``inspect.getmodule`` over every loaded module, which made
    building the models a large part of gelkit's own import time; nothing in gelkit reads the
    descriptions.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False, strict=True)


class Range(StrictModel):
    """An evenly spaced range ``{start, stop, num}`` (both ends included), or log-spaced.

    ``start`` and ``stop`` keep the type they are written with: a range of integers
    (``{start = 0, stop = 3, num = 4}``) can sweep an integer field."""

    start: int | float
    stop: int | float
    num: int = Field(ge=1)
    """number of values (the size of the job is checked before anything runs)"""
    log: bool = False
    """space points evenly in log10 (start and stop must be > 0)"""

    @model_validator(mode="after")
    def _positive_if_log(self):
        if self.log and (self.start <= 0 or self.stop <= 0):
            raise ValueError(f"a log range needs start > 0 and stop > 0 (got {self.start}, {self.stop})")
        return self

    def values(self):
        import numpy as np

        if self.log:
            return np.logspace(np.log10(self.start), np.log10(self.stop), self.num)
        return np.linspace(self.start, self.stop, self.num)

    def tolist(self) -> list:
        """The values as Python numbers: integers when start and stop are integers and every
        value is whole (a sweep over ``geometry.level``), floats otherwise."""
        vals = self.values().tolist()
        if (isinstance(self.start, int) and isinstance(self.stop, int)
                and all(float(v).is_integer() for v in vals)):
            return [int(round(v)) for v in vals]
        return vals


class FractionRange(Range):
    """A range of volume fractions: every value strictly inside (0, 1)."""

    @model_validator(mode="after")
    def _inside_unit_interval(self):
        if not (0 < min(self.start, self.stop) and max(self.start, self.stop) < 1):
            raise ValueError(f"values must lie in (0, 1) (got start = {self.start}, stop = {self.stop})")
        return self
