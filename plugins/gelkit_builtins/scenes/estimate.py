"""A posteriori discretisation error of one ``cell`` result, computed for that run.

The geometry's subdivision factor m (``refine``; level k is m = 2**k) indexes a family of
systematically refined meshes, h = h0/m. The estimate re-solves the same cell (same model,
stimulus path s_i -> s_f, solver settings and Newton tolerance) on *companion* members of the
family and extrapolates with the formulation's order (Richardson, :mod:`gelkit_builtins.richardson`):

* m >= 2: the coarser companions m-1 (and m-2 when m >= 3). With two meshes the error of the
  run's value Q_m is |Q_m - Q_{m-1}| / ((m/(m-1))**p - 1) with the nominal order p of the
  formulation; with three the order is observed (:func:`~gelkit_builtins.richardson.observed_order`)
  and used when it lies within a factor of 2 of the nominal one (else the nominal order is kept
  and the estimate says "order check failed").
* m = 1: there is no coarser member, so the companion is the finer m = 2 and the error of Q_1 is
  |Q_1 - Q_2| * 2**p / (2**p - 1). ``auto`` runs it only when its mesh has at most
  ``max_unknowns`` unknowns (a 3-D capped cell at refine 2 costs tens of times its refine-1 run);
  ``finer`` always does.

The extra cost (wall time of the companion solves) is reported beside the estimate, so every
result says what its accuracy cost. Nothing here is copied from an earlier measurement.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from gelkit_builtins.richardson import observed_order

#: quantities of a cell result that carry an error estimate (alpha_y = alpha_perp_y, the in-plane
#: contraction along y, and A_y = alpha_par / alpha_y beside A = alpha_par / alpha_x)
QUANTITIES = ("alpha_perp", "alpha_par", "A", "mean_phi", "alpha_y", "A_y")
#: nominal order of the error in alpha_perp, alpha_par, A per (element, formulation): the
#: asymptotic rate measured on a through-fiber and a capped cell (README, "Error estimate")
NOMINAL_ORDER = {("hex8", "mixed"): 2.0, ("hex8", "full"): 2.0,
                 ("hex27", "mixed"): 4.0, ("hex27", "full"): 3.0}
#: an observed order is used when nominal/ORDER_BAND <= p <= nominal*ORDER_BAND
ORDER_BAND = 2.0


@dataclass
class ErrorEstimate:
    """The estimated discretisation error of each quantity of one run, and what it cost.

    ``errors`` maps quantity -> |Q_run - Q_exact| estimate (nan when not estimated); ``companions``
    lists (subdivision factor, wall seconds) of the extra solves; ``order`` is the order used,
    ``observed_order`` the one seen on three meshes (nan with two); ``method`` says which
    companions were used, ``note`` why something was not estimated or an order check failed."""

    errors: dict[str, float]
    method: str
    order: float = math.nan
    observed_order: float = math.nan
    companions: list[tuple[int, float]] = field(default_factory=list)
    note: str = ""
    values: dict[int, dict[str, float]] = field(default_factory=dict)
    """the quantities of each companion solve, by subdivision factor"""
    signed: dict[str, float] = field(default_factory=dict)
    """the signed error Q_run - Q_exact of each quantity (the Richardson limit's side of the run's
    value): what a derived quantity (a threshold, a difference) propagates, since errors on one
    mesh family are correlated"""

    @property
    def seconds(self) -> float:
        """Wall time of the companion solves."""
        return float(sum(t for _m, t in self.companions))

    @property
    def estimated(self) -> bool:
        return any(math.isfinite(v) for v in self.errors.values())

    def __repr__(self) -> str:
        errs = ", ".join(f"{q} {v:.2e}" for q, v in self.errors.items())
        return f"ErrorEstimate({self.method}: {errs}; +{self.seconds:.2f} s{'; ' + self.note if self.note else ''})"

    @classmethod
    def none(cls, why: str, quantities=QUANTITIES) -> "ErrorEstimate":
        return cls({q: math.nan for q in quantities}, "not estimated", note=why,
                   signed={q: math.nan for q in quantities})


def signed_error(m: int, q_m: float, others: dict[int, float], error: float) -> float:
    """The sign of the error Q_m - Q_exact given its size ``error`` (from
    :func:`extrapolated_error`): Richardson puts the limit beyond the run's value away from a
    coarser companion, and beyond the finer companion away from the run's value."""
    if not others or not math.isfinite(error):
        return math.nan
    k = max(others)
    side = q_m - others[k] if k > m else others[k] - q_m
    return math.copysign(error, side) if side != 0 else 0.0


def extrapolated_error(m: int, q_m: float, others: dict[int, float], nominal: float) -> tuple[float, float, float, str]:
    """Error estimate of the value ``q_m`` on subdivision factor ``m`` from the values ``others``
    on companion factors (coarser ones, or the single finer one m + 1).

    Returns (error, order used, observed order or nan, note). Two coarser meshes m-1, m-2 give
    an observed order; it is used within a factor ORDER_BAND of ``nominal``."""
    ms = sorted(others)
    if not ms:
        return math.nan, math.nan, math.nan, "no companion"
    scale = max(1.0, abs(q_m))
    if all(abs(others[k] - q_m) <= 1e-14 * scale for k in ms):
        return 0.0, math.nan, math.nan, "same value on every mesh (exact)"
    if ms[-1] > m:  # the finer companion
        k = ms[-1]
        r = (k / m) ** nominal
        return abs(q_m - others[k]) * r / (r - 1.0), nominal, math.nan, ""
    p, p_obs, note = nominal, math.nan, ""
    if len(ms) >= 2:
        m1, m2 = ms[-1], ms[-2]
        p_obs = observed_order([others[m2], others[m1], q_m], [1.0 / m2, 1.0 / m1, 1.0 / m])
        if math.isfinite(p_obs) and nominal / ORDER_BAND <= p_obs <= nominal * ORDER_BAND:
            p = p_obs
        else:
            note = f"order check failed (observed {p_obs:.3g}, nominal {nominal:g} used)"
    k = ms[-1]
    return abs(q_m - others[k]) / ((m / k) ** p - 1.0), p, p_obs, note


