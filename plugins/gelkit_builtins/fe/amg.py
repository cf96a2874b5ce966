"""AMG-CG: CG preconditioned by pyamg smoothed aggregation on K_uu, with the exact macro Schur step.

``AMGSolver`` preconditions CG on the whole bordered system (:class:`~gelkit_builtins.fe.linsolve.Bordered`)
with the exact block factorisation  P^-1 = U diag(M, S^-1) U^T,  M one V-cycle of smoothed
aggregation on K_uu, Z = M K_um (n_m V-cycles per set-up), S = W^T A W with W = [-Z; I]
(n_m x n_m, the Galerkin form of K_mm - K_mu K_uu^-1 K_um, SPD for any Z): one V-cycle per CG
iteration, symmetric, SPD when K is. Negative curvature in CG (an indefinite tangent) switches
to GMRES with the same preconditioner, then to the direct solver.

Aggregation is a strategy: pyamg's algebraic ones by name, or gelkit's
:class:`~gelkit_builtins.fe.geometric_aggregation.GeometricAggregation` (the default on the cell
meshes, where node coordinates are given as ``points=``).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from gelkit_builtins.fe.direct import DirectSolver
from gelkit_builtins.fe.geometric_aggregation import GeometricAggregation, dof_nodes
from gelkit_builtins.fe.linsolve import Bordered, LinearSolver, pcg, reduce_blocks

#: pyamg configuration ((name, {opts}) pairs); "geometric" aggregation is gelkit's own
#: (geometric_aggregation.py), measured in bench/bench_amg.py on the capped l/d = 20 cell
DEFAULT_AMG = {
    "strength": ("symmetric", {"theta": 0.0}),  # only used where aggregation is algebraic
    "aggregate": ("geometric", {"beta": 1.5}),
    "smooth": ("jacobi", {"omega": 4.0 / 3.0}),
    "presmoother": ("gauss_seidel", {"sweep": "symmetric", "iterations": 2}),
    "postsmoother": ("gauss_seidel", {"sweep": "symmetric", "iterations": 2}),
    "max_coarse": 300,
    "coarse_solver": "pinv",
    "max_levels": 10,
    "precision": "double",
}

#: dtype of the V-cycle's arithmetic per ``precision`` option (AMGSolver)
PRECISIONS = {"double": np.float64, "single": np.float32}


def _stage(v):
    """A pyamg stage from a case file: [name, {opts}] -> (name, {opts}); a list of stages (one
    per level) stays a list."""
    if isinstance(v, (list, tuple)) and len(v) == 2 and isinstance(v[0], str) and isinstance(v[1], dict):
        return (v[0], dict(v[1]))
    if isinstance(v, list):
        return [_stage(e) for e in v]
    return v


def _level(v, i):
    """Stage of level i of a pyamg option (a list's last entry holds for the levels below it)."""
    return v[min(i, len(v) - 1)] if isinstance(v, list) else v


def strength_where_used(strength, aggregate, smooth):
    """pyamg's ``strength`` with None (C = A itself, no copy) on the levels whose aggregation is
    predefined and whose prolongation smoother does not read the strength matrix C (Jacobi
    without ``filter_entries``, Richardson, none): pyamg builds C on every level, there a scaled
    copy of A that nothing uses (on the finest level, a transient of A's size). The hierarchy is
    unchanged."""
    if not isinstance(aggregate, list):
        return strength
    n = 0
    for stage in aggregate:
        name, kw = stage if isinstance(stage, tuple) else (stage, {})
        sm = _level(smooth, n)
        sm_name, sm_kw = sm if isinstance(sm, tuple) else (sm, {})
        if name != "predefined" or not (sm_name in ("richardson", None)
                                        or (sm_name == "jacobi" and not sm_kw.get("filter_entries"))):
            break
        n += 1
    if n == 0:
        return strength
    below = [_level(strength, i) for i in range(n, max(n + 1, len(strength) if isinstance(strength, list) else 0))]
    return [None] * n + below


def rigid_body_modes(X, comp):
    """Six rigid-body modes (3 translations, 3 rotations about the centroid, scaled to O(1)) at
    DOFs with node coordinates X (n, 3) and components comp (n,)."""
    n = len(comp)
    Y = X - X.mean(axis=0)
    Y = Y / max(float(np.abs(Y).max()), 1e-300)
    x, y, z = Y.T
    B = np.zeros((n, 6))
    B[np.arange(n), comp] = 1.0
    B[:, 3] = np.select([comp == 1, comp == 2], [-z, y], 0.0)   # about x: (0, -z, y)
    B[:, 4] = np.select([comp == 0, comp == 2], [z, -x], 0.0)   # about y: (z, 0, -x)
    B[:, 5] = np.select([comp == 0, comp == 1], [-y, x], 0.0)   # about z: (-y, x, 0)
    return B


class _SeededGlobalRNG:
    """numpy's global generator seeded with ``seed`` inside the block and restored after it.
    pyamg starts its spectral-radius estimates (the Jacobi prolongation smoother's omega /
    rho(D^-1 A)) from ``np.random.rand``: unseeded, a hierarchy's entries change from run to run
    with whatever drew from the global generator before, and with them at times the CG
    iterations (one tangent of the capped hex27 cell, n_arc = 3, geometric aggregation at
    beta = 2: 26 and 29 in two set-ups); seeded, they repeat to the bit, and the caller's
    global stream is left as it was."""

    def __init__(self, seed: int = 0):
        self.seed, self._state = int(seed), None

    def __enter__(self):
        self._state = np.random.get_state()
        np.random.seed(self.seed)
        return self

    def __exit__(self, *exc):
        np.random.set_state(self._state)
        return False


def _stage_name(v) -> str:
    v = _stage(v)
    if isinstance(v, tuple):
        opts = ", ".join(f"{k}={o}" for k, o in v[1].items())
        return f"{v[0]}({opts})"
    return str(v)


class AMGSolver(LinearSolver):
    """CG preconditioned by pyamg smoothed aggregation on K_uu with the exact macro Schur step.

    ``amg`` : pyamg ``smoothed_aggregation_solver`` keyword options ((name, {opts}) shape), plus
    ``aggregate = ("geometric", {"beta": b})`` (:mod:`gelkit_builtins.fe.geometric_aggregation`);
    ``reuse`` : ``True`` or ``"step"``: keep the coarse levels of a load step's first tangent
    and swap in each new tangent on the finest level (same iterations, a fraction of the setup;
    bench/bench_amg.py); ``"run"``: keep them across load steps too, and rebuild only when
    CG needs ``rebuild_growth`` times the iterations per decade of residual that it needed right
    after the last build (or fails); ``False``: a new hierarchy for every solve;
    ``points`` : node coordinates (n_points, 3) of the mesh (geometric aggregation, rigid modes);
    ``nullspace`` : "translations" (default) or "rigid" (six rigid-body modes from the
    coordinates: fewer iterations for twice the coarse operators and setup).

    ``amg["precision"]`` : "double" (default) or "single": the V-cycle (smoothers, residuals,
    restriction and prolongation) in float32 inside CG in float64. The finest level smooths
    with a float32 copy of K_uu's values that shares its index arrays (4 bytes per nonzero
    more), the levels below keep their operators and transfers in float32 only (the coarsest
    operator and its direct solve stay float64). The preconditioner is then symmetric up to
    float32 rounding of each application, which is relative to the residual CG passes it, so
    CG still converges to its float64 tolerance; the point is memory bandwidth (the finest
    Gauss-Seidel sweeps read 8 instead of 12 bytes per nonzero; bench/bench_amg_scaling.py).
    """

    name = "amg"

    def __init__(self, amg: dict | None = None, maxiter: int = 500, reuse: bool | str = True,
                 fallback: bool = True, points=None, nullspace: str = "translations",
                 rebuild_growth: float = 1.5, cells=None):
        super().__init__()
        if nullspace not in ("rigid", "translations"):
            raise ValueError(f"nullspace must be 'rigid' or 'translations', got {nullspace!r}")
        reuse = {True: "step", False: "none"}.get(reuse, reuse)
        if reuse not in ("none", "step", "run"):
            raise ValueError(f"reuse must be True, False, 'step' or 'run', got {reuse!r}")
        self.rebuild_growth = float(rebuild_growth)
        self.builds = 0  # hierarchies built so far
        self._rate0 = None  # CG iterations per decade of residual right after the last build
        self._fresh = False  # the hierarchy was built for the current solve
        self._step = [0, 0.0, False]  # this load step: CG iterations, decades of residual, built in it
        self._step_rate0 = None  # iterations per decade over the load step of the last build
        self.opts = dict(DEFAULT_AMG)
        self.opts.update(amg or {})
        if self.opts["precision"] not in PRECISIONS:
            raise ValueError(f"amg precision must be 'double' or 'single', got {self.opts['precision']!r}")
        self._dtype = PRECISIONS[self.opts["precision"]]
        self._A0 = None  # the finest operator in the V-cycle's dtype (single precision), else None
        self.maxiter, self.reuse, self.fallback = maxiter, reuse, fallback
        self.points, self.nullspace = points, nullspace
        self.cells = None if cells is None else np.asarray(cells)
        self._pmg = None  # (key, P_u, coarse DOFs) of p-multigrid
        self.ml = None
        self._geo = None  # (key, B, pyamg aggregate list) of the last mesh
        self._direct = DirectSolver()

    # ------------------------------------------------------------------ description
    def summary(self) -> dict:
        """Levels, unknowns and nonzeros per level, operator complexity of the current hierarchy
        (empty before the first set-up)."""
        if self.ml is None:
            return {}
        levels = self.ml.levels
        nnz = [int(lv.A.nnz) for lv in levels]
        return {"levels": len(levels), "unknowns": [int(lv.A.shape[0]) for lv in levels], "nonzeros": nnz,
                "operator_complexity": float(sum(nnz) / max(nnz[0], 1)),
                "grid_complexity": float(sum(lv.A.shape[0] for lv in levels) / max(levels[0].A.shape[0], 1))}

    def __repr__(self):
        agg = self.opts.get("aggregate")
        head = (f"AMGSolver({'p-multigrid hex27 -> hex8, then ' if self.p_multigrid else ''}smoothed aggregation, "
                f"aggregate {_stage_name(agg)}, {self.nullspace}, reuse {self.reuse}, "
                f"smoother {_stage_name(self.opts.get('presmoother'))}"
                f"{', single-precision V-cycle' if self._dtype is np.float32 else ''}")
        s = self.summary()
        if not s:
            return head + "; no hierarchy yet)"
        return (f"{head}; {s['levels']} levels, unknowns {s['unknowns']}, nonzeros {s['nonzeros']}, "
                f"operator complexity {s['operator_complexity']:.2f})")

    def describe(self) -> dict:
        return {**super().describe(), "hierarchies_built": self.builds, "reuse": self.reuse, **self.summary()}

    # ------------------------------------------------------------------ set-up
    def new_step(self):
        """A new load step: forget the hierarchy (the next solve builds a fresh one), unless it
        is kept across steps (``reuse = "run"``). A kept one is dropped too when the step just
        done needed ``rebuild_growth`` times the CG iterations per decade of residual of the step
        it was built in: every step runs Newton's whole forcing sequence (loose solves first,
        tight ones last), so whole steps compare where single solves of different tolerances do
        not (on the capped hex27 cell with n_gap = 4 the CG iterations per solve grow several-fold
        along a step while each solve's rate per decade of residual stays close to the first's)."""
        its, decades, built = self._step
        if its and decades > 0:
            rate = its / decades
            if built:
                self._step_rate0 = rate
            elif self._step_rate0 is not None and rate > self.rebuild_growth * self._step_rate0:
                self.ml = None
        self._step = [0, 0.0, False]
        if self.reuse != "run":
            self.ml = None

    def _nullspace(self, cons, X=None):
        node, comp = dof_nodes(cons)
        if X is not None and self.nullspace == "rigid":
            return rigid_body_modes(X[node], comp)
        B = np.zeros((cons.n_u, 3))
        B[np.arange(cons.n_u), comp] = 1.0
        return B

    def _strategy(self):
        """(name, kw, GeometricAggregation or None) of the ``aggregate`` option."""
        agg = self.opts.get("aggregate")
        name, kw = (agg if isinstance(agg, (tuple, list)) else (agg, {}))
        if name == "geometric":
            return name, kw, GeometricAggregation(**{"beta": 2.0, **dict(kw)})
        return name, kw, None

    def _geometry(self, K_uu, cons, X, coarse=None):
        """Near-nullspace and aggregate list for pyamg; cached while the mesh stays the same.
        ``coarse``: the local DOFs K_uu is restricted to (p-multigrid), None for all."""
        name, kw, strategy = self._strategy()
        key = (K_uu.shape, K_uu.nnz, id(X), name, tuple(sorted(dict(kw).items())))
        if self._geo is not None and self._geo[0] == key:
            return self._geo[1], self._geo[2]
        B = self._nullspace(cons, X)
        node = dof_nodes(cons)[0]
        if coarse is not None:
            B, node = B[coarse], node[coarse]
        if strategy is None:
            aggregate = _stage(self.opts.get("aggregate"))
        elif X is None:
            aggregate = "standard"  # no coordinates: algebraic aggregation
        else:
            min_nodes = max(1, int(self.opts.get("max_coarse", 300)) // B.shape[1])
            aggregate = strategy.aggregate(K_uu, node, X, min_nodes=min_nodes,
                                           max_levels=int(self.opts.get("max_levels", 10)))
        self._geo = (key, B, aggregate)
        return B, aggregate

    def _p_prolongation(self, cons):
        """(P_u, coarse local DOFs) of p-multigrid, cached per constraint set."""
        from gelkit_builtins.fe.p_multigrid import reduced_prolongation

        key = (id(cons), cons.n_u)
        if self._pmg is None or self._pmg[0] != key:
            n_points = len(self.points) if self.points is not None else int(self.cells.max()) + 1
            self._pmg = (key, *reduced_prolongation(self.cells, n_points, cons))
        return self._pmg[1], self._pmg[2]

    @property
    def p_multigrid(self) -> bool:
        """hex27 -> hex8 first coarsening (p_multigrid.py): asked for, and the mesh is hex27."""
        return bool(self.opts.get("p_multigrid")) and self.cells is not None and self.cells.shape[1] == 27

    def setup(self, K_uu, cons):
        import pyamg

        t0 = time.perf_counter()
        if (self.ml is not None and self.reuse != "none" and len(self.ml.levels) > 1
                and self.ml.levels[0].A.shape == K_uu.shape):
            self.ml.levels[0].A = K_uu
            if self.p_multigrid and self.opts.get("p_refresh", True):
                P = self.ml.levels[0].P
                self.ml.levels[1].A = (P.T @ K_uu @ P).tocsr()
            self._fresh = False
        else:
            self.builds += 1
            self._fresh = True
            self._rate0 = None  # the next solve's rate is the reference (a build outside solve(),
            # e.g. the stability check's preconditioner, is rated by the first solve on it)
            X = None if self.points is None else np.asarray(self.points, dtype=float)
            opts = {k: _stage(v) for k, v in self.opts.items()
                    if k not in ("aggregate", "p_multigrid", "p_refresh", "precision")}
            if self.p_multigrid:
                P_u, coarse = self._p_prolongation(cons)
                A_c = (P_u.T @ K_uu @ P_u).tocsr()
                B, aggregate = self._geometry(A_c, cons, X, coarse)
            else:
                B, aggregate = self._geometry(K_uu, cons, X)
            opts["strength"] = strength_where_used(opts.get("strength"), aggregate, opts.get("smooth"))
            # pyamg counts max_coarse in block rows (B.shape[1] DOFs each on coarse levels)
            opts["max_coarse"] = max(1, int(opts.get("max_coarse", 300)) // B.shape[1])
            with _SeededGlobalRNG(0):  # the same hierarchy every run (_SeededGlobalRNG)
                if self.p_multigrid:
                    from pyamg.multilevel import MultilevelSolver
                    from pyamg.relaxation.smoothing import change_smoothers

                    ml_c = pyamg.smoothed_aggregation_solver(A_c, B=B, aggregate=aggregate, **opts)
                    fine = MultilevelSolver.Level()
                    fine.A, fine.P, fine.R, fine.B = K_uu, P_u, P_u.T.tocsr(), self._nullspace(cons, X)
                    self.ml = MultilevelSolver([fine, *ml_c.levels],
                                               coarse_solver=opts.get("coarse_solver", "pinv"))
                    change_smoothers(self.ml, opts["presmoother"], opts["postsmoother"])
                else:
                    self.ml = pyamg.smoothed_aggregation_solver(K_uu, B=B, aggregate=aggregate, **opts)
            # pyamg leaves coarse A and P, R as BSR (blocks of B's width): its BSR Gauss-Seidel
            # and BSR products are 2-6x slower per nonzero than CSR here; point GS on CSR instead
            for lv in self.ml.levels:
                for attr in ("A", "P", "R"):
                    M = getattr(lv, attr, None)
                    if M is not None and M.format != "csr":
                        setattr(lv, attr, sp.csr_matrix(M))
            if self._dtype is not np.float64:
                self._cast_levels()
        if self._dtype is not np.float64:
            self._A0 = self._cast(self.ml.levels[0].A)
            if self.p_multigrid and not self._fresh and len(self.ml.levels) > 2:
                self.ml.levels[1].A = self._cast(self.ml.levels[1].A)
        self.timings["setup"] += time.perf_counter() - t0
        return time.perf_counter() - t0

    def _cast(self, M):
        """csr M with its values in the V-cycle's dtype; the index arrays are shared, not copied."""
        if M.dtype == self._dtype:
            return M
        return sp.csr_matrix((M.data.astype(self._dtype), M.indices, M.indptr), shape=M.shape)

    def _cast_levels(self):
        """A fresh hierarchy to the V-cycle's dtype: A of the levels between the finest and the
        coarsest (the finest keeps K_uu for CG and smooths with ``_A0``; the coarsest keeps its
        direct solve in float64), P and R of every level."""
        levels = self.ml.levels
        for i, lv in enumerate(levels):
            if 0 < i < len(levels) - 1:
                lv.A = self._cast(lv.A)
            for attr in ("P", "R"):
                M = getattr(lv, attr, None)
                if M is not None:
                    setattr(lv, attr, self._cast(M))

    # ------------------------------------------------------------------ cycles
    def vcycle(self, b):
        """One V-cycle from a zero guess (no residual norms, unlike ``ml.solve``), in the
        ``precision`` option's dtype; the result is float64."""
        x = self._cycle(0, np.asarray(b, dtype=self._dtype))
        return x if x.dtype == np.float64 else x.astype(np.float64)

    def _coarse(self, b):
        """The coarsest level's solve (in float64) of b, returned in b's dtype."""
        return self.ml.coarse_solver(self.ml.levels[-1].A, b.astype(np.float64)).astype(b.dtype, copy=False)

    def _cycle(self, lvl, b):
        levels = self.ml.levels
        if len(levels) == 1:  # small enough for the coarse solver alone
            return self._coarse(b)
        L = levels[lvl]
        A = self._A0 if lvl == 0 and self._A0 is not None else L.A
        x = np.zeros_like(b)
        L.presmoother(A, x, b)
        bc = L.R @ (b - A @ x)
        if lvl == len(levels) - 2:
            xc = self._coarse(bc)
        else:
            xc = self._cycle(lvl + 1, bc)
        x += L.P @ xc
        L.postsmoother(A, x, b)
        return x

    def preconditioner(self, A):
        n_u, n_m = A.n_u, A.n_m
        if not n_m:
            return self.vcycle
        Z = np.column_stack([self.vcycle(A.K_um[:, k].toarray().ravel()) for k in range(n_m)])
        # Galerkin S = W^T A W, W = [-Z; I]; with the exact Z it is K_mm - K_mu K_uu^-1 K_um.
        # Not K_mm - K_mu Z: S ~ 1e-3 K_mm (the cell's soft uniform stretches), so the V-cycle's
        # error in Z spoils that form to first order and can make it indefinite (capped cell,
        # hex27 Q2/P1, first load step: eigenvalues [-8e-4, 0.048, 0.50] against the exact
        # [9e-4, 0.021, 0.48]; CG broke down, GMRES needed 100-500 iterations). W^T A W is SPD
        # for any Z, and its error is quadratic in that of Z.
        KZ = A.K_mu @ Z
        S = A.K_mm - KZ - KZ.T + Z.T @ (A.K_uu @ Z)
        S_inv = np.linalg.inv(S)

        def apply(r):
            yu = self.vcycle(r[:n_u])
            ym = S_inv @ (r[n_u:] - A.K_mu @ yu)
            return np.concatenate([yu - Z @ ym, ym])

        return apply

    def _watch(self, it, residual):
        """Rate of a solve (Krylov iterations per decade of relative residual: CG's, or CG's up to
        negative curvature plus GMRES's); a kept hierarchy whose rate grew past
        ``rebuild_growth`` times that after its build is dropped (rebuilt next solve). GMRES
        solves count too: on an indefinite tangent every solve goes through GMRES, and a
        hierarchy never rated there was kept for a whole run (through fiber D/d = 3, hex27, the
        whole path as one AMG step: 900 Krylov iterations on one hierarchy, 368 with a new one
        per load step)."""
        if it == 0:
            return
        decades = -np.log10(max(residual, 1e-300))
        fresh = self._fresh or self._rate0 is None
        self._step[0] += it
        self._step[1] += decades
        self._step[2] = self._step[2] or fresh
        rate = it / max(decades, 1.0)
        if fresh:
            self._rate0 = rate
        elif self._rate0 is not None and rate > self.rebuild_growth * self._rate0:
            self.ml = None

    # ------------------------------------------------------------------ solve
    #: largest system :meth:`solve_exact` factorises (SuperLU); above it, a Krylov solve at 1e-12
    exact_max_dofs = 60_000

    def solve_exact(self, K, cons, rhs):
        """The exact direction, where Newton's line search failed on an iterative one: SuperLU
        when ``fallback`` allows it and the system has at most ``exact_max_dofs`` unknowns, else
        CG/GMRES at relative tolerance 1e-12."""
        if self.fallback and len(rhs) <= self.exact_max_dofs:
            x, info = self._direct.solve(K, cons, rhs)
            return x, {**info, "method": "direct (re-solve)"}
        x, info = self.solve(K, cons, rhs, rtol=1e-12, indefinite_ok=True)
        return x, {**info, "method": f"{info['method']} at 1e-12 (re-solve)"}

    def solve(self, K, cons, rhs, rtol=1e-8, indefinite_ok=True):
        """``indefinite_ok=False``: return at once with status 'indefinite' when CG meets
        negative curvature (no GMRES or direct fallback; the caller cuts the load step)."""
        t0 = time.perf_counter()
        A = Bordered(*reduce_blocks(K, cons))
        t1 = time.perf_counter()
        self.timings["reduce"] += t1 - t0
        setup = self.setup(A.K_uu, cons)
        t2 = time.perf_counter()
        prec = self.preconditioner(A)
        x, it, hist, status = pcg(A.matvec, rhs, prec, rtol, self.maxiter)
        if status == "maxiter" and not self._fresh:  # a kept hierarchy that no longer serves: rebuild once
            self.ml = None
            setup += self.setup(A.K_uu, cons)
            prec = self.preconditioner(A)
            x, it2, hist, status = pcg(A.matvec, rhs, prec, rtol, self.maxiter)
            it += it2
        if status == "ok":
            self._watch(it, hist[-1])
        method = "amg-cg"
        if status == "indefinite" and not indefinite_ok:
            self.timings["solve"] += time.perf_counter() - t2
            return x, {"method": method, "iterations": it, "status": status, "setup_time": setup,
                       "solve_time": time.perf_counter() - t2, "reduce_time": t1 - t0}
        if status != "ok":
            op = spla.LinearOperator((len(rhs),) * 2, matvec=A.matvec)
            Mop = spla.LinearOperator((len(rhs),) * 2, matvec=prec)
            count = [0]
            x2, info = spla.gmres(op, rhs, M=Mop, rtol=rtol, restart=100, maxiter=max(1, self.maxiter // 100),
                                  callback=lambda _: count.__setitem__(0, count[0] + 1), callback_type="pr_norm")
            it += count[0]
            method = "amg-gmres"
            if info == 0:
                x, status = x2, "ok"
                nb = np.linalg.norm(rhs)
                self._watch(it, np.linalg.norm(rhs - A.matvec(x)) / nb if nb else 0.0)
            elif not self._fresh:  # GMRES failed on a kept hierarchy: the next solve builds one
                self.ml = None
        t3 = time.perf_counter()
        self.timings["solve"] += t3 - t2
        out = {"method": method, "iterations": it, "status": status, "setup_time": setup,
               "solve_time": t3 - t2, "reduce_time": t1 - t0, "cg_history": hist}
        if status != "ok":
            if not self.fallback:
                return x, out
            x, info = self._direct.solve(K, cons, rhs)
            out.update(method=f"{method}->direct", status="ok", direct=info)
        return x, out
