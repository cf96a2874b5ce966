"""Linear solves of the reduced tangent system  (T^T K T) dq = r.

The unknowns split into local DOFs (u) and a few macroscopic DOFs (m, one column each coupling
to a whole face). The reduced matrix is kept as blocks

    [ K_uu  K_um ]   K_uu = T_u^T K T_u  (sparse, element-local couplings only)
    [ K_mu  K_mm ]   K_um = T_u^T K T_m  (n_u x n_m),  K_mm (n_m x n_m)

so AMG only ever sees K_uu. ``AMGSolver`` preconditions CG on the whole bordered system with
the exact block factorisation  P^-1 = U diag(M, S^-1) U^T,  M one V-cycle of pyamg smoothed
aggregation on K_uu, Z = M K_um (n_m V-cycles per set-up), S = W^T A W with W = [-Z; I] (n_m x n_m,
the Galerkin form of K_mm - K_mu K_uu^-1 K_um, SPD for any Z):
one V-cycle per CG iteration, symmetric, SPD when K is. Negative curvature in CG (an indefinite
tangent) switches to GMRES with the same preconditioner, then to the direct solver.
``DirectSolver`` factorises K_uu with SciPy's SuperLU and does the same Schur step exactly.

Aggregation on body-fitted meshes
---------------------------------
Strength of connection from matrix entries fails on these meshes: hex8 stencils couple face
neighbours with nearly zero (or positive) entries, so ``symmetric`` needs theta = 0, which calls
every neighbour strong. On elements stretched up to 20:1 (above the fiber tip the Cartesian
grid is fine across and coarse along z) aggregates then straddle the weak direction, the point
smoother cannot reach the error that varies along it, and CG iterations grow with refinement
(24 -> 39 -> 60 on the capped l/d = 20 cell; a scalar Laplacian on the same mesh shows the same
growth, a uniform box does not). ``aggregate = ("geometric", {"beta": b})`` aggregates nodes
instead by a strength from the node coordinates: j is a strong neighbour of i if
|x_i - x_j| <= b * (distance from i or from j to its nearest neighbour), so aggregates grow along
the short edges of a stretched element only (semi-coarsening), and repeats this on the
aggregates' centroids for every level. Coordinates are the mesh's node points, given to the
solver as ``points=``; without them the algebraic ``standard`` aggregation is used. Measured
(bench/bench_amg.py, capped cell hex8 Q1/P0 levels 0-2): 24/39/60 CG iterations before,
16/20/21 with beta = 1.5, the three translations and two symmetric Gauss-Seidel sweeps before
and after (one sweep: 22/29/33 at beta = 2).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

#: pyamg configuration ((name, {opts}) pairs); "geometric" aggregation is gelkit's own (above),
#: measured in bench/bench_amg.py on the capped l/d = 20 cell
DEFAULT_AMG = {
    "strength": ("symmetric", {"theta": 0.0}),  # only used where aggregation is algebraic
    "aggregate": ("geometric", {"beta": 1.5}),
    "smooth": ("jacobi", {"omega": 4.0 / 3.0}),
    "presmoother": ("gauss_seidel", {"sweep": "symmetric", "iterations": 2}),
    "postsmoother": ("gauss_seidel", {"sweep": "symmetric", "iterations": 2}),
    "max_coarse": 300,
    "coarse_solver": "pinv",
    "max_levels": 10,
}


def reduce_blocks(K, cons):
    """(K_uu csr, K_um csr, K_mm dense) of T^T K T."""
    T = cons.T
    Tu = T[:, : cons.n_u]
    Tm = T[:, cons.n_u:]
    if cons.kind == "eighth":
        sel = Tu.tocsc().indices  # pure selection: row of each local column
        Kc = K[sel]
        K_uu = Kc[:, sel].tocsr()
    else:
        K_uu = (Tu.T @ (K @ Tu)).tocsr()
        Kc = Tu.T @ K
    K_um = (Kc @ Tm).tocsr() if cons.n_m else sp.csr_matrix((cons.n_u, 0))
    K_mm = (Tm.T @ (K @ Tm)).toarray() if cons.n_m else np.zeros((0, 0))
    K_uu.sort_indices()
    return K_uu, K_um, K_mm


def _stage(v):
    """A pyamg stage from a case file: [name, {opts}] -> (name, {opts}); a list of stages (one
    per level) stays a list."""
    if isinstance(v, (list, tuple)) and len(v) == 2 and isinstance(v[0], str) and isinstance(v[1], dict):
        return (v[0], dict(v[1]))
    if isinstance(v, list):
        return [_stage(e) for e in v]
    return v


def _dof_nodes(cons):
    """Node and component of each local column of T (its first row: the node itself, or the
    first of a periodic pair)."""
    Tu = cons.T[:, : cons.n_u].tocsc()
    row = Tu.indices[Tu.indptr[:-1]]
    return row // 3, row % 3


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


def geometric_strength(G, X, beta):
    """Strength graph of the node graph G from coordinates X: i and j are strongly connected if
    |x_i - x_j| <= beta * (nearest-neighbour distance of i or of j), so every node keeps at least
    its nearest neighbour; weights 1/d^2, unit diagonal."""
    G = sp.csr_matrix(G, copy=True)
    G.setdiag(0)
    G.eliminate_zeros()
    r = np.repeat(np.arange(G.shape[0]), np.diff(G.indptr))
    c = G.indices
    d = np.linalg.norm(X[r] - X[c], axis=1)
    dmin = np.full(G.shape[0], np.inf)
    np.minimum.at(dmin, r, d)
    keep = (d <= beta * dmin[r]) | (d <= beta * dmin[c])
    S = sp.csr_matrix((1.0 / np.maximum(d[keep], 1e-300) ** 2, (r[keep], c[keep])), shape=G.shape)
    return (S + sp.identity(G.shape[0], format="csr")).tocsr()


def geometric_aggregates(G, X, beta=2.0, min_nodes=50, max_levels=10):
    """Node aggregations of every level (csr (n_nodes, n_aggregates), finest first): standard
    aggregation of the geometric strength graph, then the same on the aggregates' centroids
    with the graph of aggregates that touch."""
    from pyamg.aggregation.aggregate import standard_aggregation

    G = sp.csr_matrix((np.ones(len(G.indices)), G.indices, G.indptr), shape=G.shape)
    out = []
    while len(out) < max_levels - 1 and G.shape[0] > min_nodes:
        Agg = standard_aggregation(geometric_strength(G, X, beta))[0].tocsr().astype(float)
        if Agg.shape[1] >= G.shape[0]:
            break
        out.append(Agg)
        X = (Agg.T @ X) / np.asarray(Agg.sum(axis=0)).ravel()[:, None]
        G = (Agg.T @ G @ Agg).tocsr()
        G.data[:] = 1.0
    return out


class _Bordered:
    def __init__(self, K_uu, K_um, K_mm):
        self.K_uu, self.K_um, self.K_mm = K_uu, K_um, K_mm
        self.n_u, self.n_m = K_uu.shape[0], K_mm.shape[0]

    def matvec(self, x):
        xu, xm = x[: self.n_u], x[self.n_u:]
        yu = self.K_uu @ xu
        if self.n_m:
            yu = yu + self.K_um @ xm
            ym = self.K_um.T @ xu + self.K_mm @ xm
            return np.concatenate([yu, ym])
        return yu

    def matrix(self):
        if not self.n_m:
            return self.K_uu.tocsc()
        return sp.bmat([[self.K_uu, self.K_um], [self.K_um.T, sp.csr_matrix(self.K_mm)]], format="csc")


def pcg(matvec, b, prec, rtol, maxiter):
    """Preconditioned CG. Returns (x, iterations, history, status) with status 'ok', 'maxiter'
    or 'indefinite' (negative curvature p.Ap <= 0 or r.z <= 0)."""
    x = np.zeros_like(b)
    r = b.copy()
    nb = np.linalg.norm(b)
    hist = [1.0]
    if nb == 0:
        return x, 0, hist, "ok"
    z = prec(r)
    rz = r @ z
    if rz <= 0:
        return x, 0, hist, "indefinite"
    p = z.copy()
    for it in range(1, maxiter + 1):
        Ap = matvec(p)
        pAp = p @ Ap
        if pAp <= 0:
            return x, it, hist, "indefinite"
        a = rz / pAp
        x += a * p
        r -= a * Ap
        rel = np.linalg.norm(r) / nb
        hist.append(rel)
        if rel < rtol:
            return x, it, hist, "ok"
        z = prec(r)
        rz_new = r @ z
        if rz_new <= 0:
            return x, it, hist, "indefinite"
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, maxiter, hist, "maxiter"


class DirectSolver:
    """SciPy SuperLU on K_uu with the macroscopic DOFs by an exact Schur complement
    (factorising the bordered matrix lets the dense face rows spoil the ordering).
    Indefinite tangents are fine (LU with partial pivoting)."""

    name = "direct"

    def __init__(self, permc_spec: str = "COLAMD"):
        self.permc_spec = permc_spec
        self.timings = {"setup": 0.0, "solve": 0.0, "reduce": 0.0}

    def new_step(self):
        pass

    def solve(self, K, cons, rhs, rtol=None, indefinite_ok=True):
        t0 = time.perf_counter()
        A = _Bordered(*reduce_blocks(K, cons))
        t1 = time.perf_counter()
        lu = spla.splu(A.K_uu.tocsc(), permc_spec=self.permc_spec)
        t2 = time.perf_counter()
        n_u = A.n_u
        if A.n_m:
            Z = lu.solve(A.K_um.toarray())
            S = A.K_mm - A.K_um.T @ Z
            yu = lu.solve(rhs[:n_u])
            xm = np.linalg.solve(S, rhs[n_u:] - A.K_um.T @ yu)
            x = np.concatenate([yu - Z @ xm, xm])
        else:
            x = lu.solve(rhs)
        t3 = time.perf_counter()
        self.timings["reduce"] += t1 - t0
        self.timings["setup"] += t2 - t1
        self.timings["solve"] += t3 - t2
        res = np.linalg.norm(A.matvec(x) - rhs) / max(np.linalg.norm(rhs), 1e-300)
        return x, {"method": "direct", "iterations": 0, "residual": float(res),
                   "reduce_time": t1 - t0, "factor_time": t2 - t1, "solve_time": t3 - t2}


class AMGSolver:
    """CG preconditioned by pyamg smoothed aggregation on K_uu with the exact macro Schur step.

    ``amg`` : pyamg ``smoothed_aggregation_solver`` keyword options ((name, {opts}) shape), plus
    ``aggregate = ("geometric", {"beta": b})`` (module docstring);
    ``reuse`` : keep the coarse levels of a load step's first tangent and swap in each new
    tangent on the finest level (same iterations, less set-up time);
    ``points`` : node coordinates (n_points, 3) of the mesh (geometric aggregation, rigid modes);
    ``nullspace`` : "translations" (default) or "rigid" (six rigid-body modes from the
    coordinates: about 15 % fewer iterations for twice the coarse operators and setup).
    """

    name = "amg"

    def __init__(self, amg: dict | None = None, maxiter: int = 500, reuse: bool = True,
                 fallback: bool = True, points=None, nullspace: str = "translations"):
        if nullspace not in ("rigid", "translations"):
            raise ValueError(f"nullspace must be 'rigid' or 'translations', got {nullspace!r}")
        self.opts = dict(DEFAULT_AMG)
        self.opts.update(amg or {})
        self.maxiter, self.reuse, self.fallback = maxiter, reuse, fallback
        self.points, self.nullspace = points, nullspace
        self.ml = None
        self._geo = None  # (key, B, pyamg aggregate list) of the last mesh
        self.timings = {"setup": 0.0, "solve": 0.0, "reduce": 0.0}
        self._direct = DirectSolver()

    def new_step(self):
        """Forget the hierarchy: the next solve builds a fresh one."""
        self.ml = None

    def _nullspace(self, cons, X=None):
        node, comp = _dof_nodes(cons)
        if X is not None and self.nullspace == "rigid":
            return rigid_body_modes(X[node], comp)
        B = np.zeros((cons.n_u, 3))
        B[np.arange(cons.n_u), comp] = 1.0
        return B

    def _geometry(self, K_uu, cons, X):
        """Near-nullspace and aggregate list for pyamg; cached while the mesh stays the same."""
        agg = self.opts.get("aggregate")
        name, kw = (agg if isinstance(agg, (tuple, list)) else (agg, {}))
        key = (K_uu.shape, K_uu.nnz, id(X), name, tuple(sorted(dict(kw).items())))
        if self._geo is not None and self._geo[0] == key:
            return self._geo[1], self._geo[2]
        B = self._nullspace(cons, X)
        if name != "geometric":
            aggregate = _stage(agg)
        elif X is None:
            aggregate = "standard"  # no coordinates: algebraic aggregation
        else:
            node, _ = _dof_nodes(cons)
            un, nid = np.unique(node, return_inverse=True)
            E = sp.csr_matrix((np.ones(len(nid)), (nid, np.arange(len(nid)))), shape=(len(un), len(nid)))
            pat = sp.csr_matrix((np.ones(len(K_uu.indices)), K_uu.indices, K_uu.indptr), shape=K_uu.shape)
            G = (E @ pat @ E.T).tocsr()
            min_nodes = max(1, int(self.opts.get("max_coarse", 300)) // B.shape[1])
            aggs = geometric_aggregates(G, X[un], beta=float(dict(kw).get("beta", 2.0)), min_nodes=min_nodes,
                                        max_levels=int(self.opts.get("max_levels", 10)))
            if aggs:
                aggs[0] = (E.T @ aggs[0]).tocsr()  # node aggregates -> DOF aggregates
            aggregate = [("predefined", {"AggOp": a}) for a in aggs] + ["standard"]
        self._geo = (key, B, aggregate)
        return B, aggregate

    def setup(self, K_uu, cons):
        import pyamg

        t0 = time.perf_counter()
        if (self.ml is not None and self.reuse and len(self.ml.levels) > 1
                and self.ml.levels[0].A.shape == K_uu.shape):
            self.ml.levels[0].A = K_uu
        else:
            X = None if self.points is None else np.asarray(self.points, dtype=float)
            B, aggregate = self._geometry(K_uu, cons, X)
            opts = {k: _stage(v) for k, v in self.opts.items() if k != "aggregate"}
            # pyamg counts max_coarse in block rows (B.shape[1] DOFs each on coarse levels)
            opts["max_coarse"] = max(1, int(opts.get("max_coarse", 300)) // B.shape[1])
            self.ml = pyamg.smoothed_aggregation_solver(K_uu, B=B, aggregate=aggregate, **opts)
            # pyamg leaves coarse A and P, R as BSR (blocks of B's width): its BSR Gauss-Seidel
            # and BSR products are 2-6x slower per nonzero than CSR here; point GS on CSR instead
            for lv in self.ml.levels:
                for attr in ("A", "P", "R"):
                    M = getattr(lv, attr, None)
                    if M is not None and M.format != "csr":
                        setattr(lv, attr, sp.csr_matrix(M))
        self.timings["setup"] += time.perf_counter() - t0
        return time.perf_counter() - t0

    def vcycle(self, b):
        """One V-cycle from a zero guess (no residual norms, unlike ``ml.solve``)."""
        return self._cycle(0, np.asarray(b, dtype=float))

    def _cycle(self, lvl, b):
        levels = self.ml.levels
        if len(levels) == 1:  # small enough for the coarse solver alone
            return self.ml.coarse_solver(levels[0].A, b)
        L = levels[lvl]
        x = np.zeros_like(b)
        L.presmoother(L.A, x, b)
        bc = L.R @ (b - L.A @ x)
        if lvl == len(levels) - 2:
            xc = self.ml.coarse_solver(levels[-1].A, bc)
        else:
            xc = self._cycle(lvl + 1, bc)
        x += L.P @ xc
        L.postsmoother(L.A, x, b)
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
        KZ = A.K_um.T @ Z
        S = A.K_mm - KZ - KZ.T + Z.T @ (A.K_uu @ Z)
        S_inv = np.linalg.inv(S)

        def apply(r):
            yu = self.vcycle(r[:n_u])
            ym = S_inv @ (r[n_u:] - A.K_um.T @ yu)
            return np.concatenate([yu - Z @ ym, ym])

        return apply

    def solve(self, K, cons, rhs, rtol=1e-8, indefinite_ok=True):
        """``indefinite_ok=False``: return at once with status 'indefinite' when CG meets
        negative curvature (no GMRES or direct fallback; the caller cuts the load step)."""
        t0 = time.perf_counter()
        A = _Bordered(*reduce_blocks(K, cons))
        t1 = time.perf_counter()
        self.timings["reduce"] += t1 - t0
        setup = self.setup(A.K_uu, cons)
        t2 = time.perf_counter()
        prec = self.preconditioner(A)
        x, it, hist, status = pcg(A.matvec, rhs, prec, rtol, self.maxiter)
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


def make_linear_solver(kind: str, amg: dict | None = None, maxiter: int = 500, reuse: bool = True,
                       points=None, nullspace: str = "translations"):
    """Factory: ``"amg"`` (AMG-CG) or ``"direct"`` (SuperLU). ``points``: mesh node coordinates
    for geometric aggregation and rigid-body modes (without them, algebraic aggregation);
    ``nullspace``: AMG's near-nullspace, "translations" or "rigid" (:class:`AMGSolver`)."""
    if kind == "direct":
        return DirectSolver()
    if kind == "amg":
        return AMGSolver(amg, maxiter=maxiter, reuse=reuse, points=points, nullspace=nullspace)
    raise ValueError(f"linear solver must be 'amg' or 'direct', got {kind!r}")
