"""One writer per output folder: an exclusive lock on ``FOLDER/.gelkit-lock``.

The lock is an ``flock`` on a small JSON file naming its holder (pid, host, start time, command).
The kernel releases an ``flock`` when its process ends, however it ends, so a lock file whose
lock can be taken again was left by a run that is gone (killed, or its machine rebooted): it is
taken over and the old holder is reported. A second run into a folder that is held is refused at
once. The holder removes the file when it is done; the file is opened close-on-exec, so worker
processes never inherit the lock.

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
    def acquire(cls, folder: Path, case_file: str | None = None) -> "FolderLock":
        """Lock ``folder`` (created if missing). Raises CaseError naming the holder when another
        run holds it, or naming the system's reason when the folder cannot be written."""
        import fcntl

        folder = Path(folder)
        path = folder / LOCK_FILE
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CaseError(f"--out: cannot create {folder}: {exc.strerror}; choose a writable "
                            "output folder", file=case_file) from None
        for _attempt in range(20):
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise CaseError(f"--out: cannot write to {folder} ({exc.strerror}); choose a "
                                "writable output folder", file=case_file) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd)
                os.close(fd)
                raise CaseError(f"--out: {folder} is in use by another gelkit run "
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
                raise CaseError(f"--out: {path} exists and was not written by gelkit; nothing "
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
                raise CaseError(f"--out: cannot write to {folder} ({exc.strerror}); choose a "
                                "writable output folder", file=case_file) from None
            return cls(folder, fd, info, old if old and old.get("pid") != os.getpid() else None)
        raise CaseError(f"--out: {folder}: the lock file {LOCK_FILE} keeps changing; another "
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


def _read(fd: int) -> dict | None:
    """The holder record in the lock file, None if empty or not gelkit's."""
    try:
        data = os.pread(fd, 65536, 0)
        info = json.loads(data) if data.strip() else None
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and info.get(MARKER) == 1 else None
