"""Coarse variants of the shipped FE study cases: the shipped TOML with fewer points and the
lowest mesh level, run serially in this process (no worker start-up)."""

import copy
import tomllib
from pathlib import Path


from gelkit.output import RunContext

CASES = Path(__file__).resolve().parents[2] / "cases"


def shipped(name: str) -> dict:
    return tomllib.loads((CASES / name).read_text())


def coarse(name: str, parameters: dict, level: int = 0, refine: bool = False,
           error_estimate: str = "none", **sections) -> dict:
    """The shipped case ``name`` with ``parameters`` as its sweep, ``level`` (instead of the
    shipped ``refine``: level 0 of a refine-2 case is the companion mesh of its estimate), serial
    executor; ``error_estimate`` "none" by default (the snapshots; tests/fe/test_error_estimate.py,
    test_fig5_coarse and test_capped_cases_carry_their_estimate check the estimates)."""
    data = copy.deepcopy(shipped(name))
    data["geometry"].pop("refine", None)
    data["geometry"]["level"] = level
    data["scene"]["error_estimate"] = error_estimate
    for sec, upd in sections.items():
        data[sec].update(upd)
    data["sweep"]["parameters"] = parameters
    data["sweep"]["executor"] = "serial"
    data["sweep"].pop("workers", None)
    if not refine:
        data["sweep"].pop("refine", None)
    return data


def run_coarse(data: dict, name: str, out: Path) -> dict:
    from gelkit import sweep

    out.mkdir(parents=True, exist_ok=True)
    run = RunContext(out, case={}, case_file=str(CASES / name), quiet=True)
    return sweep.run_sweep(data, str(CASES / name), out, run)


def by(rows, key):
    return sorted((r for r in rows if r["status"] == "ok"), key=lambda r: r[key])
