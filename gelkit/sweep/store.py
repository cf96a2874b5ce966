"""The point store: one folder per point, ``points/<index>-<hash>/`` (grid) or
``points/refine-<hash>/`` (refine searches), each with its own run.json and ``result.json``.

A point folder is a run folder of its own, with its own manifest: a point that runs again
clears only what gelkit wrote there (a folder holding anything else fails the point, nothing
deleted). A point whose folder holds a result with the same input hash is finished and is not
run again; point folders a sweep no longer uses (its inputs changed) are moved to
``points/stale/``, never deleted, and other folders in ``points/`` are left where they are.
"""

from __future__ import annotations

import json
from pathlib import Path

from gelkit.case import validate_case
from gelkit.errors import GelkitError
from gelkit.sweep.spec import point_hash

POINTS = "points"
RESULT = "result.json"
STALE = "stale"
REFINE = "refine-"


def run_point(raw: dict, file: str, folder: str, status_queue=None) -> dict:
    """Run one point's case into ``folder`` (in a worker); returns its result record."""
    from gelkit.output import prepare_out_dir
    from gelkit.lock import FolderLock

    case = validate_case(raw, file)
    what = f"sweep point folder {Path(folder).name}"
    # the point folder is locked while the point runs: a run started into it is refused, and a
    # run already using it fails this point (the sweep's own lock is on the sweep's folder)
    with FolderLock.acquire(Path(folder), file, inside=Path(folder).parent.parent, what=what):
        return _run_point_locked(case, file, prepare_out_dir(Path(folder), file, what=what),
                                 status_queue)


def _run_point_locked(case, file: str, folder: Path, status_queue) -> dict:
    from gelkit.output import RunContext, checked_summary, strict_json

    cb = (lambda info: status_queue.put((folder.name, info))) if status_queue is not None else None
    run = RunContext(folder, case=case.resolved(), case_file=file, quiet=True, status_callback=cb)
    run.start()
    record = {"hash": point_hash(case.resolved()), "status": "ok", "error": None, "summary": {}}
    try:
        record["summary"] = checked_summary(case.build().run(run), case.sections["scene"][0])
    except GelkitError as exc:
        record.update(status="failed", error=str(exc))
    except Exception as exc:  # noqa: BLE001 - a plugin's bug fails this point, not the sweep
        record.update(status="failed", error=f"unexpected error: {type(exc).__name__}: {exc}")
    record = strict_json(record)[0]
    run.write_text(RESULT, json.dumps(record, allow_nan=False) + "\n")
    run.finish(record["summary"], status=record["status"], error=record["error"])
    return record


def finished(folder: Path, h: str) -> dict | None:
    """The stored result of a point if it finished with the same inputs."""
    f = folder / RESULT
    if not f.is_file():
        return None
    try:
        rec = json.loads(f.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return rec if rec.get("hash") == h and rec.get("status") == "ok" else None


def set_aside(pdir: Path, keep: set[str], run, refine: bool) -> None:
    """Move the point folders (grid, or refine-*) this sweep does not use to ``points/stale/``:
    their inputs changed (a new default, an edited case). Results are never deleted; folders
    that are not point folders stay where they are."""
    from gelkit.output import MANIFEST

    unused = [p for p in sorted(pdir.iterdir()) if p.is_dir() and not p.is_symlink()
              and p.name != STALE and p.name not in keep and p.name.startswith(REFINE) == refine
              and ((p / MANIFEST).is_file() or (p / RESULT).is_file())]  # a point folder
    if not unused:
        return
    stale = run.mkdir(f"{pdir.name}/{STALE}")
    moved = [_move_into(p, stale) for p in unused]
    run.log(f"moved {len(moved)} {'refine ' if refine else ''}point folder(s) this sweep no longer "
            f"uses (inputs changed) to {stale}")
    run.record("sweep_stale", {"folder": str(stale),
                               "moved": run.records.get("sweep_stale", {}).get("moved", []) + moved})


def _move_into(folder: Path, target_dir: Path) -> str:
    """Move ``folder`` into ``target_dir`` under its name (``name.1``, ``name.2``, ... if taken)."""
    target, k = target_dir / folder.name, 0
    while target.exists():
        k += 1
        target = target_dir / f"{folder.name}.{k}"
    folder.rename(target)
    return target.name


