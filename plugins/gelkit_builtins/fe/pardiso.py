"""The PARDISO direct solver (``linear = "pardiso"``, the ``gelkit[pardiso]`` extra): Intel MKL
PARDISO (through the library pypardiso installs) on K_uu, the macroscopic DOFs by the same exact
Schur step as the SuperLU solver (:meth:`Bordered.factor_solve`).

K_uu is symmetric, so PARDISO factorises it as real symmetric indefinite (matrix type -2, its
upper triangle): P K_uu P^T = L D L^T with Bunch-Kaufman 1x1 and 2x2 pivots in D after a METIS
nested-dissection ordering. D's signs are K_uu's inertia (Sylvester's law), which PARDISO reports
(iparm(22), iparm(23)), so the stability check of a converged state reuses this factorisation
like SuperLU's; a tangent Newton left unfactorised (the initial state's, for one) the check has
factorised by PARDISO as well (:meth:`PardisoSolver.inertia_factor`), not by SuperLU. PARDISO replaces a pivot below 1e-8 of the matrix's size by that size (a
"perturbed pivot") and then refines the solution iteratively: such a factorisation is of a
nearby matrix, so its inertia is not offered to the stability check (which then factorises the
tangent itself with SuperLU), and a solve whose residual stays above ``max_residual`` is redone
by :class:`DirectSolver` (SuperLU, partial pivoting where needed).

The tangent's sparsity pattern is the same for every Newton iteration of a run, so the symbolic
analysis (ordering, elimination tree; PARDISO phase 11) is made once and kept while the pattern
stays; each tangent then costs one numeric factorisation (phase 22). bench/bench_direct.py
measures both against SuperLU on the shipped cells' tangents.

Threads: MKL_NUM_THREADS where set (a sweep sets it per worker), else one. On the 2-core machine
gelkit was measured on, two threads took more CPU time and no less wall time than one
(bench/bench_direct.py), and ``linear = "auto"``'s choice is measured single-threaded.
"""

from __future__ import annotations

import ctypes
import functools
import os
import time

import numpy as np
import scipy.sparse as sp

from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.linsolve import Bordered, LinearSolver, reduce_blocks

#: how to get PARDISO
INSTALL = "pip install 'gelkit[pardiso]' (from a checkout of gelkit: pip install -e '.[pardiso]')"
#: PARDISO's error codes (its manual)
ERRORS = {-1: "input inconsistent", -2: "not enough memory", -3: "reordering problem",
          -4: "zero pivot, numerical factorization or iterative refinement problem",
          -5: "unclassified (internal) error", -6: "reordering failed", -7: "diagonal matrix is singular",
          -8: "32-bit integer overflow problem", -9: "not enough memory for OOC",
          -10: "error opening OOC files", -11: "read/write error with OOC files"}


class PardisoError(RuntimeError):
    """PARDISO returned an error code."""


@functools.cache
def _library():
    """(MKL runtime library with ``pardiso`` typed, None) or (None, why it is unavailable)."""
    try:
        from pypardiso import PyPardisoSolver

        lib = PyPardisoSolver().libmkl  # pypardiso's search for MKL's runtime (mkl_rt)
    except (ImportError, OSError) as exc:
        return None, f"{type(exc).__name__}: {exc}"
    i32 = ctypes.POINTER(ctypes.c_int32)
    lib.pardiso.argtypes = [ctypes.POINTER(ctypes.c_int64), i32, i32, i32, i32, i32, ctypes.c_void_p, i32, i32,
                            i32, i32, i32, i32, ctypes.c_void_p, ctypes.c_void_p, i32]
    lib.pardiso.restype = None
    lib.MKL_Set_Num_Threads_Local.argtypes = [ctypes.c_int]
    lib.MKL_Set_Num_Threads_Local.restype = ctypes.c_int
    return lib, ""


def missing() -> str | None:
    """None if PARDISO can be used here, else what to install (for the error a case gets)."""
    lib, why = _library()
    if lib is not None:
        return None
    return f"needs pypardiso (Intel MKL PARDISO), not usable here ({why}): {INSTALL}; or use linear = \"direct\" (SciPy SuperLU)"


def default_threads() -> int:
    """PARDISO's threads: MKL_NUM_THREADS where set to a positive integer, else 1 (module docstring)."""
    try:
        return max(1, int(os.environ.get("MKL_NUM_THREADS", "1")))
    except ValueError:
        return 1


