"""Local worker processes for sweep points: one point at a time per worker, and a worker that
dies costs only the point it was running.

Each worker is a spawned process with a pipe to the parent; a dispatcher thread in the parent
hands out points, collects results and status messages, and watches every worker's sentinel. A
worker that dies mid-point (the out-of-memory killer's SIGKILL, a crash in native code) is
replaced; its point runs once more, and if it dies again the point fails with the cause
(:class:`WorkerLost`). The other workers go on undisturbed.

Workers end with their parent, whatever ends it: on Linux the kernel sends them SIGKILL when the
parent goes (``PR_SET_PDEATHSIG``), and everywhere a thread in each worker checks every half
second that its parent is still the one that started it. They ignore SIGINT: Ctrl-C reaches the
whole process group, and the parent decides (:meth:`PointPool.stop` ends them at once).
"""

from __future__ import annotations

import collections
import ctypes
import itertools
import os
import signal
import sys
import threading
import time
from concurrent.futures import Future

from gelkit.errors import GelkitError, Stop

PR_SET_PDEATHSIG = 1  # linux/prctl.h


class WorkerLost(GelkitError):
    """The worker process running a point died, on every attempt; the message gives the cause."""


def watch_parent(parent_pid: int, interval: float = 0.5, pdeathsig: bool = True) -> None:
    """End this process when ``parent_pid`` stops being its parent: the kernel's parent-death
    signal on Linux (``pdeathsig``), and a daemon thread polling ``os.getppid()`` everywhere."""
    if pdeathsig and sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the watch was set
        os._exit(1)

    def poll():
        while True:
            time.sleep(interval)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=poll, name="gelkit-parent-watch", daemon=True).start()


class _StatusPipe:
    """What a point's ``status_queue`` is in a worker: ``put`` sends a message to the parent."""

    def __init__(self, conn, task_id: int):
        self.conn, self.task_id = conn, task_id

    def put(self, item) -> None:
        self.conn.send(("status", self.task_id, item))


