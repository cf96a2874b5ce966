"""Where sweep points run: local worker processes, this process, or a Dask cluster.

SIGTERM or Ctrl-C (SIGINT) while a sweep runs ends its worker processes (:class:`StopOnSignal`).
Worker processes ignore SIGINT: Ctrl-C reaches the whole process group, and the parent decides;
they end with the parent however it ends, and a worker that dies mid-point costs only that point
(:mod:`gelkit.sweep.pool`).

Worker processes get ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` =
cores // workers (1 at the default of one worker per core), so the workers' BLAS threads do not
oversubscribe the cores. They are set in this process's environment while the pool exists (a
spawned worker has them from its first instruction, before numpy is imported) and removed
afterwards. If the environment already sets any of the three, none is set: the user's choice wins.
"""

from __future__ import annotations

import os
import signal
import threading
from concurrent.futures import Future
from pathlib import Path

from gelkit.errors import CaseError, Interrupted, Stop
from gelkit.sizes import usable_cores
from gelkit.sweep.pool import PointPool
from gelkit.sweep.spec import SweepSpec
from gelkit.sweep.store import run_point

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class SweepInterrupted(Interrupted):
    """SIGTERM or SIGINT stopped a sweep; its finished points are kept and a rerun resumes.
    ``signum`` is the signal (the CLI exits with 128 + signum, the shell's convention)."""


def worker_thread_env(workers: int) -> dict[str, str]:
    """BLAS/OpenMP thread variables for ``workers`` worker processes: cores // workers threads
    each (at least 1), so together they use at most the cores. Nothing when the environment
    already sets any of them (then the user decides, oversubscription included)."""
    if any(os.environ.get(v) for v in THREAD_VARS):
        return {}
    return dict.fromkeys(THREAD_VARS, str(max(1, usable_cores() // workers)))


def check_scheduler(spec: SweepSpec, file: str) -> None:
    """Before any folder is touched: a TCP connection to ``spec.scheduler`` (a Dask sweep with a
    scheduler address) within ``spec.timeout`` s, else CaseError at ``sweep.scheduler``. The
    Client connection inside :class:`Executor` keeps its own time-out for what this cannot see."""
    if spec.executor != "dask" or not spec.scheduler:
        return
    import socket
    from urllib.parse import urlsplit

    where = urlsplit(spec.scheduler if "://" in spec.scheduler else f"tcp://{spec.scheduler}")
    try:
        with socket.create_connection((where.hostname, where.port or 8786), timeout=spec.timeout):
            pass
    except OSError as exc:
        raise unreachable_scheduler(spec, exc, file) from None


def unreachable_scheduler(spec: SweepSpec, exc: BaseException, file: str | None = None) -> CaseError:
    """The refusal of a Dask scheduler that did not answer within ``spec.timeout``."""
    return CaseError(f"sweep.scheduler: no Dask scheduler answered at {spec.scheduler} within "
                     f"{spec.timeout:g} s (sweep.timeout) ({type(exc).__name__}: {exc}); start it, "
                     "fix the address, or leave scheduler out to run on a local cluster", file=file)


class Executor:
    """Submits run_point calls to local processes (:class:`gelkit.sweep.pool.PointPool`), this
    process, or Dask."""

    def __init__(self, spec: SweepSpec):
        self.kind, self.client, self.pool = spec.executor, None, None
        self.workers, self.thread_env, self.stopped = spec.workers or usable_cores(), {}, 0
        if self.kind == "processes":
            # workers are spawned lazily (on submit) and inherit the environment when they start
            self.thread_env = worker_thread_env(self.workers)
            os.environ.update(self.thread_env)
            self.pool = PointPool(self.workers, retries=1)
        elif self.kind == "dask":
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError:
                raise CaseError("sweep.executor: 'dask' needs dask.distributed; install the extra: "
                                "pip install -e \".[dask]\"") from None
            if spec.scheduler:
                try:
                    self.client = Client(spec.scheduler, timeout=spec.timeout)
                except (OSError, TimeoutError) as exc:
                    raise unreachable_scheduler(spec, exc) from None
            else:
                self.client = Client(LocalCluster(n_workers=self.workers,
                                                  threads_per_worker=1, processes=True))

    def __repr__(self) -> str:
        return f"Executor({self.kind!r}, workers={self.workers}, pool={self.pool!r})"

    @property
    def lost(self) -> list[dict]:
        """Workers that died mid-point: point, cause, whether it was retried."""
        return list(self.pool.lost) if self.pool is not None else []

    def submit(self, raw: dict, file: str, folder: Path) -> Future:
        if self.stopped:
            raise Stop(self.stopped)
        if self.kind == "processes":
            return self.pool.submit(run_point, raw, file, str(folder), status=True,
                                    label=Path(folder).name)
        if self.kind == "dask":
            return self.client.submit(run_point, raw, file, str(folder), pure=False)
        fut: Future = Future()
        try:
            fut.set_result(run_point(raw, file, str(folder)))
        except Stop:
            raise
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            fut.set_exception(exc)
        return fut

    def poll_status(self) -> list:
        return self.pool.statuses() if self.pool is not None else []

    def stop(self, signum: int) -> None:
        """No more points; end the worker processes now. Safe in a signal handler."""
        self.stopped = signum
        if self.pool is not None:
            self.pool.stop()

    def close(self):
        """Shut everything down (pool, Dask); may be called again."""
        pool, client = self.pool, self.client
        self.pool = self.client = None
        try:
            if pool is not None:
                pool.close()
            if client is not None:
                cluster = client.cluster if hasattr(client, "cluster") else None
                client.close()
                if cluster is not None:
                    cluster.close()
        finally:
            for var in self.thread_env:
                os.environ.pop(var, None)
            self.thread_env = {}


class StopOnSignal:
    """While a sweep runs (in the main thread), SIGTERM and SIGINT stop its executor (set as
    ``.executor`` once made) and raise Stop. On exit the executor is closed and the previous
    handlers come back; a signal during closing only stops the workers and is raised after."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.executor: Executor | None = None
        self.signum, self.closing, self.old = 0, False, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, _frame):
        if self.executor is not None:
            self.executor.stop(signum)
        if not self.signum:
            self.signum = signum
            if not self.closing:
                raise Stop(signum)

    def __exit__(self, exc_type, *_):
        self.closing = True
        try:
            if self.executor is not None:
                self.executor.close()
        finally:
            for s, handler in self.old.items():
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        if exc_type is None and self.signum:
            raise Stop(self.signum)
        return False


