"""Issue 6, FE half: stiff and extreme cells converge with adaptive stepping or fail cleanly.

Every case runs the scene ``cell`` at a coarse level (hex27 level 0, one element layer along z for
through fibers; hex8 Q1/P0 for the long capped fiber). Each must converge, or fail with a
ConvergenceError that names the step and the chi reached and keeps the finished steps. A spy on
the assembler checks that no state with J <= phi0 (theta <= phi0 for Q1/P0) ever reaches the
material, and numpy floating-point errors are raised, so a log of a non-positive number or an
overflow anywhere in a run fails the test.
"""

import math
import time

import numpy as np
import pytest

from gelkit.errors import ConvergenceError
from gelkit_builtins.fe import assembly
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.scenes.cell import CellContraction

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")

THROUGH = dict(d=10.0, l=30.0, L=30.0, D_over_d=3.0, element="hex27", level=0)
CAPPED_LONG = dict(d=10.0, l_over_d=100.0, L_over_l=1.2, D_over_d=3.0, element="hex8", level=0)

#: name: (geometry, scene, solver) overrides; measured ranges of the answers at these meshes
CASES = {
    "nv_vm=1e-6": (THROUGH, {"nv_vm": 1e-6}, {}),
    "nv_vm=1e-1": (THROUGH, {"nv_vm": 1e-1}, {}),
    "alpha0=0.6": (THROUGH, {"alpha0": 0.6}, {}),
    "D/d=1.05": ({**THROUGH, "D_over_d": 1.05}, {}, {}),
    "l/d=100": (CAPPED_LONG, {}, {"formulation": "mixed", "tol": 1e-8}),
    "eps_par=0.5": (THROUGH, {"eps_par": 0.5}, {}),
}


@pytest.fixture
def admissibility_spy(monkeypatch):
    """Record every residual evaluation at a state with J <= phi0 (or theta <= phi0, or J <= 0)."""
    bad = []
    orig = assembly.Assembler.residual

    def residual(self, u, s, tangent=True):
        vol, jmin = self.min_volume_ratio(u)
        if not (vol > self.material.phi0 and jmin > 0):
            bad.append((float(vol), float(jmin), float(s)))
        return orig(self, u, s, tangent)

    monkeypatch.setattr(assembly.Assembler, "residual", residual)
    return bad


def run_cell(geometry, scene, solver):
    geo = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(**{k: v for k, v in geometry.items()}))
    sc = CellContraction(CellContraction.Params(**scene), model=ConstantChi(), geometry=geo,
                         solver=HexFESolver(HexFESolver.Params(**solver)))
    t0 = time.perf_counter()
    try:
        with np.errstate(invalid="raise", divide="raise", over="raise"):
            out = sc.run(None)
    except ConvergenceError as e:
        return sc, None, e, time.perf_counter() - t0
    return sc, out, None, time.perf_counter() - t0


def check_converged_or_clean_failure(sc, out, err, scene):
    chi_i, chi_f = sc.stimulus_path()
    if err is not None:  # a clean failure: where, how far, finished steps kept
        assert err.step is not None and err.step >= 1
        assert err.reached is not None and math.isfinite(err.reached)
        assert f"step {err.step}" in str(err) and "chi =" in str(err)
        steps = err.history["steps"]
        assert len(steps) == err.step and steps[-1]["stimulus"] == pytest.approx(err.reached)
        return
    steps = sc.result.steps
    assert steps[-1]["stimulus"] == chi_f
    assert all(math.isfinite(r[k]) for r in steps for k in ("alpha_perp", "alpha_par", "A", "mean_phi"))
    assert [r["step"] for r in steps] == list(range(len(steps)))
    alpha0 = scene.get("alpha0", 0.8)
    # the fiber resists contraction along it: alpha0 <= alpha_par <= 1, 1 <= A <= alpha0^(-3/2)
    assert 0 < out["alpha_perp"] < 1
    assert alpha0 - 1e-9 <= out["alpha_par"] <= 1 + 1e-12
    assert 1 - 1e-12 <= out["A"] <= alpha0 ** -1.5


@pytest.mark.parametrize("name", list(CASES))
def test_extreme_case_converges_or_fails_cleanly(name, admissibility_spy):
    geometry, scene, solver = CASES[name]
    sc, out, err, wall = run_cell(geometry, scene, solver)
    assert admissibility_spy == [], f"{name}: the material saw J <= phi0 states {admissibility_spy[:3]}"
    check_converged_or_clean_failure(sc, out, err, scene)
    assert err is None, f"{name}: expected to converge at this coarse level, got {err}"


def test_one_initial_step_is_cut_back_without_inadmissible_states(admissibility_spy):
    """Starting with the whole path as one step forces cut-backs on strong contraction between
    nearly touching fibers; every evaluated state stays admissible and the answer matches the
    default run."""
    geometry, scene = {**THROUGH, "D_over_d": 1.05}, {"alpha0": 0.6}
    sc1, out1, err1, _ = run_cell(geometry, scene, {"initial_substeps": 1})
    assert err1 is None, str(err1)
    assert sc1.result.stats["iterations"]["cutbacks"] >= 1
    sc, out, err, _ = run_cell(geometry, scene, {})
    assert err is None
    assert out1["alpha_perp"] == pytest.approx(out["alpha_perp"], abs=1e-9)
    assert admissibility_spy == []


def test_stability_check_stops_where_the_path_loses_stability(admissibility_spy):
    """Nv/Vm = 1e-6 (hex27 level 0, the full 3-D problem): the converged states have negative
    tangent eigenvalues from chi ~ 0.5599 on (measured by a dense eigensolver along the path; the
    mode varies along z, so the z-invariant reduction does not have it: tests/fe/test_zinvariant.py).
    With on_unstable = "stop" the solver bisects the onset and fails cleanly instead of following
    the unstable branch."""
    sc, out, err, _ = run_cell(THROUGH, {"nv_vm": 1e-6},
                               {"on_unstable": "stop", "reduction": "none"})
    assert err is not None, "the path was expected to lose stability"
    assert "loses stability" in str(err) and "chi =" in str(err)
    chi_i, chi_f = sc.stimulus_path()
    assert 0.559 < err.reached < 0.5606
    assert len(err.history["steps"]) == err.step
    lost = err.history["stats"]["stability"]["lost"]
    assert err.reached <= lost["stimulus_stable"] < lost["stimulus_unstable"] < 0.5606
    assert admissibility_spy == []


def test_nearly_touching_capped_fibers_fail_cleanly_keeping_finished_steps(admissibility_spy):
    """D/d = 1.05 between capped fibers with alpha0 = 0.6 (hex8 Q1/P0, level 0) stalls near the end
    of the path (measured: after 10 accepted steps): a ConvergenceError names step and chi and
    keeps the finished steps; no inadmissible state was evaluated on the way."""
    geometry = dict(d=10.0, l=100.0, L=120.0, D_over_d=1.05, element="hex8", level=0)
    sc, out, err, _ = run_cell(geometry, {"alpha0": 0.6}, {"initial_substeps": 1, "formulation": "mixed"})
    assert admissibility_spy == []
    check_converged_or_clean_failure(sc, out, err, {"alpha0": 0.6})
    if err is None:
        pytest.skip("converged (the solver got better): keep the clean-failure check on the other tests")
    chi_i, chi_f = sc.stimulus_path()
    assert chi_i < err.reached < chi_f
    assert err.history["failures"] and err.history["stats"]["iterations"]["cutbacks"] >= 1
