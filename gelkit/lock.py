"""One writer per output folder: an exclusive lock on ``FOLDER/.gelkit-lock``.

The lock is an ``flock`` on a small JSON file naming its holder (pid, host, start time, command).
The kernel releases an ``flock`` when its process ends, however it ends, so a lock file whose
lock can be taken again was left by a run that is gone (killed, or its machine rebooted): it is
taken over and the old holder is reported. A second run into a folder that is held is refused at
once. The holder removes the file when it is done; the file is opened close-on-exec, so worker
processes never inherit the lock.

A run folder inside another run's folder (a sweep's ``points/<name>/``) belongs to that run
while it runs: :meth:`FolderLock.acquire` refuses a folder with a held lock in any folder above
it, naming the holder, so a ``gelkit run --out`` into a point folder of a running sweep is
refused. A sweep's worker locks each point folder while it runs the point (``inside`` names the
sweep's folder, whose lock its parent holds), so a sweep does not write into a point folder
another run is using either.

``flock`` is local to one machine on some network file systems (older NFS): two machines writing
into one shared folder are not kept apart there.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

from gelkit.errors import CaseError

LOCK_FILE = ".gelkit-lock"
MARKER = "gelkit-lock"


def describe_holder(info: dict | None) -> str:
    """'pid 123 on host h, started 2026-01-01T12:00:00+0000' (or what is known of it)."""
    if not info:
        return "a gelkit run that is starting up"
    return (f"pid {info.get('pid', '?')} on host {info.get('host', '?')}, "
            f"started {info.get('started', '?')}")


class FolderLock:
    """The lock of one output folder, held by this process until :meth:`release`.

    ``took_over`` is the record of a stale holder whose lock was taken over (None if the lock
    was free)."""

    def __init__(self, folder: Path, fd: int, info: dict, took_over: dict | None):
        self.folder, self._fd, self.info, self.took_over = folder, fd, info, took_over

    def __repr__(self) -> str:
        state = "held" if self._fd is not None else "released"
        return f"FolderLock({str(self.folder)!r}, {state}, {describe_holder(self.info)})"

    @classmethod
    def acquire(cls, folder: Path, case_file: str | None = None,
                inside: Path | None = None, what: str = "--out") -> "FolderLock":
        """Lock ``folder`` (created if missing). Raises CaseError naming the holder when another
        run holds it or a folder above it (except ``inside`` and the folders above that: the
        sweep whose point this is), or naming the system's reason when the folder cannot be
        written. ``what`` names the folder in messages."""
        folder = Path(folder)
        path = folder / LOCK_FILE
        _refuse_if_inside_a_run(folder, case_file, inside, what)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CaseError(f"{what}: cannot create {folder}: {exc.strerror}; choose a writable "
                            "output folder", file=case_file) from None
        for _attempt in range(20):
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise CaseError(f"{what}: cannot write to {folder} ({exc.strerror}); choose a "
                                "writable output folder", file=case_file) from None
            try:
                _flock_briefly(fd)
            except BlockingIOError:
                holder = _read(fd)
                os.close(fd)
                raise CaseError(f"{what}: {folder} is in use by another gelkit run "
                                f"({describe_holder(holder)}); wait for it to finish or choose "
                                "another output folder", file=case_file) from None
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:  # the holder removed the file as we opened it
                same = False
            if not same:
                os.close(fd)
                continue
            old = _read(fd)
            if old is None and os.fstat(fd).st_size:
                os.close(fd)
                raise CaseError(f"{what}: {path} exists and was not written by gelkit; nothing "
                                "was changed. Move it away or choose another output folder",
                                file=case_file)
            info = {MARKER: 1, "pid": os.getpid(), "host": socket.gethostname(),
                    "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv}
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
                os.fsync(fd)
            except OSError as exc:
                os.close(fd)
                raise CaseError(f"{what}: cannot write to {folder} ({exc.strerror}); choose a "
                                "writable output folder", file=case_file) from None
            return cls(folder, fd, info, old if old and old.get("pid") != os.getpid() else None)
        raise CaseError(f"{what}: {folder}: the lock file {LOCK_FILE} keeps changing; another "
                        "gelkit run is starting there", file=case_file)

    def note(self) -> str | None:
        """One line about a stale lock that was taken over, or None."""
        if self.took_over is None:
            return None
        return (f"{self.folder}: took over the lock of an earlier gelkit run that is no longer "
                f"running ({describe_holder(self.took_over)})")

    def release(self) -> None:
        """Remove the lock file and release the lock; may be called again."""
        if self._fd is None:
            return
        try:
            os.unlink(self.folder / LOCK_FILE)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
        return False


def _flock_briefly(fd: int, tries: int = 5) -> None:
    """Take the exclusive lock, trying again for a few milliseconds: :func:`held_by` takes a
    shared lock for an instant when it looks. Raises BlockingIOError when the lock is held."""
    import fcntl

    for k in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if k == tries - 1:
                raise
            time.sleep(0.005 * (k + 1))


def held_by(folder: Path) -> dict | None:
    """The holder record of ``folder``'s lock if a running gelkit run holds it, else None
    (no lock file, or one left by a run that is gone). Looks without taking the lock over."""
    import fcntl

    try:
        fd = os.open(Path(folder) / LOCK_FILE, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read(fd) or {}
        except OSError:
            return None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _refuse_if_inside_a_run(folder: Path, case_file: str | None, inside: Path | None,
                            what: str) -> None:
    """CaseError if a folder above ``folder`` (below ``inside``) is held by a running run."""
    folder = Path(os.path.realpath(folder))
    stop = Path(os.path.realpath(inside)) if inside is not None else None
    for above in folder.parents:
        if stop is not None and (above == stop or above in stop.parents):
            break
        holder = held_by(above)
        if holder is not None:
            raise CaseError(f"{what}: {folder} is inside {above}, the output folder of a gelkit "
                            f"run in progress ({describe_holder(holder)}); wait for it to finish "
                            "or choose an output folder outside it", file=case_file)


def _read(fd: int) -> dict | None:
    """The holder record in the lock file, None if empty or not gelkit's."""
    try:
        data = os.pread(fd, 65536, 0)
        info = json.loads(data) if data.strip() else None
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and info.get(MARKER) == 1 else None
