"""Run folders: atomic file writes, CSV/JSON/PNG output, progress, and run.json.

Every file is written to a temporary name in its folder and renamed into place, so a run
killed at any moment leaves complete files or none. A run folder is recognised by its
``run.json``; a rerun into the same folder clears it first, so no stale files mix in.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator

from gelkit.errors import CaseError

RUN_FILE = "run.json"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        fd = os.open(tmp, os.O_RDONLY)  # on disk before it takes the real name
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write(path: str | os.PathLike, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically."""
    mode = "wb" if isinstance(data, bytes) else "w"
    with atomic_path(path) as tmp, open(tmp, mode) as fh:
        fh.write(data)
    return Path(path)


def _cell(v) -> str:
    if v is None:  # a missing value is an empty field, as pandas and spreadsheets read it
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_text(columns: dict[str, Any]) -> str:
    """Columns (equal-length sequences or numpy arrays) as CSV text, floats in full precision."""
    import numpy as np

    names = list(columns)
    cols = [np.asarray(columns[n]).ravel().tolist() for n in names]
    lengths = {len(c) for c in cols}
    if len(lengths) > 1:
        raise ValueError(f"CSV columns differ in length: {dict(zip(names, map(len, cols)))}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols):
        w.writerow([_cell(v) for v in row])
    return buf.getvalue()


def prepare_out_dir(out: Path, case_file: str, keep: tuple[str, ...] = ()) -> Path:
    """Make ``out`` an empty run folder. An earlier gelkit run there is cleared (except the
    entries named in ``keep``, e.g. a sweep's finished points); a folder with other content is
    refused, so a user's files are never deleted."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaseError(f"--out: {out} exists and is not a folder; choose another output folder",
                        file=case_file)
    if out.is_dir() and any(out.iterdir()):
        if not (out / RUN_FILE).exists():
            raise CaseError(f"--out: {out} is not empty and holds no gelkit run ({RUN_FILE}); "
                            "refusing to clear it. Choose an empty or new folder", file=case_file)
        for entry in out.iterdir():
            if entry.name in keep:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    parent = out.parent if out.parent != Path("") else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise CaseError(f"--out: cannot write to {probe} (permission denied); choose a writable "
                        "output folder", file=case_file)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CaseError(f"--out: cannot create {out}: {exc.strerror}", file=case_file) from None
    return out


class Progress:
    """A rich progress bar on stderr (or nothing when quiet)."""

    def __init__(self, total: int, description: str, enabled: bool):
        self.total, self.description, self.enabled = total, description, enabled
        self._bar = self._task = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress,
                                       TextColumn, TimeElapsedColumn)
            from rich.console import Console

            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                     MofNCompleteColumn(), TimeElapsedColumn(),
                                     console=Console(stderr=True), transient=False)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.description, total=self.total)
        return self

    def advance(self, n: int = 1, description: str | None = None):
        if self._bar is not None:
            self._bar.update(self._task, advance=n,
                             **({"description": description} if description else {}))

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)


class RunContext:
    """What a scene writes through: files inside one run folder, progress, and run.json.

    ``out`` None gives a context that records but writes nothing (library use, tests).
    """

    def __init__(self, out: Path | None, *, case: dict | None = None, case_file: str | None = None,
                 quiet: bool = True, status_callback=None):
        self.out = Path(out) if out is not None else None
        self.status_callback = status_callback
        self.case, self.case_file, self.quiet = case or {}, case_file, quiet
        self.records: dict[str, Any] = {}
        self.files: list[str] = []
        self.t0 = time.perf_counter()

    # -- files -------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        """Path of ``name`` inside the run folder; names that escape it are refused."""
        if self.out is None:
            raise RuntimeError("this run has no output folder")
        p = (self.out / name).resolve()
        root = self.out.resolve()
        if root != p and root not in p.parents:
            raise CaseError(f"output name {name!r} escapes the output folder", file=self.case_file)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def _written(self, name: str) -> Path:
        self.files.append(name)
        return self.path(name)

    def write_text(self, name: str, text: str) -> Path | None:
        if self.out is None:
            return None
        return atomic_write(self._written(name), text)

    def write_csv(self, name: str, columns: dict[str, Any]) -> Path | None:
        return self.write_text(name, csv_text(columns))

    def write_json(self, name: str, obj: Any) -> Path | None:
        return self.write_text(name, json.dumps(obj, indent=2, default=json_default) + "\n")

    def save_figure(self, fig, name: str, dpi: int = 150) -> Path | None:
        """Save a matplotlib figure as PNG atomically and close it."""
        import matplotlib.pyplot as plt

        try:
            if self.out is None:
                return None
            target = self._written(name)
            with atomic_path(target) as tmp:
                fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
            return target
        finally:
            plt.close(fig)

    # -- progress and records ----------------------------------------------------------
    def progress(self, total: int, description: str) -> Progress:
        return Progress(total, description, enabled=not self.quiet)

    def log(self, msg: str) -> None:
        if not self.quiet:
            print(msg, file=sys.stderr)

    def status(self, **info: Any) -> None:
        """Where a long computation is (e.g. step=3, chi=0.57); shown by sweep progress bars."""
        if self.status_callback is not None:
            self.status_callback(info)

    def record(self, key: str, value: Any) -> None:
        self.records[key] = value

    def start(self, plugins: list[dict] | None = None) -> None:
        """Write run.json with status "running": marks the folder as a gelkit run from the
        start, so a run killed midway is recognised (and replaced) by the next run."""
        self.finish({}, status="running", plugins=plugins)

    def finish(self, summary: dict, status: str = "ok", error: str | None = None,
               plugins: list[dict] | None = None) -> dict:
        """Write run.json: resolved case, versions, plugins, timings, key numbers."""
        info = {
            "status": status,
            "error": error,
            "case_file": self.case_file,
            "case": self.case,
            "summary": summary,
            "records": self.records,
            "files": sorted(set(self.files)),
            "plugins": plugins or [],
            "versions": versions(),
            "wall_time_s": time.perf_counter() - self.t0,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if self.out is not None:
            atomic_write(self.out / RUN_FILE, json.dumps(info, indent=2, default=json_default) + "\n")
        return info


def versions() -> dict[str, str]:
    """Versions of gelkit, Python and the numerical stack that is already imported."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("gelkit", "numpy", "scipy", "pyamg", "vtk", "matplotlib", "pydantic"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def json_default(obj):
    """JSON for numpy arrays and scalars, paths; anything else as its text."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