class _Pardiso:
    """One PARDISO instance for a real symmetric indefinite matrix given by its upper triangle in
    CSR (zero-based): ``analyse`` (phase 11), ``factorise`` (22), ``solve`` (33), ``release`` (-1).
    ``generation`` counts numeric factorisations (a :class:`_Factor` is valid for one)."""

    MTYPE = -2

    def __init__(self, threads: int = 1):
        lib, _ = _library()
        if lib is None:
            raise ImportError(missing())
        self.lib, self.threads = lib, int(threads)
        self.pt = np.zeros(64, dtype=np.int64)  # PARDISO's internal memory handle
        self.iparm = np.zeros(64, dtype=np.int32)
        p = self.iparm
        p[0] = 1    # the values below, not PARDISO's defaults ...
        p[1] = 2    # ... which they are for mtype -2, but for: METIS nested dissection
        p[9] = 8    # pivot perturbation 1e-8
        p[20] = 1   # Bunch-Kaufman 1x1 and 2x2 pivots
        p[34] = 1   # zero-based indices (SciPy's CSR as it is)
        p[17] = -1  # report the nonzeros of the factor (iparm(18))
        self.n = 0
        self.generation = 0
        self.indptr = self.indices = self.data = None

    def __repr__(self):
        return f"_Pardiso(n={self.n}, factorisations={self.generation})"

    def _call(self, phase: int, b=None, x=None, nrhs: int = 1):
        err = ctypes.c_int32(0)
        i32 = ctypes.c_int32
        dummy = np.zeros(1)
        data = self.data if self.data is not None else dummy
        prev = self.lib.MKL_Set_Num_Threads_Local(i32(self.threads))  # this thread's MKL calls only
        try:
            self._pardiso(phase, data, b, x, nrhs, err, dummy)
        finally:
            self.lib.MKL_Set_Num_Threads_Local(i32(prev))
        if err.value:
            raise PardisoError(f"PARDISO phase {phase}: error {err.value} ({ERRORS.get(err.value, 'unknown')})")

    def _pardiso(self, phase, data, b, x, nrhs, err, dummy):
        i32 = ctypes.c_int32
        self.lib.pardiso(self.pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), ctypes.byref(i32(1)),
                         ctypes.byref(i32(1)), ctypes.byref(i32(self.MTYPE)), ctypes.byref(i32(phase)),
                         ctypes.byref(i32(self.n)), data.ctypes.data,
                         self.indptr.ctypes.data_as(ctypes.POINTER(i32)),
                         self.indices.ctypes.data_as(ctypes.POINTER(i32)),
                         np.zeros(1, np.int32).ctypes.data_as(ctypes.POINTER(i32)), ctypes.byref(i32(nrhs)),
                         self.iparm.ctypes.data_as(ctypes.POINTER(i32)), ctypes.byref(i32(0)),
                         (dummy if b is None else b).ctypes.data, (dummy if x is None else x).ctypes.data,
                         ctypes.byref(err))

    def same_pattern(self, U) -> bool:
        return (self.indptr is not None and U.shape[0] == self.n and np.array_equal(U.indptr, self.indptr)
                and np.array_equal(U.indices, self.indices))

    def analyse(self, U) -> None:
        """Symbolic phase of the pattern of U (upper triangle, sorted CSR with its diagonal)."""
        self.release()
        self.n = U.shape[0]
        self.indptr = np.ascontiguousarray(U.indptr, dtype=np.int32)
        self.indices = np.ascontiguousarray(U.indices, dtype=np.int32)
        self.data = np.ascontiguousarray(U.data, dtype=np.float64)
        try:
            self._call(11)
        except PardisoError:
            self.indptr = None  # nothing analysed: the next pattern is analysed anew
            raise

    def factorise(self, data) -> None:
        """Numeric factorisation of the analysed pattern with the values ``data``."""
        self.data = np.ascontiguousarray(data, dtype=np.float64)
        self.generation += 1
        self._call(22)

    def solve(self, b):
        b = np.asarray(b, dtype=np.float64)
        nrhs = 1 if b.ndim == 1 else b.shape[1]
        if nrhs == 0:
            return np.zeros_like(b)
        bf = np.asfortranarray(b)
        x = np.zeros_like(bf, order="F")
        self._call(33, bf, x, nrhs)
        return np.ascontiguousarray(x)

    def release(self) -> None:
        if self.pt.any():
            try:
                self._call(-1)
            finally:
                self.pt[:] = 0

    def __del__(self):
        try:
            self.release()
        except Exception:  # interpreter shutdown: the library may be gone
            pass


class _Factor:
    """The last PARDISO factorisation of K_uu: ``solve`` (vectors or blocks of columns) and its
    inertia (``positive``, ``negative``; ``perturbed`` pivots), valid until the next one."""

    def __init__(self, handle: _Pardiso):
        self.handle, self.generation = handle, handle.generation
        p = handle.iparm
        self.positive, self.negative, self.perturbed = int(p[21]), int(p[22]), int(p[13])
        self.n = handle.n

    @property
    def exact(self) -> bool:
        """The inertia is K_uu's: no perturbed pivot and every eigenvalue counted (none zero)."""
        return self.perturbed == 0 and self.positive + self.negative == self.n

    def solve(self, b):
        if self.handle.generation != self.generation:
            raise RuntimeError("this PARDISO factorisation was replaced by a later one")
        return self.handle.solve(b)

    def __repr__(self):
        return (f"PARDISO L D L^T ({self.n} unknowns: {self.positive} positive, {self.negative} negative pivots, "
                f"{self.perturbed} perturbed)")


