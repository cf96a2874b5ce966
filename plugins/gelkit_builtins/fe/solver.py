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
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from gelkit.errors import ConvergenceError
from gelkit.interfaces import CellProblem, SolveResult
from gelkit.schema import StrictModel
from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.constraints import constraints_for
from gelkit_builtins.fe.linsolve import DEFAULT_AMG, make_linear_solver
from gelkit_builtins.fe.material import GelMaterial
from gelkit_builtins.fe.newton import Newton, NewtonOptions

Stage = str | tuple[str, dict[str, Any]]

#: "auto" linear solver: direct up to this many unknowns on 3-D cells (bench/bench_amg.py --direct,
#: one solve of a first-step tangent, geometric-aggregation AMG: on the capped l/d = 20 cell
#: SuperLU/AMG time is 0.32 at 0.8k unknowns, 1.28 (hex8) and 0.70 (hex27) at 6.6k; break-even
#: 6-10k, and SuperLU's fill grows fast beyond (72 s at 24k))
AUTO_DIRECT_MAX_DOFS = 8_000
#: ... and up to this many on quasi-2-D through-fiber cells (one element layer along z): SuperLU/AMG
#: is 0.06-0.33 up to 6k unknowns and 0.52 (hex8, 13k) / 0.48 (hex27, 23k), about doubling per
#: level (4x unknowns): break-even extrapolated to 40-90k
AUTO_DIRECT_MAX_DOFS_THROUGH = 50_000


class AMGParams(StrictModel):
    """pyamg ``smoothed_aggregation_solver`` options, each stage as ``name`` or ``[name, {opts}]``."""

    strength: Stage = DEFAULT_AMG["strength"]
    """strength of connection (default: symmetric with theta = 0)"""
    aggregate: Stage = DEFAULT_AMG["aggregate"]
    smooth: Stage = DEFAULT_AMG["smooth"]
    """prolongation smoother (default: jacobi, omega = 4/3)"""
    presmoother: Stage = DEFAULT_AMG["presmoother"]
    postsmoother: Stage = DEFAULT_AMG["postsmoother"]
    max_coarse: int = DEFAULT_AMG["max_coarse"]
    coarse_solver: Stage = DEFAULT_AMG["coarse_solver"]
    max_levels: int = DEFAULT_AMG["max_levels"]


