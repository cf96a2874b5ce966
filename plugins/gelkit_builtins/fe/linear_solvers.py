"""The shipped linear solvers by the names a case file uses (``[solver] linear``)."""

from __future__ import annotations

from gelkit_builtins.fe.amg import AMGSolver
from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.linsolve import LinearSolver


def make_linear_solver(kind, amg: dict | None = None, maxiter: int = 500, reuse: bool = True,
                       points=None, cells=None, nullspace: str = "translations") -> LinearSolver:
    """The solver a case file names: ``"amg"`` (AMG-CG), ``"direct"`` (SuperLU) or ``"pardiso"``
    (MKL PARDISO, the ``gelkit[pardiso]`` extra: :mod:`gelkit_builtins.fe.pardiso`); a
    :class:`LinearSolver` object is returned as it is. ``points``: mesh node coordinates for
    geometric aggregation and rigid-body modes (without them, algebraic aggregation); ``cells``:
    the mesh's cells (p-multigrid on hex27); ``nullspace``: AMG's near-nullspace, "translations"
    or "rigid" (:class:`AMGSolver`)."""
    if isinstance(kind, LinearSolver):
        return kind
    if kind == "direct":
        return DirectSolver()
    if kind == "pardiso":
        from gelkit_builtins.fe.pardiso import PardisoSolver  # optional: loads MKL

        return PardisoSolver()
    if kind == "amg":
        return AMGSolver(amg, maxiter=maxiter, reuse=reuse, points=points, cells=cells, nullspace=nullspace)
    raise ValueError(f"linear solver must be 'amg', 'direct', 'pardiso' or a LinearSolver object, got {kind!r}")