def _worker(conn, parent_pid: int) -> None:
    """A worker's main loop: run tasks until told to stop (None) or the pipe closes. SIGINT
    arrives blocked (the dispatcher thread that starts workers blocks it, and the mask survives
    exec), so a Ctrl-C during start-up does not reach a half-started worker; it is ignored from
    here on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    watch_parent(parent_pid)
    from gelkit.startup import defer_unused_numpy_modules

    defer_unused_numpy_modules()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        task_id, fn, args, status = task
        try:
            msg = ("done", task_id, fn(*args, _StatusPipe(conn, task_id)) if status else fn(*args))
        except BaseException as exc:  # noqa: BLE001 - SystemExit from a plugin too
            msg = ("error", task_id, exc)
        try:
            conn.send(msg)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            conn.send(("error", task_id, RuntimeError(f"{type(exc).__name__}: {exc} (the point's "
                                                      f"result could not be sent back)")))


def _block_sigint_for_children() -> None:
    """Block SIGINT in the calling (dispatcher) thread so that a worker inherits the mask across
    exec and a Ctrl-C during its start-up stays pending until :func:`_worker` ignores it.

    multiprocessing starts its resource tracker on the first spawn and *unblocks* SIGINT in the
    calling thread afterwards, before it spawns the worker itself; so the tracker is started
    here first, and the mask is set after it."""
    if not hasattr(signal, "pthread_sigmask"):
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


class _Task:
    __slots__ = ("id", "fn", "args", "status", "future", "label", "attempts")

    def __init__(self, task_id, fn, args, status, label):
        self.id, self.fn, self.args, self.status, self.label = task_id, fn, args, status, label
        self.future, self.attempts = Future(), 0


def describe_exit(exitcode: int | None) -> str:
    """'killed by SIGKILL (as the out-of-memory killer does)' or 'exited with code 3'."""
    if exitcode is None:
        return "vanished"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"killed by {name}" + (" (as the out-of-memory killer does)"
                                      if -exitcode == signal.SIGKILL else "")
    return f"exited with code {exitcode}"


class PointPool:
    """``workers`` spawned worker processes, started as points arrive; ``retries`` further
    attempts for a point whose worker died. ``lost`` lists every worker that died mid-point
    (point label, cause, whether the point was retried)."""

    def __init__(self, workers: int, retries: int = 1):
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.workers, self.retries = workers, retries
        self.lost: list[dict] = []
        self._ids = itertools.count()
        self._lock = threading.Lock()
        self._queue: collections.deque[_Task] = collections.deque()
        self._procs: dict = {}  # Process -> [conn, task or None]
        self._status: collections.deque = collections.deque()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stopping = self._closing = False
        self._thread = threading.Thread(target=self._run, name="gelkit-point-pool", daemon=True)
        self._thread.start()

    def __repr__(self) -> str:
        return (f"PointPool({self.workers} workers, {len(self._procs)} running, "
                f"{len(self._queue)} queued, {len(self.lost)} lost)")

    # -- the parent's side -------------------------------------------------------------
    def submit(self, fn, *args, status: bool = False, label: str = "") -> Future:
        """Run ``fn(*args)`` (``fn(*args, status_queue)`` with ``status``) in a worker."""
        task = _Task(next(self._ids), fn, args, status, label)
        with self._lock:
            if self._stopping or self._closing:
                raise RuntimeError("the point pool is shut down")
            self._queue.append(task)
        self._wake()
        return task.future

    def statuses(self) -> list:
        out = []
        while self._status:
            out.append(self._status.popleft())
        return out

    def stop(self) -> None:
        """End every worker now and fail what is left. Safe in a signal handler: takes no
        lock, only sends signals and writes a byte to a pipe."""
        self._stopping = True
        for proc in self._snapshot():
            try:
                proc.terminate()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._wake()

    def _snapshot(self) -> list:
        """The worker processes now, without the lock (the dispatcher may be changing them)."""
        for _ in range(100):
            try:
                return list(self._procs)
            except RuntimeError:  # changed size during the copy
                continue
        return []

    def close(self, timeout: float = 5.0) -> None:
        """Stop the workers (idle ones are asked, busy ones ended) and the dispatcher; waits
        ``timeout`` seconds at most, then kills what is left."""
        self._closing = True
        with self._lock:
            busy = any(task is not None for _c, task in self._procs.values()) or self._queue
        if busy:
            self.stop()
        self._wake()
        self._thread.join(timeout)
        for proc in self._snapshot():
            proc.kill()
            proc.join(1.0)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:  # the pipe is full (it will wake anyway) or closed
            pass

    # -- the dispatcher thread ---------------------------------------------------------
    def _run(self) -> None:
        """The dispatcher; should it fail, every point still waiting fails with its error
        (nobody waits forever) and the workers are ended."""
        try:
            self._loop()
        except BaseException as exc:  # noqa: BLE001 - a bug here must not hang the sweep
            err = RuntimeError(f"the sweep's point dispatcher failed: {type(exc).__name__}: {exc}")
            self._stopping = True
            with self._lock:
                tasks = list(self._queue) + [t for _c, t in self._procs.values() if t is not None]
                self._queue.clear()
            for task in tasks:
                if not task.future.done():
                    task.future.set_exception(err)
            for proc in self._snapshot():
                proc.kill()

    def _loop(self) -> None:
        from multiprocessing.connection import wait

        while True:
            with self._lock:
                if self._stopping:
                    while self._queue:
                        self._queue.popleft().future.set_exception(Stop(signal.SIGTERM))
                busy = sum(t is not None for _c, t in self._procs.values())
                if self._closing and not self._queue and not busy:
                    break
                self._assign()
            conns = {c: p for p, (c, _t) in self._procs.items()}
            sentinels = {p.sentinel: p for p in self._procs}
            ready = wait([self._wake_r, *conns, *sentinels], timeout=1.0)
            if self._wake_r in ready:
                os.read(self._wake_r, 4096)
            for r in ready:
                if r in conns:
                    self._receive(conns[r])
            for r in ready:
                if r in sentinels and sentinels[r] in self._procs:
                    self._died(sentinels[r])
        for proc, (conn, _t) in list(self._procs.items()):
            try:
                conn.send(None)
            except OSError:
                pass
            proc.join(2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
            conn.close()
        self._procs.clear()

    def _assign(self) -> None:
        """Give queued tasks to idle workers, starting workers as needed (lock held)."""
        idle = [p for p, (_c, t) in self._procs.items() if t is None]
        while self._queue and (idle or len(self._procs) < self.workers):
            proc = idle.pop() if idle else self._start()
            task = self._queue.popleft()
            if not task.future.running() and not task.future.set_running_or_notify_cancel():
                continue  # cancelled while it waited
            conn = self._procs[proc][0]
            try:
                conn.send((task.id, task.fn, task.args, task.status))
            except (BrokenPipeError, ConnectionResetError, EOFError):
                self._queue.appendleft(task)  # the worker is gone: not this point's fault
                self._procs[proc][1] = None
                continue
            except Exception as exc:  # noqa: BLE001 - the task cannot be pickled
                task.future.set_exception(exc)
                continue
            self._procs[proc][1] = task

    def _start(self):
        parent_end, child_end = self.ctx.Pipe(duplex=True)
        proc = self.ctx.Process(target=_worker, args=(child_end, os.getpid()), daemon=True,
                                name="gelkit-sweep-worker")
        _block_sigint_for_children()
        proc.start()
        child_end.close()
        self._procs[proc] = [parent_end, None]
        return proc

    def _receive(self, proc) -> None:
        conn, task = self._procs[proc]
        try:
            while conn.poll():
                kind, task_id, payload = conn.recv()
                if kind == "status":
                    self._status.append(payload)
                    continue
                with self._lock:
                    self._procs[proc][1] = None
                if task is None or task.id != task_id:
                    continue
                if kind == "done":
                    task.future.set_result(payload)
                else:
                    task.future.set_exception(payload)
                task = None
        except (EOFError, OSError):
            pass  # the worker died: its sentinel says so

    def _died(self, proc) -> None:
        self._receive(proc)  # a result sent just before it died still counts
        proc.join(1.0)
        with self._lock:
            conn, task = self._procs.pop(proc)
            conn.close()
            if task is None:
                return
            if self._stopping:
                task.future.set_exception(Stop(signal.SIGTERM))
                return
            task.attempts += 1
            cause = f"the worker process running it was {describe_exit(proc.exitcode)}"
            retry = task.attempts <= self.retries
            self.lost.append({"point": task.label, "cause": cause, "retried": retry})
            if retry:
                self._queue.appendleft(task)
            else:
                task.future.set_exception(WorkerLost(
                    f"{cause}, on each of {task.attempts} attempts; the point is not run again "
                    "in this sweep (a rerun tries it once more)"))