class CompanionEstimator:
    """Companion solves of a ``cell`` scene on other members of its mesh family.

    ``mode``: "auto" (coarser companions; the finer one at refine 1 up to ``max_unknowns``),
    "finer" (always the next finer mesh) or "none"."""

    def __init__(self, mode: str = "auto", max_unknowns: int = 5_000):
        self.mode, self.max_unknowns = mode, max_unknowns

    def __repr__(self) -> str:
        return f"CompanionEstimator(mode={self.mode!r}, max_unknowns={self.max_unknowns})"

    @staticmethod
    def factor(geometry) -> int | None:
        """The geometry's subdivision factor m, None when it has no refine family."""
        p = getattr(geometry, "params", None)
        if p is None or not hasattr(p, "factor") or "refine" not in type(p).model_fields:
            return None
        return int(p.factor())

    @staticmethod
    def nominal(geometry, solver) -> float:
        from gelkit_builtins.fe.solver import resolve_formulation

        element = getattr(geometry.params, "element", "hex8")
        form = resolve_formulation(solver.params.formulation, 27 if element == "hex27" else 8)
        return NOMINAL_ORDER.get((element, form), 2.0)

    def companion_factors(self, m: int) -> list[int]:
        """Subdivision factors of the companion solves of a run on factor m."""
        if self.mode == "finer" or m == 1:
            return [m + 1]
        return [k for k in (m - 1, m - 2) if k >= 1]

    @staticmethod
    def on_factor(geometry, k: int):
        """The geometry with subdivision factor k (same cell, same level-0 layout)."""
        return type(geometry)(geometry.params.model_copy(update={"level": 0, "refine": k}))

    @staticmethod
    def unknowns(geometry, solver=None) -> int:
        """Unknowns of a solve on the geometry's mesh, from the mesh alone: what ``solver`` solves
        there (its ``unknowns_of``, e.g. a through cell's z-invariant columns), else 3 per node
        off the rigid fiber."""
        mesh = geometry.build()
        if solver is not None and hasattr(solver, "unknowns_of"):
            return int(solver.unknowns_of(mesh))
        fiber = len(mesh.point_sets.get("fiber", ())) if hasattr(mesh, "point_sets") else 0
        return 3 * (mesh.n_points - fiber)

    def estimate(self, scene, values: dict[str, float], solve, quantities=QUANTITIES,
                 orders: dict[str, float] | None = None) -> ErrorEstimate:
        """Estimate the errors of ``values`` (the run's quantities) of ``scene``; ``solve(geometry)``
        returns the quantities of the same cell on another geometry. ``quantities`` are the keys
        estimated (a scene that reports more than ``cell`` passes its own); ``orders`` gives the
        nominal order of a quantity whose rate is not the formulation's (:data:`NOMINAL_ORDER`,
        that of the cell's averages), e.g. a stress extremum. The reported order is A's."""
        if self.mode == "none":
            return ErrorEstimate.none("error_estimate = \"none\"", quantities)
        m = self.factor(scene.geometry)
        if m is None:
            return ErrorEstimate.none(f"the geometry {type(scene.geometry).__name__} has no refine family", quantities)
        ks = self.companion_factors(m)
        if self.mode == "auto" and ks == [m + 1]:
            n = self.unknowns(self.on_factor(scene.geometry, m + 1), scene.solver)
            if n > self.max_unknowns:
                return ErrorEstimate.none(
                    f"refine {m} has no coarser mesh and refine {m + 1} has {n} unknowns > "
                    f"error_max_unknowns = {self.max_unknowns}; run refine >= 2 (the coarser mesh is "
                    f"then the companion) or set error_estimate = \"finer\"", quantities)
        nominal = self.nominal(scene.geometry, scene.solver)
        found, companions = {}, []
        from gelkit.errors import ConvergenceError

        for k in ks:
            t0 = time.perf_counter()
            try:
                found[k] = solve(self.on_factor(scene.geometry, k))
            except ConvergenceError as e:  # the run stands; only its estimate is lost
                companions.append((k, time.perf_counter() - t0))
                est = ErrorEstimate.none(f"the companion solve on refine {k} failed: {e}", quantities)
                est.companions = companions
                return est
            companions.append((k, time.perf_counter() - t0))
        errors, signed, used, notes = {}, {}, [math.nan, math.nan], []
        for q in quantities:
            others = {k: v[q] for k, v in found.items()}
            err, p, p_obs, note = extrapolated_error(m, values[q], others, (orders or {}).get(q, nominal))
            errors[q], signed[q] = err, signed_error(m, values[q], others, err)
            if q == "A":
                used = [p, p_obs]
            if note and (q == "A" or q in (orders or {})):
                notes.append(note if q == "A" else f"{q}: {note}")
        method = f"refine {m} against " + ", ".join(f"refine {k}" for k in ks)
        return ErrorEstimate(errors, method, used[0], used[1], companions, "; ".join(notes), found, signed)
