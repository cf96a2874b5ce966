"""The size of a job, estimated before any work, against the memory this machine has.

A scene (or, for a cell, its geometry and solver) says how big its job is without building
anything (:func:`gelkit.case.estimate`); a job whose estimate exceeds :func:`memory_limit`
is refused as bad input, with the estimate and what to change.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

#: environment variable that caps the memory gelkit may plan for (bytes, or 512M, 8G, ...)
MEMORY_ENV = "GELKIT_MEMORY_LIMIT"


@dataclass(frozen=True)
class Estimate:
    """The size of a job: bytes of memory at its peak, what it counts, and what to change."""

    bytes: float
    what: str
    """e.g. '3 x 1000 x 1000 grid points'"""
    change: str
    """what to change to make it smaller, e.g. 'lower phi_i.num or eps_par.num'"""
    field: str = "scene"
    """the dotted field the refusal is reported at"""
    unknowns: int | None = None
    """unknowns of a solve, where there is one"""

    def __repr__(self) -> str:
        return f"Estimate({self.what}: {format_bytes(self.bytes)} at {self.field})"


def format_bytes(n: float) -> str:
    for unit, size in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def parse_bytes(text: str) -> float:
    """'8G', '512M', '1.5e9' -> bytes."""
    text = text.strip().upper().removesuffix("B")
    scale = {"K": 1e3, "M": 1e6, "G": 1e9, "T": 1e12}.get(text[-1:], 1.0)
    return float(text[:-1] if scale != 1.0 else text) * scale


def memory_limit() -> tuple[float, str]:
    """(bytes, where from): the memory a job may plan for. GELKIT_MEMORY_LIMIT if set, else the
    smaller of MemAvailable (/proc/meminfo; os.sysconf where there is none) and a cgroup limit."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        try:
            return parse_bytes(env), MEMORY_ENV
        except ValueError:
            pass
    found: list[tuple[float, str]] = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append((float(line.split()[1]) * 1024, "MemAvailable in /proc/meminfo"))
    except OSError:
        pass
    if not found:
        try:
            found.append((os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free physical memory"))
        except (ValueError, OSError, AttributeError):
            return float("inf"), "unknown"
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as fh:
                value = fh.read().strip()
            if value.isdigit() and int(value) < 2**60:
                found.append((float(value), f"the cgroup limit {path}"))
        except OSError:
            continue
    return min(found)


def usable_cores() -> int:
    """CPUs this process may run on (its affinity mask, e.g. under taskset or a batch scheduler's
    cgroup), falling back to the machine's count where the platform has no affinity call."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def grid(points: int, bytes_per_point: float, what: str, change: str, field: str = "scene") -> Estimate:
    """The estimate of a job that evaluates ``points`` grid points of ``bytes_per_point`` each."""
    return Estimate(points * bytes_per_point, f"{what} = {points:,} points", change, field)


def check(est: Estimate | None) -> str | None:
    """The problem line for an estimate that does not fit, else None."""
    if est is None:
        return None
    limit, source = memory_limit()
    if est.bytes <= limit:
        return None
    return (f"{est.field}: the job needs about {format_bytes(est.bytes)} of memory ({est.what}), more "
            f"than the {format_bytes(limit)} this machine has ({source}); {est.change}")