class HexFESolver:
    """Hexahedral FE solver of the fiber-cell contraction (hex8 Q1/P0 or full, hex27 full)."""

    #: the ``gelkit[fe]`` extra: AMG, VTU/PVD output, other formats (checked when a case loads)
    requires_modules: ClassVar[tuple[str, ...]] = ("pyamg", "vtk", "meshio")

    class Params(StrictModel):
        """Solver section of a case file."""

        tol: float = Field(1e-10, gt=0)
        """Newton tolerance on ||T^T f|| / (mu ||int |grad N| dV||), mu = nv_vm phi0^(1/3)"""
        max_newton: int = Field(25, ge=1)
        """Newton iterations per step before the step is cut back"""
        initial_substeps: int = Field(10, ge=1)
        """initial number of load steps from the initial to the final stimulus"""
        growth: float = Field(1.5, ge=1.0)
        """step growth after an easy step"""
        max_cutbacks: int = Field(12, ge=0)
        """consecutive halvings of a failing step before giving up"""
        linear: Literal["auto", "amg", "direct"] = "auto"
        """linear solver: AMG-CG, SciPy SuperLU, or auto (direct on small or through-fiber cells, see
        AUTO_DIRECT_MAX_DOFS)"""
        amg: AMGParams = AMGParams()
        krylov_maxiter: int = Field(500, ge=1)
        reuse_hierarchy: bool = True
        """keep a load step's AMG coarse levels for its later Newton iterations"""
        formulation: Literal["auto", "mixed", "full"] = "auto"
        """mixed (locking-free: Q1/P0 on hex8, Q2/P1-disc on hex27), full integration, or auto:
        mixed on hex8, full on hex27 (Q2/P1 lets single Gauss points collapse, J -> 0, in the
        0.25 nm gel layer of a through-fiber cell at D/d = 1.05; choose it for capped cells, where
        full hex27 locks: convergence_fig7_ld20.toml)"""
        chunk: int | None = None
        """cells per vectorised assembly block (memory bound); default automatic"""
        forcing_max: float = Field(1e-4, gt=0, lt=1)
        """largest relative residual of an AMG-CG solve in a Newton iteration (inexact Newton:
        each solve goes to min(forcing_max, 0.1 tol / |R|))"""
        fail_fast: bool = True
        """cut a grown load step back at once when its predictor is outside Newton's basin (an
        indefinite tangent in the first iteration, or a line-search step below 1/4), instead of
        damped Newton (NewtonOptions.fail_fast)"""
        check_stability: bool = True
        """check every converged step for stability (the reduced tangent positive definite): the
        inertia of an exact factorisation on cells up to the direct-solver sizes
        (AUTO_DIRECT_MAX_DOFS*), an AMG-preconditioned LOBPCG estimate of the smallest eigenvalue
        above. The CSV's ``stability`` column says "stable", "unstable" or "not checked" per step;
        false skips the check ("not checked")"""
        on_unstable: Literal["warn", "stop", "perturb"] = "warn"
        """what an unstable step does: warn (continue along the unstable branch, mark the steps and
        warn naming the stimulus where stability was lost), stop (fail there, keeping the stable
        steps), perturb (push along the unstable mode and follow the lower-energy stable branch)"""
        line_search: Literal["energy", "residual"] = "energy"
        """Newton line search: Armijo on the total energy from the fraction-to-boundary step, or
        the older residual-norm backtracking"""
        max_step_krylov: int = Field(2000, ge=1)
        """Krylov iterations a load step may use before it is cut back"""
        max_step_line_search_cuts: int = Field(40, ge=1)
        """line-search cuts a load step may use before it is cut back"""
        output_part: Literal["eighth", "whole"] | None = None
        """cell written to the VTU/PVD files: None the solved mesh; "whole" an eighth-cell solution
        mirrored onto the whole cell (vectors and tensors reflected); "eighth" the eighth
        x, y, z >= 0 of a whole-cell solution"""
        formats: list[Literal["xdmf", "msh"]] = []
        """the field series again through meshio when the run ends: "xdmf" (NAME.xdmf + NAME.h5,
        every step), "msh" (Gmsh 4.1, the final step)"""

    def __init__(self, params: "HexFESolver.Params | None" = None):
        self.params = params or self.Params()
        self.hooks: dict[str, list] = {"before_step": [], "after_iteration": [], "after_step": []}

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

    def assembler(self, mesh, mat):
        """(assembler, mesh for the constraints). A rigid fiber (``mesh.info['fiber_material']``
        "rigid" or absent) is the gel's boundary: its nodes are held. An elastic fiber is meshed
        (cell set ``fiber_body``) and bonded: :class:`BondedAssembler`, fiber nodes free."""
        p = self.params
        formulation = resolve_formulation(p.formulation, mesh.nodes_per_cell)
        fiber = mesh.info.get("fiber_material", "rigid")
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

        lo = (material.phi0 / lam_par) ** 0.5 * (1 + 1e-12)
        hi = 1.0
        while sxx(hi) < 0:
            hi *= 1.5
        return np.array([brentq(sxx, lo, hi, xtol=1e-15, rtol=1e-15), 0, lam_par])[[0, 0, 2]]

    def build(self, problem: CellProblem):
        """(assembler, constraints, linear solver, newton, reference stretches)."""
        p = self.params
        mesh = problem.mesh
        mat = self.material(problem)
        asm, cons_mesh = self.assembler(mesh, mat)
        s0 = problem.stimulus_path[0]
        lam_g = np.ones(3)
        if problem.lam_par is not None and problem.lam_par != 1.0:
            lam_g = self.prestretch_state(mat, s0, problem.lam_par)
        cons = constraints_for(cons_mesh, np.diag(lam_g - 1.0), fix_par=problem.lam_par is not None)
        if cons_mesh is not mesh:   # an elastic fiber is bonded to the prestretched gel, stress-free there
            asm.fiber.prestretch(lam_g)
        kind = p.linear
        limit = AUTO_DIRECT_MAX_DOFS_THROUGH if mesh.info.get("fiber") == "through" else AUTO_DIRECT_MAX_DOFS
        if kind == "auto":
            kind = "direct" if cons.n_q <= limit else "amg"
        amg = {k: v for k, v in p.amg.model_dump().items()}
        # an elastic fiber: AMG gets the rotations too (bench/bench_elastic_fiber.py, capped l/d = 20
        # cell, hex8 level 1: 28-35 CG iterations per Newton iteration from c = 1 to 1e6, against
        # 34-40 with the translations alone)
        lin = make_linear_solver(kind, amg, maxiter=p.krylov_maxiter, reuse=p.reuse_hierarchy,
                                 points=mesh.points, nullspace="translations" if cons_mesh is mesh else "rigid")
        opts = NewtonOptions(tol=p.tol, max_iter=p.max_newton, initial_substeps=p.initial_substeps,
                             growth=p.growth, max_cutbacks=p.max_cutbacks,
                             stability="auto" if p.check_stability else "off", stability_max_dofs=limit,
                             on_unstable=p.on_unstable, line_search=p.line_search,
                             max_step_krylov=p.max_step_krylov,
                             max_step_line_search_cuts=p.max_step_line_search_cuts,
                             forcing_max=p.forcing_max, fail_fast=p.fail_fast)
        newton = Newton(asm, cons, lin, opts, stimulus_name=getattr(problem.mixing, "stimulus", "stimulus"))
        return asm, cons, lin, newton, lam_g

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

            writer = FEOutput.for_run(run, problem.mesh, name=problem.options.get("name", "cell"),
                                      vtu=problem.options.get("vtu", True), model=problem.mixing,
                                      nv_vm=problem.nv_vm, output_part=self.params.output_part,
                                      formats=self.params.formats)
            newton.hooks["after_step"].append(lambda rec, u: writer.after_step(rec, u, state))
        try:
            newton.run(stimulus, record=rec_and_keep)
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
                     "part": mesh.info.get("part"), "fiber": mesh.info.get("fiber"),
                     "fiber_material": mesh.info.get("fiber_material", "rigid")},
            "linear_solver": lin.name,
            "timings": {"assembly": tm["tangent"] + tm["residual"], "tangent": tm["tangent"],
                        "residual": tm["residual"], "pattern_setup": asm.setup_time,
                        "amg_setup": lt.get("setup", 0.0) if lin.name == "amg" else 0.0,
                        "reduce": lt.get("reduce", 0.0), "factorisation_setup": lt["setup"] if lin.name == "direct" else 0.0,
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
    out = {"steps": counts, "on_unstable": newton.opt.on_unstable,
           "lost": None if lost is None else {k: v for k, v in lost.items()}}
    if newton.perturbed:
        out["perturbed"] = newton.perturbed
    return out


def resolve_formulation(formulation: str, nodes_per_cell: int) -> str:
    """"auto" -> "mixed" on hex8, "full" on hex27; "mixed" and "full" stay."""
    if formulation != "auto":
        return formulation
    return "mixed" if nodes_per_cell == 8 else "full"
