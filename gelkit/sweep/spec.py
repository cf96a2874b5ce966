"""The ``[sweep]`` section: its schema, the expansion into points, and their validation.

A sweep names dotted case fields (``"geometry.D_over_d"``) and their values (lists or ranges),
combined as a product or zipped. Every point is validated as a case of its own before anything
runs; a problem shared by many points is reported once.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

from gelkit.case import estimate, validate_case, validate_params
from gelkit.errors import CaseError
from gelkit.messages import format_validation_error
from gelkit.schema import Range, StrictModel
from gelkit.sizes import Estimate, check as check_memory, grid, usable_cores

#: bytes a sweep holds per point while it validates and runs (the point, its case, its job;
#: tracemalloc: 6.7 kB per point of a 400-point cell sweep)
BYTES_PER_POINT = 10_000

class Refine(StrictModel):
    """Bounded scalar search for the extremum of one output over one swept field."""

    over: str
    """the swept field to search along, e.g. "geometry.D_over_d" """
    maximize: str | None = None
    """output to maximise (a key of the scene's summary, e.g. "A")"""
    minimize: str | None = None
    """output to minimise"""
    xtol: float = Field(1e-2, gt=0)
    """absolute tolerance on the field value: the search has converged when the best point's
    evaluated neighbours on both sides lie within xtol of it (gelkit.sweep.search)"""
    max_evals: int = Field(12, ge=1, le=200)
    """evaluations per group at most"""

    @property
    def label(self) -> str:
        """"max A" or "min alpha_perp": the ``extremum`` column of refined.csv."""
        return f"max {self.maximize}" if self.maximize else f"min {self.minimize}"


class SweepSpec(StrictModel):
    """The ``[sweep]`` section."""

    parameters: dict[str, list[Any] | Range]
    """dotted case field -> list of values or {start, stop, num[, log]}"""
    mode: Literal["product", "zip"] = "product"
    """product: every combination; zip: the i-th value of every field together"""
    executor: Literal["processes", "serial", "dask"] = "processes"
    """where points run: local worker processes, this process, or a Dask cluster"""
    workers: int | None = Field(None, ge=1, le=1024)
    """local worker processes (default: the cores this process may use); each gets cores // workers
    BLAS/OpenMP threads unless OMP_NUM_THREADS, OPENBLAS_NUM_THREADS or MKL_NUM_THREADS is set"""
    scheduler: str | None = Field(None, pattern=r"^(tcp|tls|ucx|inproc|ws|wss)://\S+$")
    """Dask scheduler address (tcp://host:port); none starts a LocalCluster"""
    timeout: float = Field(10.0, gt=0, le=600)
    """seconds to wait for the Dask scheduler before giving up"""
    refine: list[Refine] = []
    """bounded searches: one table [sweep.refine] or several [[sweep.refine]]"""

    @field_validator("refine", mode="before")
    @classmethod
    def _one_or_several(cls, v):
        return [v] if isinstance(v, dict) else v

    @field_validator("parameters")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise ValueError("parameters needs at least one field, e.g. \"geometry.D_over_d\" = [2, 3]")
        for key, vals in v.items():
            if key.count(".") < 1 or key.split(".")[0] not in ("scene", "model", "geometry", "solver"):
                raise ValueError(f"{key!r} must be a dotted field of a section: scene.*, model.*, "
                                 "geometry.* or solver.*")
            if isinstance(vals, list) and not vals:
                raise ValueError(f"{key!r} has an empty list of values")
        return v


def count_points(spec: SweepSpec) -> int:
    """How many points the sweep has, without expanding it (zip: the shortest list)."""
    sizes = [v.num if isinstance(v, Range) else len(v) for v in spec.parameters.values()]
    return min(sizes) if spec.mode == "zip" else math.prod(sizes)


def expand(spec: SweepSpec) -> list[dict[str, Any]]:
    """The points of a sweep as ``{dotted field: value}`` dicts, in order."""
    keys = list(spec.parameters)
    values = [v.tolist() if isinstance(v, Range) else list(v) for v in spec.parameters.values()]
    if spec.mode == "zip":
        lengths = {len(v) for v in values}
        if len(lengths) > 1:
            raise CaseError("sweep.mode: zip needs equally long value lists (got "
                            + ", ".join(f"{k}: {len(v)}" for k, v in zip(keys, values)) + ")")
        combos = zip(*values)
    else:
        combos = itertools.product(*values)
    return [dict(zip(keys, c)) for c in combos]


def apply(data: dict, point: dict[str, Any]) -> dict:
    """A copy of the raw case dict with the point's dotted fields set (the sweep removed)."""
    out = copy.deepcopy({k: v for k, v in data.items() if k != "sweep"})
    for key, value in point.items():
        node = out
        *path, last = key.split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def point_hash(resolved: dict) -> str:
    """Hash of a point's inputs: its resolved plugin sections (not the title or file name)."""
    inputs = {k: v for k, v in resolved.items() if k not in ("title", "description")}
    return hashlib.sha1(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()[:10]


def parse_spec(data: dict, file: str) -> SweepSpec:
    raw = data["sweep"]
    if not isinstance(raw, dict):
        raise CaseError(f"sweep: must be a table [sweep] (got {raw!r})", file=file)
    try:
        spec = validate_params(SweepSpec, raw)
    except ValidationError as exc:
        raise CaseError(format_validation_error(exc, SweepSpec, "sweep"), file=file) from None
    problem = check_memory(grid(count_points(spec), BYTES_PER_POINT, "sweep points",
                                "sweep fewer values (a range's num, or shorter lists)",
                                field="sweep.parameters"))
    if problem:
        raise CaseError(problem, file=file)
    for r in spec.refine:
        if r.over not in spec.parameters:
            raise CaseError(f"sweep.refine.over: {r.over!r} is not a swept field; swept: "
                            + ", ".join(spec.parameters), file=file)
        if (r.maximize is None) == (r.minimize is None):
            raise CaseError("sweep.refine: give exactly one of maximize or minimize", file=file)
    return spec


def validate_points(data: dict, file: str, points: list[dict]) -> list[tuple[dict, Any]]:
    """Validate every point's case before anything runs; all problems at once."""

    cases, seen = [], {}  # problem text -> the points that have it, in order
    for i, point in enumerate(points):
        try:
            cases.append((point, validate_case(apply(data, point), file)))
        except CaseError as exc:
            for p in exc.problems:
                seen.setdefault(p.removeprefix(file + ": "), []).append(i)
    if seen:
        raise CaseError([f"{p} [{_which_points(at, points)}]" for p, at in seen.items()], file=file)
    spec = parse_spec(data, file)
    problems = _check_refine_targets(spec, cases[0][1]) + _check_concurrent_size(spec, cases)
    if problems:
        raise CaseError(problems, file=file)
    return cases


def _check_refine_targets(spec: SweepSpec, case) -> list[str]:
    """A refine target must be an output the scene declares (``outputs``; a scene that
    declares none is not checked)."""
    name, scene_cls, _ = case.sections["scene"]
    outputs = getattr(scene_cls, "outputs", None)
    if outputs is None:
        return []
    problems = []
    for r in spec.refine:
        key, target = ("maximize", r.maximize) if r.maximize else ("minimize", r.minimize)
        if target not in outputs:
            problems.append(f"sweep.refine.{key}: {target!r} is not an output of scene {name!r}; "
                            + (f"its outputs: {', '.join(outputs)}" if outputs else
                               "it has no scalar outputs to refine"))
    return problems


def _check_concurrent_size(spec: SweepSpec, cases) -> list[str]:
    """Local workers run points side by side: the largest point times the workers must fit."""
    if spec.executor == "dask" and spec.scheduler:
        return []  # a remote cluster's memory is not this machine's
    side_by_side = 1 if spec.executor == "serial" else min(spec.workers or usable_cores(), len(cases))
    worst = None
    for _point, case in cases:
        est = estimate(case.sections)
        if est is not None and (worst is None or est.bytes > worst.bytes):
            worst = est
    if worst is None or side_by_side == 1:
        return []
    total = Estimate(worst.bytes * side_by_side, f"{side_by_side} points side by side, each "
                     f"up to {worst.what}", f"lower sweep.workers, or {worst.change}", "sweep.workers")
    problem = check_memory(total)
    return [problem] if problem else []


def _which_points(at: list[int], points: list[dict]) -> str:
    """'sweep point 3: x = 1.0' for one point; one line for a problem that many points share."""
    if len(at) == 1:
        return f"sweep point {at[0]}: " + ", ".join(f"{k} = {v!r}" for k, v in points[at[0]].items())
    if len(at) == len(points):
        return f"every sweep point ({len(at)})"
    shown = ", ".join(map(str, at[:6])) + (f", ... ({len(at)} of {len(points)})" if len(at) > 6 else "")
    return f"sweep points {shown}"


