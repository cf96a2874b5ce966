"""Exceptions shared by the core and plugins.

Only the CLI maps these to exit codes: `CaseError` (bad input) -> 2, anything else -> 1.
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
