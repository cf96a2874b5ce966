"""Base pydantic model for every case-file section (strict: unknown keys are refused)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: one or more volume fractions, each strictly inside (0, 1)
Fractions = Annotated[list[Annotated[float, Field(gt=0, lt=1)]], Field(min_length=1)]

#: a plain output file name (no folders, no leading dot): outputs cannot escape the run folder
FileStem = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")]


class StrictModel(BaseModel):
    """Case-file section. Field docstrings are the documentation users see.

    ``extra="forbid"`` refuses unknown keys; ``strict`` types are not used so that TOML
    integers are accepted where floats are expected.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True,
                              validate_default=True, allow_inf_nan=False)


class Range(StrictModel):
    """An evenly spaced range ``{start, stop, num}`` (both ends included), or log-spaced."""

    start: float
    stop: float
    num: int = Field(ge=1)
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


class FractionRange(Range):
    """A range of volume fractions: every value strictly inside (0, 1)."""

    @model_validator(mode="after")
    def _inside_unit_interval(self):
        if not (0 < min(self.start, self.stop) and max(self.start, self.stop) < 1):
            raise ValueError(f"values must lie in (0, 1) (got start = {self.start}, stop = {self.stop})")
        return self
