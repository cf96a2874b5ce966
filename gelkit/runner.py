"""Run a validated case: prepare the folder, build the scene, run it, write run.json."""

from __future__ import annotations

import traceback
from pathlib import Path

from gelkit import registry
from gelkit.case import load_case
from gelkit.errors import GelkitError
from gelkit.output import RunContext, prepare_out_dir


def run_case(case_file: str | Path, out: str | Path | None = None, quiet: bool = True) -> dict:
    """Validate ``case_file`` (CaseError before anything is written), then run it.

    Returns the run.json content plus ``out``. A failing scene still writes run.json with
    status "failed" and the error, keeping whatever files it finished.
    """
    case_file = Path(case_file)
    case = load_case(case_file)
    out = Path(out) if out is not None else Path("runs") / case_file.stem
    prepare_out_dir(out, str(case_file))
    run = RunContext(out, case=case.resolved(), case_file=str(case_file), quiet=quiet)
    used = _plugins_used(case)
    try:
        scene = case.build()
        summary = scene.run(run) or {}
    except GelkitError as exc:
        run.finish({}, status="failed", error=str(exc), plugins=used)
        raise
    except Exception as exc:
        run.finish({}, status="failed", error="".join(traceback.format_exception(exc)), plugins=used)
        raise
    info = run.finish(summary, plugins=used)
    info["out"] = str(out)
    return info


def _plugins_used(case) -> list[dict]:
    rows = []
    for sec, (name, cls, _p) in case.sections.items():
        ep = registry.entry_points_of(sec).get(name)
        rows.append({"section": sec, "name": name, "class": f"{cls.__module__}.{cls.__qualname__}",
                     "origin": f"{ep.dist.name} {ep.dist.version}" if ep and ep.dist else "in-process"})
    return rows