class PardisoSolver(LinearSolver):
    """Intel MKL PARDISO, real symmetric indefinite L D L^T of K_uu, with the macroscopic DOFs by
    an exact Schur complement (module docstring). Falls back to :class:`DirectSolver` for a
    solve PARDISO fails or leaves above ``max_residual``."""

    name = "pardiso"
    #: relative residual of a solve above which it is redone by SuperLU
    max_residual = DirectSolver.max_residual

    def __init__(self, threads: int | None = None):
        super().__init__()
        #: MKL threads of the factorisations and solves (None: :func:`default_threads`)
        self.threads = default_threads() if threads is None else int(threads)
        self._h = _Pardiso(self.threads)
        self._superlu: DirectSolver | None = None
        #: (K, factor) of the last solve when its inertia is exact (the stability check's), else None
        self.factor = None
        self.last = None  # (unknowns, nnz of K_uu, nnz of L) of the last factorisation
        self.counts = {"analyses": 0, "factorisations": 0, "perturbed_factorisations": 0, "fallbacks": 0,
                       "stability_factorisations": 0}
        self.fallback_reasons: list[str] = []

    def __repr__(self):
        head = f"PardisoSolver(MKL PARDISO, symmetric indefinite, METIS, {self.threads} MKL thread(s)"
        if self.last is None:
            return head + ", nothing factorised yet)"
        n, nnz, fill = self.last
        return (f"{head}; last factorisation: {n} unknowns, {nnz} nonzeros (upper triangle), L {fill} nonzeros; "
                f"{self.counts['analyses']} analyses, {self.counts['factorisations']} factorisations, "
                f"{self.counts['fallbacks']} SuperLU fallbacks)")

    def describe(self) -> dict:
        return {**super().describe(), "threads": self.threads, **self.counts,
                "fallback_reasons": self.fallback_reasons[:5]}

    def _factorise(self, U) -> "_Factor":
        """L D L^T of the upper triangle U (csr), analysed again only where its sparsity pattern
        is not the kept analysis's (counted in ``counts["analyses"]``); raises PardisoError."""
        U.sort_indices()
        h = self._h
        if not h.same_pattern(U):
            h.analyse(U)
            self.counts["analyses"] += 1
        h.factorise(U.data)
        return _Factor(h)

    def inertia_factor(self, K, cons):
        """A PARDISO L D L^T of the symmetrised K_uu of ``K`` for the stability check (its inertia,
        then the shift-invert solves of its eigen-solve), made with the analysis this solver keeps,
        or None where a pivot was perturbed or PARDISO failed (the check then factorises with
        SuperLU itself, :func:`gelkit_builtins.fe.stability.inertia_check`). It becomes the
        solver's last factorisation (``factor``). Timed under ``timings["stability"]``."""
        t0 = time.perf_counter()
        K_uu = reduce_blocks(K, cons)[0]
        self.factor = None
        try:
            f = self._factorise(sp.triu(0.5 * (K_uu + K_uu.T), format="csr"))
        except PardisoError:
            return None
        finally:
            self.timings["stability"] = self.timings.get("stability", 0.0) + time.perf_counter() - t0
        self.counts["stability_factorisations"] += 1
        if not f.exact:
            return None
        self.factor = (K, f)
        return f

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        t0 = time.perf_counter()
        A = Bordered(*reduce_blocks(K, cons))
        U = sp.triu(A.K_uu, format="csr")
        t1 = time.perf_counter()
        self.factor = None
        h, why, res, x = self._h, "", None, None
        try:
            f = self._factorise(U)
            self.counts["factorisations"] += 1
            self.counts["perturbed_factorisations"] += f.perturbed > 0
            self.last = (A.n_u, int(U.nnz), int(h.iparm[17]))
            t2 = time.perf_counter()
            x = A.factor_solve(f)[0](rhs)
            res = float(np.linalg.norm(A.matvec(x) - rhs) / max(np.linalg.norm(rhs), 1e-300))
            if not (np.isfinite(res) and res <= self.max_residual):
                why = f"relative residual {res:.1e} > {self.max_residual:g} ({f.perturbed} perturbed pivots)"
        except PardisoError as exc:
            why, t2 = str(exc), time.perf_counter()
        t3 = time.perf_counter()
        self.timings["reduce"] += t1 - t0
        self.timings["setup"] += t2 - t1
        self.timings["solve"] += t3 - t2
        info = {"method": "pardiso", "iterations": 0, "status": "ok", "residual": res,
                "reduce_time": t1 - t0, "factor_time": t2 - t1, "solve_time": t3 - t2}
        if not why:
            self.factor = (K, f) if f.exact else None
            return x, {**info, "symmetric": True, "inertia": f.exact}
        # SuperLU (its symmetric mode, else partial pivoting) redoes this solve
        self.counts["fallbacks"] += 1
        if len(self.fallback_reasons) < 5:
            self.fallback_reasons.append(why)
        self._superlu = self._superlu or DirectSolver()
        x, sinfo = self._superlu.solve(K, cons, rhs, rtol, indefinite_ok)
        self.factor = self._superlu.factor
        for k in ("setup", "solve"):
            self.timings[k] += sinfo[f"{'factor' if k == 'setup' else 'solve'}_time"]
        return x, {**sinfo, "method": "pardiso -> direct", "fallback": why}
