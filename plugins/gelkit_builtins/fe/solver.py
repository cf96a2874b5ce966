"""``hex-fe``: the paper's finite-element unit cell (section 4, Eq. 15-22) as a solver plugin.

A swollen gel around a rigid fiber (or an elastic one bonded to it, geometry ``fiber`` =
{kind = ...}: :mod:`gelkit_builtins.fe.bonded`) in a periodic cell is contracted by moving the stimulus
along ``problem.stimulus_path``; the result carries alpha_perp = D'/D, alpha_par = L'/L and
A = alpha_par/alpha_perp per accepted step. The material comes from the problem's mixing model
(any :class:`gelkit.interfaces.MixingModel`, so the PEO model runs with T as its stimulus).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, InstanceOf, PlainSerializer, field_validator

from gelkit.errors import ConvergenceError
from gelkit.interfaces import CellProblem, SolveResult
from gelkit.schema import StrictModel
from gelkit_builtins.fe.amg import DEFAULT_AMG
from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.constraints import constraints_for
from gelkit_builtins.fe.linear_solvers import make_linear_solver
from gelkit_builtins.fe.linsolve import LinearSolver
from gelkit_builtins.fe.material import GelMaterial
from gelkit_builtins.fe.newton import Newton, NewtonOptions


#: "auto" linear solver: direct up to this many unknowns on 3-D cells, per element (nodes per cell).
#: Set from whole runs of the capped l/d = 20 cell, process CPU time of direct against AMG-CG with
#: the hierarchy kept for the run (bench/bench_auto.py; its figures are in the README's generated
#: "direct against AMG-CG on whole runs" table). hex8: AMG wins from a few thousand unknowns on.
#: hex27: SuperLU won on every mesh measured, up to the largest (about 27k unknowns); above that it
#: is not measured, and SuperLU's fill (memory) grows faster than AMG's hierarchy. Since the
#: stability check factorises the tangent anyway up to STABILITY_MAX_DOFS, a direct solve shares
#: that factorisation, which AMG cannot.
AUTO_DIRECT_MAX_DOFS = {8: 2_000, 27: 30_000}
#: "auto" takes PARDISO (the gelkit[pardiso] extra, fe/pardiso.py) for its direct solves where it
#: is installed and the cell has at least this many unknowns (per element, nodes per cell, and
#: "through" for through-fiber cells; absent: never). Set from whole runs, direct against pardiso in
#: the same invocation of bench/bench_direct.py --runs, single-threaded, process CPU time: capped
#: l/d = 20 hex27 cells 1.6-1.8x less with PARDISO at 6,588 and 10,068 unknowns (the shipped Fig. 7
#: mesh), a tie at 1,298; the shipped Fig. 6 cells (bench/bench_fig6_cost.py, whole points with
#: their companions, variants auto and pardiso in one invocation) less from 1,852 unknowns on,
#: about 2x at 4,932 (the size of most of its refine searches' points); hex8 a tie at 838 (above
#: 2,000 "auto" takes AMG there); through-fiber
#: (z-invariant) cells 0.99-1.17x from 400 to 6,592 unknowns, within the machine's noise: not taken.
#: The factorisation alone of the Fig. 7 and Fig. 6 (D/d = 10, 23k unknowns) tangents was 4.6-8.8x
#: faster with the analysis kept (bench/bench_direct.py)
AUTO_PARDISO_MIN_DOFS: dict = {27: 1_800}
#: ... and above AUTO_DIRECT_MAX_DOFS (where "auto" would take AMG-CG), PARDISO up to this many
#: unknowns where it is installed (per element; absent: AMG-CG there): the Fig. 6 case's cell at
#: L/l = 1.1 on refine 3 (bench/bench_fig6_cost.py, variants auto and pardiso, whole points with
#: their companions) took about 7x less CPU time with PARDISO than with AMG-CG at D/d = 6 (33,270
#: unknowns) and 4.5x less at D/d = 8 (56,550), most of it the stability checks (exact inertia from
#: PARDISO's factorisation against LOBPCG); larger cells are not measured
AUTO_PARDISO_MAX_DOFS: dict = {27: 57_000}
#: ... and up to this many on quasi-2-D through-fiber cells (one element layer along z): whole runs
#: of the D/d = 3 cell (hex27, 0.3k-5.8k unknowns) and single solves of a final-state tangent
#: (hex8 13k, hex27 23k) were all faster direct, the break-even extrapolated beyond this
#: (bench/bench_auto.py)
AUTO_DIRECT_MAX_DOFS_THROUGH = 50_000
#: p_multigrid = "auto": hex27 -> hex8 first coarsening for elastic (meshed) fibers only. Measured on
#: whole runs of the capped l/d = 20 cell, hex27 level 0 (8.6k unknowns), neo-Hookean fiber at
#: contrast 1e3, AMG-CG with the hierarchy kept for the run: less CPU time (slightly more CG
#: iterations, cheaper set-ups of the hierarchies; same A to 1e-12); on rigid fibers it needs more
#: CG iterations for no net gain
#: (bench/bench_elastic_fiber.py --element hex27, bench/bench_fe.py)
PMG_ELASTIC = True
#: check_stability counts the negative eigenvalues of an exact factorisation of the reduced tangent
#: on cells up to this many unknowns (3-D, through-fiber), and estimates the smallest eigenvalue with
#: AMG-preconditioned LOBPCG above. The 3-D limit is set from whole runs of the capped l/d = 20
#: cell (hex27 Q2/P1, refine 2 and 3 of the n_arc = 1 layout, AMG-CG for Newton): the exact check
#: took less CPU time than LOBPCG at both sizes, with the same verdicts
STABILITY_MAX_DOFS = (25_000, 50_000)

#: a pyamg stage: a name, [name, {options}], or a list of those (one per level)
Option = str | int | float | bool
Stage = str | tuple[str, dict[str, Option]] | list[str | tuple[str, dict[str, Option]]]

#: the stage names of pyamg's smoothed_aggregation_solver (pyamg 5) that work without extra
#: input (no "predefined" C or AggOp), plus gelkit's own "geometric" aggregation
_RELAX = ("gauss_seidel", "jacobi", "schwarz", "strength_based_schwarz", "block_jacobi",
          "block_gauss_seidel", "richardson", "sor", "chebyshev", "jacobi_ne", "gauss_seidel_ne",
          "gauss_seidel_nr", "gmres", "cg")
AMG_STAGE_NAMES = {
    "strength": ("symmetric", "classical", "distance", "ode", "evolution", "energy_based",
                 "algebraic_distance", "affinity"),
    "aggregate": ("geometric", "standard", "naive", "lloyd", "balanced lloyd", "metis", "pairwise"),
    "smooth": ("jacobi", "richardson", "energy"),
    "presmoother": _RELAX,
    "postsmoother": _RELAX,
    "coarse_solver": ("pinv", "pinv2", "lu", "cholesky", "splu", "bicg", "bicgstab", "cg", "cgs",
                      "gmres", "qmr", "minres", "gauss_seidel", "jacobi", "block_gauss_seidel",
                      "schwarz", "block_jacobi", "richardson", "sor", "chebyshev", "jacobi_ne",
                      "gauss_seidel_ne", "gauss_seidel_nr"),
}


class AMGParams(StrictModel):
    """pyamg ``smoothed_aggregation_solver`` options, each stage as ``name`` or ``[name, {opts}]``."""

    strength: Stage = DEFAULT_AMG["strength"]
    """strength of connection (default: symmetric with theta = 0)"""
    aggregate: Stage = DEFAULT_AMG["aggregate"]
    smooth: Stage = DEFAULT_AMG["smooth"]
    """prolongation smoother (default: jacobi, omega = 4/3)"""
    presmoother: Stage = DEFAULT_AMG["presmoother"]
    postsmoother: Stage = DEFAULT_AMG["postsmoother"]
    max_coarse: int = Field(DEFAULT_AMG["max_coarse"], ge=1, le=100_000)
    coarse_solver: Stage = DEFAULT_AMG["coarse_solver"]
    max_levels: int = Field(DEFAULT_AMG["max_levels"], ge=1, le=50)
    precision: Literal["double", "single"] = DEFAULT_AMG["precision"]
    """the V-cycle's arithmetic: double, or single (float32 operators, transfers and smoothing
    inside float64 CG: less memory traffic per V-cycle; fe/amg.py, bench/bench_amg_scaling.py)"""
    p_multigrid: bool | Literal["auto"] = "auto"
    """hex27 only: coarsen first to the hex8 operator on the same vertices, then smoothed
    aggregation (fe/p_multigrid.py; bench/bench_amg.py measures it); auto: on for an elastic
    (meshed) fiber, off for a rigid one (measured: fe/solver.py, PMG_ELASTIC)"""

    @field_validator(*AMG_STAGE_NAMES)
    @classmethod
    def _known_stage(cls, v, info):
        kind, allowed = info.field_name, AMG_STAGE_NAMES[info.field_name]
        if isinstance(v, list) and not v:
            raise ValueError(f"{kind} needs a stage name or a list of stages (one per level)")
        if kind == "coarse_solver" and isinstance(v, list):
            raise ValueError("coarse_solver is one solver (of the coarsest level): a name or "
                             f"[name, {{options}}], not a list of {len(v)}")
        for stage in (v if isinstance(v, list) else [v]):
            name, opts = (stage, {}) if isinstance(stage, str) else stage
            if name not in allowed:
                raise ValueError(f"unknown pyamg {kind} {name!r}; allowed: " + ", ".join(allowed))
            known = None if stage == DEFAULT_AMG[kind] else _stage_options(kind, name)
            unknown = sorted(set(opts) - known) if known is not None else []
            if unknown:
                raise ValueError(f"{kind} {name!r} has no option {', '.join(map(repr, unknown))}; its "
                                 f"options: {', '.join(sorted(known)) or 'none'}")
        return v


def _stage_options(kind: str, name: str) -> set[str] | None:
    """The keyword options of a pyamg stage (from the signature of the pyamg or scipy function
    that sets it up, as pyamg's coarse_grid_solver calls it for a coarse solver), or None where
    they are not known (a function taking **kwargs)."""
    import importlib

    if kind == "aggregate" and name == "geometric":
        return {"beta"}  # gelkit's own (geometric_aggregation.geometric_aggregates)
    if kind == "coarse_solver":
        krylov = importlib.import_module("pyamg.krylov")
        where = {"pinv": ("scipy.linalg", "pinv"), "pinv2": ("scipy.linalg", "pinv"),
                 "lu": ("scipy.linalg", "lu_factor"), "cholesky": ("scipy.linalg", "cho_factor"),
                 "splu": ("scipy.sparse.linalg", "splu")}.get(name) or (
            ("pyamg.krylov" if hasattr(krylov, name) else "scipy.sparse.linalg", name)
            if name in ("bicg", "bicgstab", "cg", "cgs", "gmres", "qmr", "minres")
            else ("pyamg.relaxation.smoothing", f"setup_{name}"))
        return _keywords(getattr(importlib.import_module(where[0]), where[1], None))
    where = {"strength": ("pyamg.strength", {"algebraic_distance": "algebraic_distance",
                                             "affinity": "affinity_distance"}.get(name, f"{name}_strength_of_connection")),
             "aggregate": ("pyamg.aggregation.aggregate", f"{name.replace(' ', '_')}_aggregation"),
             "smooth": ("pyamg.aggregation.smooth", f"{name}_prolongation_smoother"),
             "presmoother": ("pyamg.relaxation.smoothing", f"setup_{name}"),
             "postsmoother": ("pyamg.relaxation.smoothing", f"setup_{name}")}.get(kind)
    return _keywords(getattr(importlib.import_module(where[0]), where[1], None) if where else None)


def _keywords(fn) -> set[str] | None:
    """The keyword options (parameters with a default) of ``fn``; None if unknown."""
    import inspect

    if fn is None:
        return None
    params = inspect.signature(fn).parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    return {p.name for p in params if p.default is not inspect.Parameter.empty}


class HexFESolver:
    """Hexahedral FE solver of the fiber-cell contraction (hex8 Q1/P0 or full, hex27 full)."""

    #: the ``gelkit[fe]`` extra: AMG, VTU/PVD output, other formats (checked when a case loads)
    requires_modules: ClassVar[tuple[str, ...]] = ("pyamg", "meshio")   # VTU output needs no vtk

    class Params(StrictModel):
        """Solver section of a case file."""

        tol: float = Field(1e-10, gt=0, lt=1)
        """Newton tolerance on ||T^T f|| / (mu ||int |grad N| dV||), mu = nv_vm phi0^(1/3)"""
        max_newton: int = Field(25, ge=1, le=1000)
        """Newton iterations per step before the step is cut back"""
        initial_substeps: int = Field(10, ge=1, le=100_000)
        """initial number of load steps from the initial to the final stimulus"""
        growth: float = Field(1.5, ge=1.0, le=10.0)
        """step growth after an easy step"""
        max_cutbacks: int = Field(12, ge=0, le=50)
        """consecutive halvings of a failing step before giving up"""
        linear: Literal["auto", "amg", "direct", "pardiso"] | Annotated[InstanceOf[LinearSolver], PlainSerializer(repr)] = "auto"
        """linear solver: AMG-CG, SciPy SuperLU, MKL PARDISO (the gelkit[pardiso] extra, fe/pardiso.py),
        or auto (direct on small or through-fiber cells, see AUTO_DIRECT_MAX_DOFS; PARDISO for it where
        installed and measured faster, AUTO_PARDISO_MIN_DOFS, and instead of AMG-CG on capped hex27
        cells up to AUTO_PARDISO_MAX_DOFS); from Python also a LinearSolver object
        (fe/linsolve.py), used as given"""
        amg: AMGParams = AMGParams()

        @field_validator("linear")
        @classmethod
        def _pardiso_installed(cls, v):
            if isinstance(v, str) and v == "pardiso":
                from gelkit_builtins.fe.pardiso import missing

                why = missing()
                if why:
                    raise ValueError(f"linear = \"pardiso\" {why}")
            return v

        krylov_maxiter: int = Field(500, ge=1, le=100_000)
        reuse_hierarchy: bool | Literal["step", "run"] = "run"
        """keep the AMG coarse levels for the whole run, rebuilt only when CG iterations per decade of
        residual grow 1.5x ("run"), or for a load step's later Newton iterations (true or "step"); false:
        a new hierarchy every solve (bench/bench_fe.py compares them)"""
        formulation: Literal["auto", "mixed", "full"] = "auto"
        """mixed (locking-free: Q1/P0 on hex8, Q2/P1-disc on hex27), full integration, or auto:
        mixed on hex8, full on hex27 (Q2/P1 lets single Gauss points collapse, J -> 0, in the
        0.25 nm gel layer of a through-fiber cell at D/d = 1.05; choose it for capped cells, where
        full hex27 locks: convergence_fig7_ld20.toml)"""
        chunk: int | None = Field(None, ge=1, le=1_000_000)
        """cells per vectorised assembly block (memory bound); default automatic"""
        forcing_max: float = Field(1e-4, gt=0, lt=1)
        """largest relative residual of an AMG-CG solve in a Newton iteration (inexact Newton:
        each solve goes to min(forcing_max, max(|R|, 0.1 tol / |R|)), with |R| the relative Newton
        residual: eta ~ |R| keeps Newton quadratic, and 0.1 tol / |R| keeps the last solve accurate
        enough; on the capped hex27 cell fewer CG iterations than 0.1 tol / |R| alone)"""
        fail_fast: bool = True
        """cut a grown load step back at once when its predictor is outside Newton's basin (an
        indefinite tangent in the first iteration, or a line-search step below 1/4), instead of
        damped Newton (NewtonOptions.fail_fast)"""
        check_stability: bool = True
        """check every converged step for stability (the reduced tangent positive definite): the
        inertia of an exact factorisation on cells up to STABILITY_MAX_DOFS unknowns, an
        AMG-preconditioned LOBPCG estimate of the smallest eigenvalue above. The CSV's ``stability`` column says "stable", "unstable" or "not checked" per step;
        false skips the check ("not checked")"""
        on_unstable: Literal["warn", "stop", "perturb"] = "warn"
        """what an unstable step does: warn (continue along the unstable branch, mark the steps and
        warn naming the stimulus where stability was lost), stop (fail there, keeping the stable
        steps), perturb (push along the unstable mode and follow the lower-energy stable branch)"""
        line_search: Literal["energy", "residual"] = "energy"
        """Newton line search: Armijo on the total energy from the fraction-to-boundary step, or
        the older residual-norm backtracking"""
        shorten_predictor: bool = False
        """energy line search: a secant predictor that would take some Gauss point past the
        fraction-to-boundary limit is shortened to that length (true) instead of dropped, the step
        then starting from the last converged state (false; bench/bench_stepping.py: on the
        thin-end-gap cells with hex27 Q2/P1 the shortened predictor collapses single Gauss points,
        costing Newton iterations and cut-backs; on hex8 it saves some)"""
        predictor: Literal["secant", "quadratic"] = "secant"
        """the start of a load step: extrapolated from the last two accepted states (secant) or
        the last three (quadratic, the secant for the second step); either is dropped where it
        is inadmissible (shorten_predictor)"""
        max_step_krylov: int = Field(2000, ge=1, le=10_000_000)
        """Krylov iterations a load step may use before it is cut back"""
        max_step_line_search_cuts: int = Field(40, ge=1, le=10_000)
        """line-search cuts a load step may use before it is cut back"""
        output_part: Literal["eighth", "whole"] | None = None
        """cell written to the VTU/PVD files: None the solved mesh; "whole" an eighth-cell solution
        mirrored onto the whole cell (vectors and tensors reflected); "eighth" the eighth
        x, y, z >= 0 of a whole-cell solution"""
        reduction: Literal["auto", "none"] = "auto"
        """auto: a cell whose rigid fiber runs through it (every cell a vertical prism) is solved
        as its z-invariant problem (fe/zinvariant.py: u_x, u_y independent of z, u_z given by the
        stretch the fiber holds; one node layer of unknowns, one Gauss point along z), exact on
        such a cell; its stability check covers the z-invariant perturbations only. none: the
        full 3-D problem (run.json ``mesh.reduction`` says which ran and why)"""
        formats: list[Literal["xdmf", "msh"]] = []
        """the field series again through meshio when the run ends: "xdmf" (NAME.xdmf + NAME.h5,
        every step), "msh" (Gmsh 4.1, the final step)"""

    def __init__(self, params: "HexFESolver.Params | None" = None):
        self.params = params or self.Params()
        self.hooks: dict[str, list] = {"before_step": [], "after_iteration": [], "after_step": []}

    #: peak bytes per entry of the element matrices (the CSR pattern set-up holds rows, cols and
    #: the entry map of every cell at once) and per unknown (vectors, AMG hierarchy, factor):
    #: 88 MB measured at the peak of a hex8 level-1 capped cell (2112 cells, 6.6k unknowns)
    #: against 105 MB estimated
    BYTES_PER_MATRIX_ENTRY = 64
    BYTES_PER_UNKNOWN = 4096

    def estimate(self, mesh: dict) -> dict:
        """Unknowns and peak memory of a solve on a mesh of ``mesh["cells"]`` cells and
        ``mesh["points"]`` nodes (:meth:`GeometryGenerator.estimate`), nothing built."""
        unknowns = 3 * mesh["points"]
        entries = mesh["cells"] * (3 * mesh["nodes_per_cell"]) ** 2
        return {"unknowns": unknowns,
                "bytes": entries * self.BYTES_PER_MATRIX_ENTRY + unknowns * self.BYTES_PER_UNKNOWN}

    def unknowns_of(self, mesh) -> int:
        """Unknowns this solver solves on the built ``mesh`` before its constraints' ties: 3 per
        node off a rigid fiber, or 3 per node column when the z-invariant reduction applies (the
        reduction of :meth:`build`), so a size check counts what will be solved."""
        from gelkit_builtins.fe.zinvariant import reduction_for

        held = np.zeros(mesh.n_points, dtype=bool)
        if mesh.info.get("fiber_material", "rigid") == "rigid":
            held[np.asarray(mesh.point_sets.get("fiber", ()), dtype=np.int64)] = True
        columns, _why = reduction_for(mesh, self.params.reduction, mesh.info.get("fiber_material", "rigid"),
                                      self.params.amg.p_multigrid)
        if columns is None:
            return 3 * int((~held).sum())
        return 3 * len(np.unique(columns.rep[~held]))

    def add_hook(self, name: str, fn):
        """Attach ``fn`` to a lifecycle event: before_step(t, s), after_iteration(info),
        after_step(record, u, state) where state has the assembler and constraints."""
        if name not in self.hooks:
            raise ValueError(f"unknown hook {name!r}; choose from {sorted(self.hooks)}")
        self.hooks[name].append(fn)

    # ------------------------------------------------------------------ pieces
    def material(self, problem: CellProblem) -> GelMaterial:
        from gelkit_builtins.theory.network import GaussianNetwork

        mat = GelMaterial(problem.mixing, GaussianNetwork(problem.nv_vm), problem.phi0)
        mat.check_split()
        return mat

    def assembler(self, mesh, mat, columns=None, stretch_z: float = 0.0):
        """(assembler, mesh for the constraints). A rigid fiber (``mesh.info['fiber_material']``
        "rigid" or absent) is the gel's boundary: its nodes are held. An elastic fiber is meshed
        (cell set ``fiber_body``) and bonded: :class:`BondedAssembler`, fiber nodes free.
        ``columns`` (:func:`gelkit_builtins.fe.zinvariant.prism_columns`): the z-invariant
        assembler of a through cell, with F_zz = 1 + ``stretch_z``."""
        p = self.params
        formulation = resolve_formulation(p.formulation, mesh.nodes_per_cell)
        fiber = mesh.info.get("fiber_material", "rigid")
        if columns is not None:
            from gelkit_builtins.fe.zinvariant import ZInvariantAssembler

            return ZInvariantAssembler(mesh, mat, columns, stretch_z, formulation, chunk=p.chunk), mesh
        if fiber == "rigid":
            return Assembler(mesh, mat, formulation, chunk=p.chunk), mesh
        from gelkit_builtins.fe.bonded import BondedAssembler
        from gelkit_builtins.fe.fiber_material import build_material

        asm = BondedAssembler(mesh, mat, build_material(fiber), formulation, chunk=p.chunk)
        free = {k: v for k, v in mesh.point_sets.items() if k != "fiber"}
        return asm, replace(mesh, point_sets=free)

    @staticmethod
    def prestretch_state(material, s0, lam_par):
        """Homogeneous state at stimulus s0 with stretch lam_par along z (from the reference)
        and free transverse stretch: returns diag(l_perp, l_perp, lam_par)."""
        from scipy.optimize import brentq

        def sxx(l):
            F = np.diag([l, l, lam_par])[:, :, None]
            return float(material.cauchy(F, s0)[0, 0, 0])

        lo = (material.phi0 / lam_par) ** 0.5 * (1 + 1e-12)  # J = l^2 lam_par > phi0 (not dry)
        hi = max(1.0, 2.0 * lo)  # a strong compression (lam_par < phi0) needs l_perp > 1
        while sxx(hi) < 0:
            hi *= 1.5
        return np.array([brentq(sxx, lo, hi, xtol=1e-15, rtol=1e-15), 0, lam_par])[[0, 0, 2]]

    def build(self, problem: CellProblem):
        """(assembler, constraints, linear solver, newton, reference stretches)."""
        p = self.params
        mesh = problem.mesh
        mat = self.material(problem)
        s0 = problem.stimulus_path[0]
        lam_g = np.ones(3)
        if problem.lam_par is not None and problem.lam_par != 1.0:
            lam_g = self.prestretch_state(mat, s0, problem.lam_par)
        columns = self._reduction(mesh)
        cons = None
        if columns is not None:   # rigid fiber: the constraints are the mesh's own
            from gelkit_builtins.fe.zinvariant import tie_constraints

            try:
                cons = tie_constraints(constraints_for(mesh, np.diag(lam_g - 1.0),
                                                       fix_par=problem.lam_par is not None), columns)
            except ValueError as exc:   # a column constrained unevenly: the 3-D problem
                columns, self.reduction = None, {"kind": "none", "reason": str(exc)}
        asm, cons_mesh = self.assembler(mesh, mat, columns, lam_g[2] - 1.0)
        if cons is None:
            cons = constraints_for(cons_mesh, np.diag(lam_g - 1.0), fix_par=problem.lam_par is not None)
        if cons_mesh is not mesh:   # an elastic fiber is bonded to the prestretched gel, stress-free there
            asm.fiber.prestretch(lam_g)
        kind = p.linear
        through = mesh.info.get("fiber") == "through"
        limit = AUTO_DIRECT_MAX_DOFS_THROUGH if through else AUTO_DIRECT_MAX_DOFS[mesh.cells.shape[1]]
        self.linear_choice = {"requested": kind if isinstance(kind, str) else "object"}
        if isinstance(kind, str) and kind == "auto":
            kind = "direct" if cons.n_q <= limit else "amg"
            self.linear_choice.update(chosen=kind, unknowns=int(cons.n_q), direct_max_unknowns=limit, reason=(
                f"{cons.n_q} unknowns {'<=' if kind == 'direct' else '>'} {limit}, the measured break-even of "
                f"SuperLU and AMG-CG on {'through-fiber' if through else f'3-D hex{mesh.cells.shape[1]}'} cells"))
            if kind == "direct":
                kind = self._auto_pardiso(cons.n_q, through, mesh.cells.shape[1])
            elif not through:
                kind = self._auto_large_pardiso(cons.n_q, mesh.cells.shape[1])
        amg = {k: v for k, v in p.amg.model_dump().items()}
        if amg["p_multigrid"] == "auto":
            amg["p_multigrid"] = PMG_ELASTIC and cons_mesh is not mesh
        # an elastic fiber: AMG gets the rotations too (bench/bench_elastic_fiber.py, capped l/d = 20
        # cell, hex8 level 1: 28-35 CG iterations per Newton iteration from c = 1 to 1e6, against
        # 34-40 with the translations alone)
        lin = make_linear_solver(kind, amg, maxiter=p.krylov_maxiter, reuse=p.reuse_hierarchy,
                                 points=mesh.points, cells=mesh.cells,
                                 nullspace="translations" if cons_mesh is mesh else "rigid")
        opts = NewtonOptions(tol=p.tol, max_iter=p.max_newton, initial_substeps=p.initial_substeps,
                             growth=p.growth, max_cutbacks=p.max_cutbacks,
                             stability="auto" if p.check_stability else "off", stability_max_dofs=STABILITY_MAX_DOFS[through],
                             on_unstable=p.on_unstable, line_search=p.line_search,
                             shorten_predictor=p.shorten_predictor,
                             predictor_order=2 if p.predictor == "quadratic" else 1,
                             max_step_krylov=p.max_step_krylov,
                             max_step_line_search_cuts=p.max_step_line_search_cuts,
                             forcing_max=p.forcing_max, fail_fast=p.fail_fast)
        newton = Newton(asm, cons, lin, opts, stimulus_name=getattr(problem.mixing, "stimulus", "stimulus"))
        return asm, cons, lin, newton, lam_g

    def _auto_pardiso(self, n_q: int, through: bool, nodes: int) -> str:
        """"auto" chose a direct solver: "pardiso" where it is installed and measured faster than
        SuperLU (AUTO_PARDISO_MIN_DOFS), else "direct"; ``linear_choice`` says which and why."""
        lo = AUTO_PARDISO_MIN_DOFS.get("through" if through else nodes)
        choice, cells = self.linear_choice, "through-fiber" if through else f"3-D hex{nodes}"
        if lo is None or n_q < lo:
            choice["direct_solver"] = (f"SuperLU: PARDISO is not measured faster on {cells} "
                                       f"cells of {n_q} unknowns" + ("" if lo is None else f" (only from {lo})"))
            return "direct"
        return self._pardiso_if_installed(
            "direct", f"SuperLU: PARDISO would be faster from {lo} unknowns here",
            f"PARDISO: installed, and measured faster than SuperLU on {cells} cells from {lo} unknowns ({n_q} here)")

    def _auto_large_pardiso(self, n_q: int, nodes: int) -> str:
        """"auto" chose AMG-CG above the SuperLU limit: "pardiso" instead where it is installed and
        the cell is within the size it was measured faster than AMG-CG (AUTO_PARDISO_MAX_DOFS)."""
        hi = AUTO_PARDISO_MAX_DOFS.get(nodes)
        if hi is None or n_q > hi:
            return "amg"
        return self._pardiso_if_installed(
            "amg", f"none: PARDISO would be faster than AMG-CG on 3-D hex{nodes} cells up to {hi} unknowns "
                   f"({n_q} here)",
            f"PARDISO: installed, and measured faster than AMG-CG on 3-D hex{nodes} cells up to {hi} unknowns "
            f"({n_q} here; SuperLU only up to {AUTO_DIRECT_MAX_DOFS[nodes]})")

    def _pardiso_if_installed(self, otherwise: str, would: str, taken: str) -> str:
        """"pardiso" where pypardiso is installed (``linear_choice`` says ``taken``), else
        ``otherwise`` (it says ``would`` and what is missing)."""
        from gelkit_builtins.fe.pardiso import missing

        why = missing()
        if why:
            self.linear_choice["direct_solver"] = f"{would} but {why}"
            return otherwise
        self.linear_choice.update(chosen="pardiso", direct_solver=taken)
        return "pardiso"

    def _reduction(self, mesh):
        """The node columns of a through cell solved as its z-invariant problem (None: the full
        3-D problem); ``self.reduction`` records which and why (run.json ``mesh.reduction``)."""
        from gelkit_builtins.fe.zinvariant import STABILITY_COVERS, reduction_for

        columns, why = reduction_for(mesh, self.params.reduction, mesh.info.get("fiber_material", "rigid"),
                                     self.params.amg.p_multigrid)
        self.reduction = {"kind": "z-invariant" if columns is not None else "none", "reason": why}
        if columns is not None:
            self.reduction["stability_covers"] = STABILITY_COVERS
        return columns

    # ------------------------------------------------------------------ solve
    def solve(self, problem: CellProblem, run=None) -> SolveResult:
        t_start = time.perf_counter()
        asm, cons, lin, newton, lam_g = self.build(problem)
        s_i, s_f = map(float, problem.stimulus_path)
        stimulus = lambda t: s_i + t * (s_f - s_i)  # noqa: E731
        state = {"assembler": asm, "constraints": cons, "problem": problem}
        phi0 = problem.phi0
        counters = newton.counters
        prev = {"newton": 0, "krylov": 0}

        def record(t, s, q, u, hist, dt):
            lam = cons.stretches(u)
            alpha = lam / lam_g
            Jc = asm.cell_fields(u, s)["J"]
            mean_phi = phi0 * asm.volume / float((Jc * asm.V_c).sum())
            n_new, k_new = counters["newton"] - prev["newton"], counters["krylov"] - prev["krylov"]
            prev.update(newton=counters["newton"], krylov=counters["krylov"])
            return {"step": len(records), "t": float(t), "stimulus": float(s),
                    "alpha_perp": float(alpha[0]), "alpha_perp_y": float(alpha[1]), "alpha_par": float(alpha[2]),
                    "A": float(alpha[2] / alpha[0]), "mean_phi": mean_phi,
                    "newton_iterations": int(n_new), "krylov_iterations": int(k_new),
                    "residual": float(hist["residual"][-1]), "time": float(dt),
                    **hist["stability"].row()}

        records: list = []

        def rec_and_keep(*a):
            r = record(*a)
            records.append(r)
            return r

        for name in ("before_step", "after_iteration"):
            newton.hooks[name].extend(self.hooks[name])
        newton.hooks["after_step"].extend(lambda rec, u, fn=fn: fn(rec, u, state) for fn in self.hooks["after_step"])
        writer = None
        if run is not None:
            from gelkit_builtins.fe.output import FEOutput

            steps_out = problem.options.get("output_steps", "all" if problem.options.get("vtu", True) else "none")
            out_kw = dict(model=problem.mixing, nv_vm=problem.nv_vm, output_part=self.params.output_part,
                          formats=self.params.formats)
            writer = FEOutput.for_run(run, problem.mesh, name=problem.options.get("name", "cell"),
                                     vtu=steps_out == "all", **out_kw)
            newton.hooks["after_step"].append(lambda rec, u: writer.after_step(rec, u, state))
        try:
            newton.run(stimulus, record=rec_and_keep)
            if writer is not None and steps_out == "last":  # the final state's VTU, the CSV rewritten unchanged
                final = FEOutput.for_run(run, problem.mesh, name=writer.name, vtu=True, **out_kw)
                final.rows = writer.rows[:-1]
                final.after_step(records[-1], cons.expand(newton.last_q), state)
                writer = final  # its finish() converts the series it wrote (formats)
        except ConvergenceError as e:
            e.history["stats"] = self._stats(asm, cons, lin, newton, t_start)
            e.history["steps"] = list(records)
            if writer is not None:
                writer.finish(self._stats(asm, cons, lin, newton, t_start), records)
            raise
        u = cons.expand(newton.last_q)
        stats = self._stats(asm, cons, lin, newton, t_start)
        fields = {"displacement": u.reshape(-1, 3), **asm.cell_fields(u, s_f)}
        if writer is not None:
            writer.finish(stats, records)
        return SolveResult(steps=records, fields=fields, stats=stats)

    def _stats(self, asm, cons, lin, newton, t_start):
        mesh = asm.mesh
        tm = asm.timings
        lt = lin.timings
        return {
            "mesh": {"n_points": mesh.n_points, "n_cells": mesh.n_cells, "element": asm.element.name,
                     "formulation": asm.formulation, "n_dof": asm.n_dof, "n_unknowns": cons.n_q,
                     "n_macro": cons.n_m, "constraints": cons.kind, "nnz": int(asm.nnz),
                     "reduction": dict(getattr(self, "reduction", {"kind": "none", "reason": ""})),
                     "part": mesh.info.get("part"), "fiber": mesh.info.get("fiber"),
                     "fiber_material": mesh.info.get("fiber_material", "rigid")},
            "linear_solver": lin.name,
            "linear": {**(lin.describe() if hasattr(lin, "describe") else {"repr": repr(lin)}),
                       **getattr(self, "linear_choice", {})},
            "timings": {"assembly": tm["tangent"] + tm["residual"], "tangent": tm["tangent"],
                        "residual": tm["residual"], "pattern_setup": asm.setup_time,
                        "amg_setup": lt.get("setup", 0.0) if lin.name == "amg" else 0.0,
                        "reduce": lt.get("reduce", 0.0), "factorisation_setup": lt["setup"] if lin.name in ("direct", "pardiso") else 0.0,
                        "krylov": lt["solve"] if lin.name == "amg" else 0.0,
                        "linear_solve": lt["solve"], "total": time.perf_counter() - t_start},
            "iterations": {**newton.counters, "n_tangents": tm["n_tangent"], "n_residuals": tm["n_residual"]},
            "stability": stability_summary(newton),
        }


def stability_summary(newton) -> dict:
    """run.json's account of the stability checks: steps per verdict, where the path lost
    stability (None if no checked step was unstable), the "perturb" reports. Only checks that
    were made are counted: a run with the check off has only "not checked" steps."""
    counts = {k: newton.stability_counts.get(k, 0) for k in ("stable", "unstable", "not checked")}
    lost = newton.stability_lost
    out = {"steps": counts, "on_unstable": newton.opt.on_unstable, "cost": dict(newton.stability_cost),
           "lost": None if lost is None else {k: v for k, v in lost.items()}}
    if newton.perturbed:
        out["perturbed"] = newton.perturbed
    return out


def resolve_formulation(formulation: str, nodes_per_cell: int) -> str:
    """"auto" -> "mixed" on hex8, "full" on hex27; "mixed" and "full" stay."""
    if formulation != "auto":
        return formulation
    return "mixed" if nodes_per_cell == 8 else "full"
