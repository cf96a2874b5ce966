"""Run folders: who owns which file, atomic writes, CSV/JSON/PNG output, progress, run.json.

Every file is written to a temporary name in its folder and renamed into place, so a run
killed at any moment leaves complete files or none.

gelkit clears only what it can prove it wrote. A run folder holds a manifest, ``.gelkit-run``
(JSON lines: a header with the marker ``"gelkit-run": 1`` and the run's id, then one line per
entry, compacted into the header when the run ends; see :class:`Manifest`) listing every file
the run wrote there with its size and hash, recorded before the file takes its final name, and
the folders that hold them. A rerun into the folder removes exactly the listed files whose content is
unchanged, that run's own temporary files (``.NAME.gelkit-<run id>.*.part``) and the folders they
leave empty. The manifest is on disk before the run's first temporary file is made, so a run
killed at any moment leaves none that no manifest names (at most the manifest's own first
temporary, recognised by its content). Anything else (a ``run.json`` another tool wrote, a file added or edited since)
makes the run refuse, with a list of what is there; then nothing is deleted. Empty folders
gelkit did not make are kept as they are. Point folders of a sweep are runs of their own, with
their own manifests, inside the sweep's ``points/``.

run.json is strict JSON: a non-finite number (NaN, Infinity) is written as null and its field
is named under ``nonfinite``; ``files`` names only files that exist.

Syncs to disk: a run's files are flushed to the disk once each, when the run commits, not every
time they are rewritten (a CSV or PVD that grows by a row per load step). Until then a finished
file lives in the page cache, which a crash or kill of the process does not lose (only a power
loss does), and every rename is atomic either way. run.json is flushed before every rename (it is
always strict JSON on disk); the commit (:meth:`Manifest.commit`, at the run's final run.json)
flushes every file the run renamed since its last commit, the manifest's journal and the run's
folders, and only then writes the final run.json, so a run.json that says the run finished
never names a file that is not on the disk. After a power loss in mid-run, run.json says
"running" and a file the run wrote meanwhile may be shorter than the manifest says: a rerun then
lists it as changed and refuses, deleting nothing. A file written outside a run folder is
flushed before its rename. The number of syncs of a run is thus a few per file it writes,
whatever its number of steps.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import math
import os
import platform
import re
import socket
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Iterator

from gelkit.errors import CaseError, OutputError, PluginError

RUN_FILE = "run.json"
MANIFEST = ".gelkit-run"
_MANIFEST_TEMP = re.compile(r"\.\.gelkit-run\.gelkit-([0-9a-f]{12})\.[A-Za-z0-9_]+\.part")
MARKER = "gelkit-run"
LOCK_FILE = ".gelkit-lock"  # gelkit.lock's file; never cleared here, never foreign

_UMASK = os.umask(0o022)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK  # mkstemp makes 0600 files; results are as readable as any file


def file_digest(path: str | os.PathLike) -> str:
    """Content hash of a file (BLAKE2b, 128 bits, hex)."""
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Manifest:
    """The files and folders one run wrote into its folder (``.gelkit-run``).

    The file is a journal, one JSON object a line: a header (marker, run id, and the files and
    folders known when it was written), then one line per file registered or folders made, each
    appended and flushed to disk before the file it names takes its final name, so registering
    a file costs the same however many the run has written. :meth:`close` (the end of a run)
    compacts it into the header alone, by an atomic rewrite. A run killed while appending
    leaves a torn last line without its newline: that file never took its final name (its
    temporary file is the run's own), so the line is ignored. A complete line that is not a
    manifest entry makes the whole manifest untrusted (:meth:`load` returns None), and the next
    run then refuses the folder rather than guess.
    """

    def __init__(self, root: Path, run_id: str | None = None, files: dict | None = None,
                 dirs: list | None = None, started: str | None = None):
        self.root = Path(root)
        self.run_id = run_id or uuid.uuid4().hex[:12]
        self.files: dict[str, dict] = files or {}
        self.dirs: set[str] = set(dirs or ())
        self.started = started or time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self._lock = threading.Lock()
        self._fd: int | None = None  # the journal, open for appending once the first entry comes
        self._size: int | None = 0  # its length after the last complete entry (None: unknown)
        self._unsynced: set[Path] = set()  # files renamed into place, not yet flushed to disk
        self._journal_unsynced = False  # journal lines appended since its last flush
        self._renamed_into: set[Path] = set()  # folders with renames not yet flushed to disk

    def __repr__(self) -> str:
        return (f"Manifest({str(self.root)!r}, run {self.run_id}, {len(self.files)} files, "
                f"{len(self.dirs)} folders)")

    @classmethod
    def load(cls, root: Path) -> "Manifest | None":
        """The manifest of ``root`` (its journal replayed), or None if there is none or it is
        not gelkit's."""
        path = Path(root) / MANIFEST
        if path.is_symlink() or not path.is_file():
            return None
        try:
            text = path.read_text()
        except (OSError, ValueError):
            return None
        try:  # compacted (one line), or written by gelkit before the journal (indented)
            head, entries = json.loads(text), []
        except ValueError:
            lines = text.split("\n")
            entries = lines[1:-1]  # lines[-1]: "" after the last newline, or a torn line
            try:
                head = json.loads(lines[0])
            except ValueError:
                return None
        if not (isinstance(head, dict) and head.get(MARKER) == 1 and isinstance(head.get("run_id"), str)
                and isinstance(head.get("files"), dict) and isinstance(head.get("dirs"), list)):
            return None
        manifest = cls(root, head["run_id"], head["files"], head["dirs"], head.get("started"))
        for line in entries:
            if not manifest._replay(line):
                return None
        return manifest

    def _replay(self, line: str) -> bool:
        """Apply one journal line; False if it is not an entry gelkit writes."""
        try:
            e = json.loads(line)
        except ValueError:
            return False
        if not isinstance(e, dict):
            return False
        if isinstance(e.get("file"), str) and isinstance(e.get("size"), int) \
                and isinstance(e.get("hash"), str):
            self.files[e["file"]] = {k: e[k] for k in ("size", "hash", "prev") if k in e}
        elif isinstance(e.get("dirs"), list) and all(isinstance(d, str) for d in e["dirs"]):
            self.dirs |= set(e["dirs"])
        else:
            return False
        return True

    def temp_prefix(self, name: str) -> str:
        return f".{name}.gelkit-{self.run_id}."

    def is_temp(self, name: str) -> bool:
        return name.startswith(".") and name.endswith(".part") and f".gelkit-{self.run_id}." in name

    @staticmethod
    def is_own_temp(path: Path) -> bool:
        """A manifest's own temporary file, left by a run killed while writing its first header
        (before the manifest had its name): empty, or a gelkit header whose run id is the one
        in its name. Nothing else of that run can be in the folder then (:meth:`open`)."""
        m = _MANIFEST_TEMP.fullmatch(path.name)
        if m is None or path.is_symlink() or not path.is_file():
            return False
        try:
            text = path.read_text()
            head = json.loads(text) if text else None
        except (OSError, ValueError):
            return False
        return head is None or (isinstance(head, dict) and head.get(MARKER) == 1
                                and head.get("run_id") == m.group(1))

    def add_dir(self, rel: str) -> None:
        with self._lock:
            self._add_dirs(Path(rel).parts)

    def _add_dirs(self, parts: tuple) -> None:
        """Record the folder ``parts`` and its ancestors not yet listed (the lock is held)."""
        new = {Path(*parts[:k]).as_posix() for k in range(1, len(parts) + 1)} - self.dirs
        if new:
            self.dirs |= new
            self._renamed_into |= {(self.root / d).parent for d in new}  # a folder's new entry
            self._append({"dirs": sorted(new)})

    def register(self, path: Path, content: Path, durable: bool = True) -> None:
        """Record that ``content`` (a complete temporary file) becomes ``path``; called before the
        rename, so every file with a final name is listed (the previous version too, for a run
        killed between the two). ``durable``: the entry is flushed to disk now (with every entry
        before it); else at the next durable entry or :meth:`commit`, and ``path`` is flushed
        there too (module docstring)."""
        rel = (Path(os.path.realpath(path.parent)) / path.name).relative_to(self.root).as_posix()
        entry = {"size": os.path.getsize(content), "hash": file_digest(content)}
        with self._lock:
            old = self.files.get(rel)
            if isinstance(old, dict) and (old.get("size"), old.get("hash")) != (entry["size"], entry["hash"]):
                entry["prev"] = {"size": old.get("size"), "hash": old.get("hash")}
            self.files[rel] = entry
            self._add_dirs(Path(rel).parts[:-1])
            self._append({"file": rel} | entry, sync=durable)
            target = self.root / rel
            self._renamed_into.add(target.parent)
            if durable:
                self._unsynced.discard(target)
            else:
                self._unsynced.add(target)

    def commit(self) -> None:
        """Flush to disk what the run wrote since its last commit: each file renamed into place
        meanwhile (once, however often it was rewritten), the journal, then the folders those
        renames went into. A file removed since is skipped. Raises OutputError if a flush fails."""
        with self._lock:
            try:
                self._flush_files()
                if self._fd is not None and self._journal_unsynced:
                    _datasync(self._fd)
                    self._journal_unsynced = False
                self._flush_dirs()
            except OSError as exc:
                raise OutputError(f"cannot write {self.root}: {exc.strerror or exc}") from None

    def _flush_files(self) -> None:
        pending, self._unsynced = sorted(self._unsynced), set()
        for path in pending:
            try:
                fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
            except FileNotFoundError:
                continue
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def _flush_dirs(self) -> None:
        dirs, self._renamed_into = sorted(self._renamed_into, key=lambda d: (-len(d.parts), d)), set()
        for d in dirs:
            _sync_dir(d)

    def owns(self, rel: str, path: Path) -> str | None:
        """None if the file at ``path`` is one this run wrote, unchanged; else why not."""
        entry = self.files.get(rel)
        if entry is None:
            return "not written by gelkit"
        try:
            size = path.stat().st_size
            versions = [entry] + ([entry["prev"]] if "prev" in entry else [])
            if any(v["size"] == size for v in versions):
                digest = file_digest(path)
                if any(v["size"] == size and v["hash"] == digest for v in versions):
                    return None
        except (OSError, KeyError, TypeError):
            pass
        if rel == RUN_FILE and self._is_short_record(path):
            return None
        return "changed since gelkit wrote it"

    def _is_short_record(self, path: Path) -> bool:
        """The short run.json written in place on a full disk carries this run's id."""
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(data, dict) and data.get("run_id") == self.run_id

    def open(self) -> None:
        """Put the manifest on disk (its header with everything known so far) if it is not yet:
        called before a temporary file of this run is made in the folder, so that a run killed
        at any moment leaves no temporary that no manifest names. An earlier run's manifest
        being amended is compacted then, so a torn line it may end with is gone."""
        with self._lock:
            self._open()

    def _open(self) -> bool:
        """:meth:`open` with the lock held; True if the header was written now."""
        if self._fd is not None:
            return False
        self._write_compacted()
        try:
            self._fd = os.open(self.root / MANIFEST, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
            self._size = os.fstat(self._fd).st_size
        except OSError as exc:
            raise OutputError(f"cannot write {self.root / MANIFEST}: {exc.strerror}") from None
        return True

    def _append(self, entry: dict, sync: bool = False) -> None:
        """Append one line to the journal (the lock is held); ``sync``: flush it to disk now,
        with every line before it (else at the next flush or :meth:`commit`). The first entry of
        a journal not yet on disk goes into its header."""
        if self._open():
            return  # the header holds this entry already
        data = (json.dumps(entry, sort_keys=True) + "\n").encode()
        try:
            if self._size is None:
                raise OSError(0, "an earlier entry could not be written")
            if os.write(self._fd, data) != len(data):  # a full disk: part of the line
                raise OSError(28, os.strerror(28))
            self._journal_unsynced = True
            if sync:
                _datasync(self._fd)
                self._journal_unsynced = False
            self._size += len(data)
        except OSError as exc:
            # cut the line off again, so that no later entry follows a torn one; if that fails
            # too, no further entry is written (the file it would name is not renamed either)
            try:
                if self._size is not None:
                    os.ftruncate(self._fd, self._size)
            except OSError:
                self._size = None
            raise OutputError(f"cannot write {self.root / MANIFEST}: {exc.strerror}") from None

    def _write_compacted(self) -> None:
        data = {MARKER: 1, "run_id": self.run_id, "started": self.started, "pid": os.getpid(),
                "files": self.files, "dirs": sorted(self.dirs)}
        with atomic_path(self.root / MANIFEST, record=False) as tmp:
            tmp.write_text(json.dumps(data, sort_keys=True) + "\n")

    def close(self) -> None:
        """Compact the journal into its header (at the end of a run), after flushing the files
        not yet on disk (:meth:`commit`). If that cannot be written (a full disk), the journal
        stays as it is: it says the same."""
        with self._lock:
            if self._fd is None:
                return
            with contextlib.suppress(OSError):
                self._flush_files()
            os.close(self._fd)
            self._fd = None
            with contextlib.suppress(OutputError, OSError):
                self._write_compacted()
                self._renamed_into.add(self.root)
            with contextlib.suppress(OSError):
                self._flush_dirs()


def _datasync(fd: int) -> None:
    (os.fdatasync if hasattr(os, "fdatasync") else os.fsync)(fd)


def _sync_dir(path: Path) -> None:
    """Flush a folder's entries (the renames into it) to disk; where folders cannot be opened
    (Windows), renames are flushed with the files."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except (FileNotFoundError, PermissionError, IsADirectoryError):
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.EBADF):  # a file system that cannot sync folders
            raise
    finally:
        os.close(fd)


_ACTIVE: dict[Path, Manifest] = {}  # run folder -> the manifest of the run writing there


def _owner_of(path: Path) -> Manifest | None:
    """The manifest of the innermost active run folder holding ``path``."""
    if not _ACTIVE:
        return None
    parent = Path(os.path.realpath(Path(path).parent))
    best = None
    for root, m in list(_ACTIVE.items()):
        if (parent == root or root in parent.parents) and (best is None or len(root.parts) > len(best.root.parts)):
            best = m
    return best


@contextlib.contextmanager
def amending(folder: str | os.PathLike) -> Iterator[Path]:
    """Edit a finished run folder as gelkit: the folder is locked (one writer) and every file
    written through :func:`atomic_path` / :func:`atomic_write` meanwhile is entered in the
    folder's manifest, so a later run still clears it as gelkit's own. Raises CaseError when
    the folder is not a gelkit run folder or another run holds it."""
    from gelkit.lock import FolderLock

    root = Path(os.path.realpath(folder))
    manifest = Manifest.load(root)
    if manifest is None:
        raise CaseError(f"{root} is not a gelkit run folder (no {MANIFEST}); nothing was changed")
    with FolderLock.acquire(root):
        _ACTIVE[root] = manifest
        try:
            yield root
        finally:
            _ACTIVE.pop(root, None)
            manifest.close()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, record: bool = True, durable: bool | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``. Inside a
    run folder the file is entered in the run's manifest before it takes its name (``record``
    False: the manifest itself) and flushed to disk when the run commits; ``durable`` True
    flushes it before the rename (the default outside a run folder, and for the manifest). A
    failing write (disk full, read-only folder) raises OutputError naming ``path``."""
    path = Path(path)
    owner = _owner_of(path)
    prefix = owner.temp_prefix(path.name) if owner is not None else f".{path.name}."
    if durable is None:
        durable = owner is None or not record
    try:
        if owner is not None and record:
            owner.open()  # named on disk before its temporary exists
        fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".part", dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror}") from None
    try:
        yield Path(tmp)
        os.chmod(tmp, _FILE_MODE)
        if durable:
            fd = os.open(tmp, os.O_RDONLY)  # on disk before it takes the real name
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        if owner is not None and record:
            owner.register(path, Path(tmp), durable=durable)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise


def atomic_write(path: str | os.PathLike, data: bytes | str, durable: bool | None = None) -> Path:
    """Write ``data`` to ``path`` atomically (``durable``: see :func:`atomic_path`)."""
    mode = "wb" if isinstance(data, bytes) else "w"
    with atomic_path(path, durable=durable) as tmp, open(tmp, mode) as fh:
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


class ClearPlan:
    """What clearing a run folder would do: the files and folders gelkit provably wrote (to be
    removed), and the entries it did not write (``foreign``: relative path and why)."""

    def __init__(self, root: Path):
        self.root = root
        self.files: list[Path] = []
        self.dirs: list[Path] = []
        self.foreign: list[tuple[str, str]] = []

    def __repr__(self) -> str:
        return (f"ClearPlan({str(self.root)!r}: remove {len(self.files)} files, {len(self.dirs)} "
                f"folders; {len(self.foreign)} entries not gelkit's)")

    def problem(self, case_file: str | None, what: str = "--out") -> CaseError:
        shown = ", ".join(f"{rel} ({why})" for rel, why in self.foreign[:8])
        more = f" and {len(self.foreign) - 8} more" if len(self.foreign) > 8 else ""
        return CaseError(f"{what}: {self.root} holds {len(self.foreign)} entr"
                         f"{'y' if len(self.foreign) == 1 else 'ies'} that gelkit did not write or "
                         f"that changed since: {shown}{more}; refusing to clear it (nothing was "
                         "deleted). Move them elsewhere, or choose another output folder", file=case_file)

    def execute(self) -> None:
        """Remove the planned files, then the folders left empty (deepest first), the
        manifests last."""
        for f in sorted(self.files, key=lambda p: p.name == MANIFEST):
            with contextlib.suppress(FileNotFoundError):
                f.unlink()
        for d in sorted(self.dirs, key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(FileNotFoundError, OSError):
                d.rmdir()


def plan_clear(root: Path, keep: tuple[str, ...] = ()) -> ClearPlan:
    """Plan the clearing of run folder ``root`` by its manifest (top-level entries named in
    ``keep`` are left alone); nothing is touched."""
    plan = ClearPlan(Path(root))
    _plan_into(plan, Path(root), Manifest.load(root), "", keep)
    return plan


def _plan_into(plan: ClearPlan, root: Path, manifest: Manifest | None, prefix: str,
               keep: tuple[str, ...] = (), sub: str = "") -> bool:
    """Plan ``root/sub`` under ``manifest``; True if everything in it is gelkit's."""
    folder = root / sub if sub else root
    clean = True
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as exc:
        plan.foreign.append((prefix + (sub or "."), f"cannot be read: {exc.strerror}"))
        return False
    for e in entries:
        rel = f"{sub}/{e.name}" if sub else e.name
        shown = prefix + rel
        if not sub and e.name in keep:
            continue
        if not sub and e.name == LOCK_FILE:
            if prefix:  # a nested run's lock left by a killed run (a held one refused before)
                plan.files.append(Path(e.path))
            continue
        if e.is_symlink():
            plan.foreign.append((shown, "a symbolic link"))
            clean = False
        elif e.is_dir():
            ok = _plan_dir(plan, root, manifest, prefix, sub, rel, Path(e.path))
            if ok:
                plan.dirs.append(Path(e.path))
            clean &= bool(ok)
        elif not sub and e.name == MANIFEST and manifest is not None:
            plan.files.append(Path(e.path))
        elif manifest is not None and manifest.is_temp(e.name):
            plan.files.append(Path(e.path))
        elif manifest is None and not sub and Manifest.is_own_temp(Path(e.path)):
            plan.files.append(Path(e.path))
        else:
            why = manifest.owns(rel, Path(e.path)) if manifest is not None else (
                "no gelkit manifest (.gelkit-run) lists it")
            if why is None:
                plan.files.append(Path(e.path))
            else:
                plan.foreign.append((shown, why))
                clean = False
    return clean


def _plan_dir(plan, root, manifest, prefix, sub, rel, path: Path) -> bool:
    """Plan a folder inside ``root/sub``; True if it can go (everything in it is gelkit's)."""
    owned = manifest is not None and rel in manifest.dirs
    nested = Manifest.load(path) if owned or sub else None
    if nested is not None:  # a run of its own inside an owned folder (a sweep point)
        from gelkit.lock import describe_holder, held_by

        holder = held_by(path)
        if holder is not None:
            plan.foreign.append((prefix + rel + "/", "in use by a gelkit run in progress, "
                                 + describe_holder(holder)))
            return False
        return _plan_into(plan, path, nested, prefix + rel + "/")
    if owned:
        return _plan_into(plan, root, manifest, prefix, (), rel)
    if any(os.scandir(path)):
        plan.foreign.append((prefix + rel + "/", "a folder gelkit did not make"))
    return False  # an empty folder gelkit did not make is kept as it is


def prepare_out_dir(out: Path, case_file: str | None, keep: tuple[str, ...] = (),
                    what: str = "--out") -> Path:
    """Make ``out`` a run folder ready for a new run: an earlier gelkit run there is cleared by
    its manifest (except the entries named in ``keep``, e.g. a sweep's finished points). A
    folder holding anything gelkit did not write is refused (CaseError, nothing deleted), so a
    user's files are never lost. A symbolic link is followed: the rule holds for its target.
    Returns the resolved folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaseError(f"{what}: {out} exists and is not a folder; choose another output folder",
                        file=case_file)
    out = out.resolve()
    if out.is_dir():
        plan = plan_clear(out, keep)
        if plan.foreign:
            raise plan.problem(case_file, what)
        plan.execute()
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise CaseError(f"{what}: cannot write to {probe} (permission denied); choose a writable "
                        "output folder", file=case_file)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CaseError(f"{what}: cannot create {out}: {exc.strerror}", file=case_file) from None
    return out


def strict_json(obj: Any) -> tuple[Any, list[str]]:
    """``obj`` as plain JSON data: numpy values unwrapped, non-finite numbers replaced by None.
    Returns the data and the dotted paths of the replaced numbers."""
    bad: list[str] = []

    def walk(v, at):
        if isinstance(v, bool) or v is None or isinstance(v, (int, str)):
            return v
        if isinstance(v, float):
            if math.isfinite(v):
                return v
            bad.append(at)
            return None
        if isinstance(v, dict):
            return {str(k): walk(x, f"{at}.{k}" if at else str(k)) for k, x in v.items()}
        if isinstance(v, (list, tuple, set, frozenset)):
            return [walk(x, f"{at}[{i}]") for i, x in enumerate(v)]
        if type(v).__module__ == "numpy":
            return walk(v.tolist() if hasattr(v, "tolist") else v.item(), at)
        return str(v)

    return walk(obj, ""), bad


def json_text(obj: Any) -> str:
    """Strict JSON text of ``obj`` (non-finite numbers as null, listed under ``nonfinite``
    when ``obj`` is a dict)."""
    data, bad = strict_json(obj)
    if bad and isinstance(data, dict):
        data["nonfinite"] = {"fields": bad, "note": "these values were NaN or infinite, which "
                             "JSON cannot hold; they are null"}
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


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

    ``out`` None gives a context that records but writes nothing (library use, tests). With a
    folder, the run's manifest is started at once and every file written there (through this
    context or :func:`atomic_path`) enters it, until :meth:`finish` with a final status.
    """

    def __init__(self, out: Path | None, *, case: dict | None = None, case_file: str | None = None,
                 quiet: bool = True, status_callback=None):
        self.out = Path(out).resolve() if out is not None else None
        self.status_callback = status_callback
        self.case, self.case_file, self.quiet = case or {}, case_file, quiet
        self.records: dict[str, Any] = {}
        self.files: list[str] = []
        self.t0 = time.perf_counter()
        self.started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.manifest: Manifest | None = None
        self.record_error: str | None = None
        if self.out is not None:
            self.manifest = Manifest(self.out)  # saved with the first file, before it lands
            _ACTIVE[self.out] = self.manifest

    def __repr__(self) -> str:
        return f"RunContext({str(self.out) if self.out else None!r}, {len(self.files)} files)"

    # -- files -------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        """Path of ``name`` inside the run folder; names that escape it are refused."""
        if self.out is None:
            raise RuntimeError("this run has no output folder")
        p = (self.out / name).resolve()
        if self.out != p and self.out not in p.parents:
            raise CaseError(f"output name {name!r} escapes the output folder", file=self.case_file)
        if p.parent != self.out:
            self.mkdir(p.parent.relative_to(self.out).as_posix())
        else:
            self.out.mkdir(parents=True, exist_ok=True)
        return p

    def mkdir(self, name: str) -> Path:
        """Make the folder ``name`` inside the run folder (entered in the manifest)."""
        if self.manifest is not None:
            self.manifest.add_dir(name)
        p = self.out / name
        p.mkdir(parents=True, exist_ok=True)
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
        return self.write_text(name, json_text(obj))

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
        """Write run.json with status "running": a run killed midway says so."""
        self.finish({}, status="running", plugins=plugins)

    def existing_files(self) -> list[str]:
        """The files this run wrote that exist now (run.json and the manifest aside)."""
        if self.out is None:
            return sorted(set(self.files))
        names = set(self.files) | (set(self.manifest.files) if self.manifest else set())
        return sorted(n for n in names - {RUN_FILE} if (self.out / n).is_file())

    def finish(self, summary: dict, status: str = "ok", error: str | None = None,
               plugins: list[dict] | None = None) -> dict:
        """Write run.json: resolved case, versions, plugins, timings, key numbers. A final status
        (anything but "running") closes the manifest. If run.json cannot be written (disk full),
        a "running" record is removed and a short one tried; ``record_error`` then says why."""
        info = {
            "status": status,
            "error": error,
            "run_id": self.manifest.run_id if self.manifest else None,
            "case_file": self.case_file,
            "case": self.case,
            "summary": summary,
            "records": self.records,
            "files": self.existing_files(),
            "plugins": plugins or [],
            "versions": versions(),
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": self.started,
            "wall_time_s": time.perf_counter() - self.t0,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z") if status != "running" else None,
        }
        if self.out is not None:
            try:
                if status != "running" and self.manifest is not None:
                    self.manifest.commit()  # what the final record names is on disk first
                atomic_write(self.out / RUN_FILE, json_text(info), durable=True)
            except OutputError as exc:
                self.record_error = str(exc)
                if status == "running":
                    _ACTIVE.pop(self.out, None)
                    if self.manifest is not None:
                        self.manifest.close()
                    raise
                self._short_record(status, error)
            finally:
                if status != "running":
                    _ACTIVE.pop(self.out, None)
                    if self.manifest is not None:
                        self.manifest.close()
        return info

    def _short_record(self, status: str, error: str | None) -> None:
        """Disk full: overwrite the "running" record in place (its blocks are allocated already)
        with a short one that says the run did not complete; if even that fails, remove it."""
        short = json.dumps({"status": status, "error": (error or "")[-1000:], "complete": False,
                            "run_id": self.manifest.run_id if self.manifest else None,
                            "note": f"the full record could not be written: {self.record_error}"})
        path = self.out / RUN_FILE
        try:
            if path.stat().st_size < len(short.encode()):
                raise OSError("no room for the short record")
            with open(path, "r+b") as fh:
                fh.write(short.encode())
                fh.truncate()
                fh.flush()
                os.fsync(fh.fileno())
        except OSError:
            with contextlib.suppress(OSError):
                os.unlink(path)


_NONFINITE = re.compile(r"(?<![A-Za-z])[-+]?(nan|inf|infinity)(?![A-Za-z])", re.IGNORECASE)


def checked_summary(summary, scene: str) -> dict:
    """A scene's summary as run.json takes it: a dict (None counts as empty) whose headline is
    a dict of printable values. A wrong type is the plugin's fault (PluginError); a headline
    value that is not a finite number reads "not computed"."""
    if summary is None:
        summary = {}
    if not isinstance(summary, dict):
        raise PluginError(f"scene {scene!r}: run() returned {type(summary).__name__}, not a dict "
                          "of results; see gelkit/interfaces.py, Scene.run")
    headline = summary.get("headline", {})
    if not isinstance(headline, dict):
        raise PluginError(f"scene {scene!r}: the summary's headline is {type(headline).__name__}, "
                          "not a dict of name -> value")
    clean = {}
    for key, val in headline.items():
        if isinstance(val, float) and not math.isfinite(val) or isinstance(val, str) and _NONFINITE.search(val):
            val = "not computed (non-finite value)"
        clean[str(key)] = val
    return summary | ({"headline": clean} if headline else {})


def versions() -> dict[str, str]:
    """Versions of gelkit, Python and the numerical stack (installed distributions), read from
    their metadata once per process (run.json is written twice a run)."""
    global _VERSIONS
    if _VERSIONS is None:
        from importlib.metadata import PackageNotFoundError, distribution

        from gelkit.registry import metadata_headers

        out = {"python": platform.python_version(), "platform": platform.platform()}
        for dist in ("gelkit", "numpy", "scipy", "pyamg", "vtk", "matplotlib", "pydantic"):
            try:
                out[dist] = metadata_headers(distribution(dist))["Version"]
            except PackageNotFoundError:
                pass
        _VERSIONS = out
    return dict(_VERSIONS)


_VERSIONS: dict[str, str] | None = None


def json_default(obj):
    """JSON for numpy arrays and scalars, paths; anything else as its text."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
