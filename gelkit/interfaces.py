"""Typed interfaces between the core and plugins.

Every plugin is a class with a pydantic ``Params`` model (its case-file section, validated
with ``extra="forbid"``) and a constructor taking one validated ``Params`` instance.
Plugins register under the entry-point groups of :mod:`gelkit.registry`:

- ``gelkit.models``      a mixing free-energy model (:class:`MixingModel`)
- ``gelkit.geometries``  a mesh generator (:class:`GeometryGenerator`)
- ``gelkit.solvers``     a cell solver (:class:`Solver`)
- ``gelkit.scenes``      a study a case file runs (:class:`Scene`)
- ``gelkit.materials``   the solid of an elastic fiber (:class:`SolidMaterial`)

Units: energies per lattice site (one solvent molecule, volume v) in kT; stresses in kT/v;
lengths in nm. ``phi`` is the polymer volume fraction, ``nv_vm`` the network parameter
Nv/V_m of Eq. 2 (the ``n`` of the theory).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from pydantic import BaseModel

    from gelkit.mesh import Mesh
    from gelkit.output import RunContext


@runtime_checkable
class MixingModel(Protocol):
    """Polymer-solvent mixing free energy per lattice site, f_mix(phi, s) in kT.

    Constant chi gives Eq. 3: ``f_mix = (1-phi) ln(1-phi) + chi phi (1-phi)``. A model with
    phi-dependent chi provides its own f_mix; the core (:mod:`gelkit.thermo`) derives
    chi_eff, the osmotic pressure Pi_mix and chi_bar (Eq. 14) from it, so a model never has
    to hand-derive them.

    Required
    --------
    stimulus : name of the external control, any string: ``"chi"``, ``"T"`` (kelvin), ``"pH"``,
        ``"salt"``, ``"light"``, ... It appears in messages and column names.
    stimulus_bounds : (lo, hi) where the model is defined, used to bracket stimulus roots.
    f_mix(phi, s) : vectorised, broadcasting phi and s.

    Optional (closed forms are used when present, else central differences)
    --------
    df_mix(phi, s) : d f_mix / d phi at fixed s.
    d2f_mix(phi, s) : d^2 f_mix / d phi^2 at fixed s (Newton tangents of the FE solver).

    Optional capabilities, with defaults (:class:`MixingModelBase`; read through
    :func:`mixing_trait`, so a model that does not subclass the base gets the same defaults)
    --------
    chi_bar_is_stimulus, stimulus_label, probe_stimulus, stimulus_marks, path_notes.
    """

    Params: ClassVar[type["BaseModel"]]
    stimulus: ClassVar[str]
    stimulus_bounds: tuple[float, float]

    def f_mix(self, phi: np.ndarray, s: np.ndarray | float) -> np.ndarray: ...


class MixingModelBase:
    """The optional part of the :class:`MixingModel` contract and its defaults.

    Subclass it to inherit the defaults and override what your model knows better; gelkit reads
    each one through :func:`mixing_trait`, which falls back on these defaults for a model that
    does not subclass this base.
    """

    stimulus: ClassVar[str]
    stimulus_bounds: tuple[float, float]

    #: True when chi_bar(phi, s) = s at every phi (a phi-independent chi that is the stimulus
    #: itself, Eq. 3): the closed forms of Eq. 5-6 then apply with s as chi (the A_max
    #: back-end, the free-gel stimulus of FE cells, the scenes that compare with Eq. 5-7).
    #: The contract test checks the claim against chi_bar derived from f_mix.
    chi_bar_is_stimulus: ClassVar[bool] = False
    #: reference values of the stimulus drawn on its axes, ((value, what it marks), ...)
    stimulus_marks: ClassVar[tuple[tuple[float, str], ...]] = ()

    @property
    def stimulus_label(self) -> str:
        """Axis label of the stimulus with its unit, e.g. ``"T (K)"`` (default: its name)."""
        return self.stimulus

    @property
    def probe_stimulus(self) -> float:
        """A typical stimulus at which a case's model is probed before any work (default: the
        middle of ``stimulus_bounds``)."""
        lo, hi = self.stimulus_bounds
        return 0.5 * (lo + hi)

    def __repr__(self) -> str:
        """The class, its parameters and its stimulus, e.g.
        ``PEODormidontova(dE_w=-1800.0, ...; stimulus T in (200.0, 800.0))``."""
        params = getattr(self, "params", None)
        fields = ", ".join(f"{k}={v!r}" for k, v in params.model_dump().items()) if params is not None else ""
        lo, hi = self.stimulus_bounds
        return f"{type(self).__name__}({fields}{'; ' if fields else ''}stimulus {self.stimulus} in ({lo:g}, {hi:g}))"

    def path_notes(self, s_i, s_f) -> np.ndarray:
        """Remarks about contracting from stimulus s_i to s_f, one string per point ("" for
        none), broadcast over s_i and s_f; they go to the ``note`` column of A_max results
        (the PEO model flags temperatures above water's boiling point). Default: none."""
        return np.full(np.broadcast(s_i, s_f).shape, "", dtype=object)


#: the optional MixingModel capabilities that :func:`mixing_trait` knows
MIXING_TRAITS = ("chi_bar_is_stimulus", "stimulus_label", "probe_stimulus", "stimulus_marks",
                 "path_notes")


def mixing_trait(model, name: str):
    """The optional capability ``name`` of a mixing model (instance or class), or its default
    from :class:`MixingModelBase` when the model does not define it."""
    if name not in MIXING_TRAITS:
        raise AttributeError(f"{name!r} is not a MixingModel capability; known: {', '.join(MIXING_TRAITS)}")
    try:
        return getattr(model, name)
    except AttributeError:
        pass
    default = MixingModelBase.__dict__[name]
    if isinstance(model, type):
        if isinstance(default, (property, type(mixing_trait))):
            raise AttributeError(f"{name!r} of a MixingModel needs an instance, not the class {model.__qualname__}")
        return default
    if isinstance(default, property):
        return default.fget(model)
    if callable(default):
        return default.__get__(model)
    return default


@runtime_checkable
class NetworkModel(Protocol):
    """Elastic energy of the network per molten (dry) polymer volume, in kT/v.

    W(I1, J) with I1 = tr(F^T F) and J = det F measured from the molten state (Eq. 18).
    The Gaussian network of Eq. 2 is ``W = nv_vm/2 (I1 - 3 - ln J)``.
    """

    def dW_dI1(self, I1: np.ndarray, J: np.ndarray) -> np.ndarray: ...

    def dW_dJ(self, I1: np.ndarray, J: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class SolidMaterial(Protocol):
    """Hyperelastic solid of an elastic fiber, bonded to the gel (geometry ``fiber = {kind = ...}``).

    Energy per reference volume in kT/v; the reference is the gel's (the swollen gel at the
    initial stimulus), where the solid is stress-free. Every method takes the displacement
    gradient ``H = F - I`` as a (3, 3, ...) array (tensor indices first, any trailing axes) and
    ``mu_ref``, the gel's small-strain shear modulus (Nv/V_m) phi_i^(1/3) in kT/v, in which the
    plugin's moduli are given (a contrast). H rather than F lets a stiff solid (1e6 times the
    gel) form its stress without the cancellation in F - F^-T that would drown the gel's forces.

    Required
    --------
    energy(H, mu_ref) : W, shape of the trailing axes.
    first_piola(H, mu_ref) : P_iJ = dW/dF_iJ, shape of H (zero at H = 0).
    tangent(H, mu_ref) : A_iJkL = d^2W/dF_iJ dF_kL, shape (3, 3, 3, 3, ...).
    shear_modulus(mu_ref) : small-strain shear modulus of the solid (kT/v), for reports.
    """

    Params: ClassVar[type["BaseModel"]]

    def energy(self, H: np.ndarray, mu_ref: float) -> np.ndarray: ...

    def first_piola(self, H: np.ndarray, mu_ref: float) -> np.ndarray: ...

    def tangent(self, H: np.ndarray, mu_ref: float) -> np.ndarray: ...

    def shear_modulus(self, mu_ref: float) -> float: ...


@runtime_checkable
class GeometryGenerator(Protocol):
    """Builds a hexahedral mesh of the gel from its validated parameters.

    Optional: ``estimate() -> {"cells", "points", "nodes_per_cell", "hint"}``, the mesh size
    from the parameters alone (nothing built), for the size check before a run."""

    Params: ClassVar[type["BaseModel"]]

    def build(self) -> "Mesh": ...


@dataclass
class CellProblem:
    """What a cell solver is asked: contract the gel of ``mesh`` along a stimulus path.

    The reference state is the free isotropic gel at ``phi0`` (stress-free at
    ``stimulus_path[0]``, Eq. 20-22). ``lam_par`` prescribes the macroscopic stretch along the
    fiber relative to the reference (prestretch, Fig. S4); None leaves it free (Eq. 15-16).
    """

    mesh: "Mesh"
    mixing: MixingModel
    nv_vm: float
    phi0: float
    stimulus_path: tuple[float, float]
    lam_par: float | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        s_name = getattr(self.mixing, "stimulus", "stimulus")
        s_i, s_f = self.stimulus_path
        par = "free" if self.lam_par is None else f"{self.lam_par:g}"
        return (f"CellProblem({type(self.mixing).__name__}, {s_name}: {s_i:.6g} -> {s_f:.6g}, "
                f"nv_vm={self.nv_vm:g}, phi0={self.phi0:g}, lam_par {par}, mesh={self.mesh!r})")


@dataclass
class SolveResult:
    """What a cell solver returns: one record per accepted step, final fields, statistics."""

    steps: list[dict[str, float]]
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Solver(Protocol):
    """Solves a :class:`CellProblem`. Raises :class:`gelkit.errors.ConvergenceError` on failure,
    carrying the step, the stimulus and the histories; finished steps stay in the output.

    Optional: ``estimate(mesh) -> {"unknowns", "bytes"}``, the peak memory of a solve on a mesh
    of ``mesh["cells"]`` cells and ``mesh["points"]`` nodes (a geometry's estimate)."""

    Params: ClassVar[type["BaseModel"]]

    def solve(self, problem: CellProblem, run: "RunContext | None" = None) -> SolveResult: ...


@runtime_checkable
class Scene(Protocol):
    """A study a case file runs (its ``[scene]`` section).

    ``requires`` names the other case sections it needs (``"model"``, ``"geometry"``,
    ``"solver"``); the registry builds those plugins and passes them as keyword arguments.
    ``run`` writes its results through ``run`` and returns the key numbers for run.json.
    An optional classmethod ``check(sections) -> list[str]`` sees every validated section
    (``{name: (kind, class, params)}``) before anything runs and returns problems, one line
    each ("section.field: message"), for conditions that span sections.

    ``outputs`` names the scalar keys of the summary ``run`` returns: what a sweep may refine
    (``[sweep.refine] maximize = "A"``); a refine target that is not among them is refused. A
    scene that declares none (the default, None) is not checked.

    An optional classmethod ``estimate(sections) -> gelkit.sizes.Estimate | None`` gives the
    memory of the job before anything runs (grid points, mesh size), nothing allocated; a job
    that cannot fit is refused. Without one, a scene with a geometry and a solver is sized by
    ``solver.estimate(geometry.estimate())`` (:func:`gelkit.case.cell_estimate`).
    """

    Params: ClassVar[type["BaseModel"]]
    requires: ClassVar[tuple[str, ...]]
    outputs: ClassVar[tuple[str, ...] | None] = None

    def run(self, run: "RunContext") -> dict[str, Any]: ...
