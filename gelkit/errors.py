"""Exceptions shared by the core and plugins.

Only the CLI maps these to exit codes: `CaseError` (bad input) -> 2, `Interrupted` -> 128 +
signal number, anything else -> 1.
"""

from __future__ import annotations


class GelkitError(Exception):
    """Base class of gelkit's own errors."""


class CaseError(GelkitError):
    """Bad input. Carries every problem found, one line each: ``file: field: message``."""

    def __init__(self, problems: list[str] | str, file: str | None = None):
        if isinstance(problems, str):
            problems = [problems]
        self.file = file
        prefix = f"{file}: " if file else ""
        self.problems = [p if p.startswith(prefix) else prefix + p for p in problems]
        super().__init__("\n".join(self.problems))


class PluginError(GelkitError):
    """A plugin could not be found, loaded or behaved wrongly (wrong shapes, NaN)."""


class ConvergenceError(GelkitError):
    """A solver failed. Says where (step, stimulus) and keeps the histories.

    Attributes
    ----------
    step : index of the load step that failed
    stimulus : value of the stimulus (chi or T) the solver was trying to reach
    reached : last converged stimulus value
    history : dict of per-step/iteration diagnostics (residuals, Krylov counts, ...)
    """

    def __init__(self, message: str, *, step: int | None = None, stimulus: float | None = None,
                 reached: float | None = None, history: dict | None = None, locate: bool = True):
        """``locate=False`` when ``message`` already says where (step, stimulus reached)."""
        self.step, self.stimulus, self.reached = step, stimulus, reached
        self.history = history or {}
        if not locate:
            super().__init__(message)
            return
        where = []
        if step is not None:
            where.append(f"step {step}")
        if stimulus is not None:
            where.append(f"target stimulus {stimulus:.10g}")
        if reached is not None:
            where.append(f"last converged {reached:.10g}")
        super().__init__(message + (f" ({', '.join(where)})" if where else ""))


class OutputError(GelkitError):
    """A result file could not be written (disk full, read-only or vanished folder); names the
    file and the system's reason."""


class ComputationError(GelkitError):
    """A run finished without a usable result (for example every point of a map is missing);
    the message gives the reasons."""


class Interrupted(GelkitError):
    """SIGTERM or SIGINT stopped a run. ``signum`` is the signal: the CLI exits with
    128 + signum, the shell's convention (130 Ctrl-C, 143 SIGTERM)."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class Stop(BaseException):
    """Unwinds a run after SIGTERM or SIGINT. A BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` in a scene swallows it; the runner turns it into :class:`Interrupted`."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
