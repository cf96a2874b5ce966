"""The per-run error estimate of scene ``cell`` (gelkit_builtins.scenes.estimate): exact on a
manufactured power law, within a factor of 3 of the true error on cells that were not used to
design it (the true error from Richardson extrapolation of much finer solves), and target_error
meets its target.

Design cells (not used here): the through fiber D/d = 3 (L = l = 30 nm) and the capped cell
l/d = 3, L/l = 1.5, D/d = 2.5 (README, "Error estimate of a cell run")."""

import math

import pytest

from gelkit.case import validate_case
from gelkit.errors import CaseError
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.geometry.fiber_cell import FiberCell
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.richardson import richardson
from gelkit_builtins.scenes.cell import CellContraction
from gelkit_builtins.scenes.estimate import NOMINAL_ORDER, CompanionEstimator, extrapolated_error
from gelkit.sweep.search import Extremum, extremum_errors, vertex

Q = ("alpha_perp", "alpha_par", "A")


def scene(cell: dict, m: int, element="hex8", formulation="mixed", **params) -> CellContraction:
    return CellContraction(CellContraction.Params(**params), ConstantChi(),
                           FiberCell(FiberCell.Params(**cell, element=element, refine=m)),
                           HexFESolver(HexFESolver.Params(formulation=formulation, tol=1e-10)))


# ---------------------------------------------------------------- manufactured sequences
@pytest.mark.parametrize("p", [2.0, 3.3, 4.0])
def test_order_check_recovers_an_exact_power_law(p):
    """Q(h) = Q_inf + C h^p on h = 1/m: three coarser meshes observe p exactly, and the error of
    Q_m is Q_m - Q_inf to round-off, whichever nominal order was assumed (within the band)."""
    q_inf, c = 1.2345, -0.37
    q = {m: q_inf + c * m ** -p for m in range(1, 6)}
    for m in (3, 4, 5):
        err, used, observed, note = extrapolated_error(m, q[m], {m - 1: q[m - 1], m - 2: q[m - 2]}, nominal=p * 1.5)
        assert observed == pytest.approx(p, rel=1e-9) and used == observed and note == ""
        assert err == pytest.approx(abs(q[m] - q_inf), rel=1e-8)
    # two meshes: the nominal order is used; exact when it is the true one
    err, used, observed, _ = extrapolated_error(2, q[2], {1: q[1]}, nominal=p)
    assert math.isnan(observed) and err == pytest.approx(abs(q[2] - q_inf), rel=1e-9)
    # refine 1 from its finer companion refine 2
    err, *_ = extrapolated_error(1, q[1], {2: q[2]}, nominal=p)
    assert err == pytest.approx(abs(q[1] - q_inf), rel=1e-9)


def test_order_check_rejects_a_sequence_out_of_its_asymptotic_range():
    """Differences of alternating sign (no power law): the nominal order is kept and the
    estimate says the order check failed."""
    err, used, observed, note = extrapolated_error(3, 1.0, {2: 1.001, 1: 0.999}, nominal=2.0)
    assert used == 2.0 and "order check failed" in note
    assert err == pytest.approx(0.001 / (1.5**2 - 1))


def test_a_constant_quantity_has_zero_error():
    """alpha_par = 1 of a through fiber is the same on every mesh: error 0, not a guess."""
    assert extrapolated_error(2, 1.0, {1: 1.0}, 2.0)[0] == 0.0


# ---------------------------------------------------------------- honesty on small cells
#: cells not used in the design: (geometry, element, formulation, scene parameters, meshes of
#: the true error's Richardson reference)
SMALL = [
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 1.5}, "hex8", "mixed", {}, (3, 4, 5)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 2.2}, "hex8", "mixed", {"eps_par": 0.15}, (3, 4, 5)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}, "hex8", "mixed",
     {"nv_vm": 1e-3}, (3, 4, 5)),
]


def _values(cell, m, element, formulation, params):
    s = scene(cell, m, element, formulation, error_estimate="none", **params)
    return s.values(s.solver.solve(s.problem(), None))


def _reference(cell, element, formulation, params, ms):
    vals = [_values(cell, m, element, formulation, params) for m in ms]
    nominal = NOMINAL_ORDER[element, formulation]
    return {q: richardson([v[q] for v in vals], [1 / m for m in ms], nominal=nominal) for q in Q}


def _check_factor_3(cell, element, formulation, params, ms, m_run):
    out = scene(cell, m_run, element, formulation, **params).run(None)
    ref = _reference(cell, element, formulation, params, ms)
    ratios = {}
    for q in Q:
        true = abs(out[q] - ref[q]["value"])
        if true < 1e-11:  # alpha_par of a through fiber: exact
            assert out[f"err_{q}"] < 1e-9
            continue
        assert ref[q]["uncertainty"] < 0.3 * true, f"{q}: the reference is not fine enough"
        ratios[q] = out[f"err_{q}"] / true
        assert 1 / 3 <= ratios[q] <= 3, f"{q}: estimate {out[f'err_{q}']:.3e}, true {true:.3e}"
    assert out["estimate_s"] > 0 and out["run_s"] > 0
    return ratios


@pytest.mark.parametrize("cell, element, formulation, params, ms", SMALL)
def test_estimate_lies_within_a_factor_3_of_the_true_error(cell, element, formulation, params, ms):
    """refine 2 estimated from its companion refine 1 against a Richardson reference of finer
    meshes, on tiny cells that were not used to choose the method."""
    _check_factor_3(cell, element, formulation, params, ms, m_run=2)


#: the smallest capped cell with hex27 full integration (its nominal order 3 is a compromise:
#: the order seen on capped cells runs from 2.3 to 7.7, README)
CAPPED27_FULL = {"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}


def test_estimate_within_a_factor_3_on_a_capped_hex27_full_cell():
    """Coarse check of capped hex27 full integration: refine 1 estimated from refine 2 against
    Richardson of refine 2, 3 (the full set, behind the slow marker, uses refine 3, 4, 5)."""
    _check_factor_3(CAPPED27_FULL, "hex27", "full", {}, (2, 3), m_run=1)


#: the full validation set (README table): other D/d, l/d, L/l, prestrain, Nv/Vm, alpha0, hex8
#: and hex27
FULL = SMALL + [
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 6}, "hex8", "mixed", {}, (4, 5, 6)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 3}, "hex8", "mixed", {"alpha0": 0.7}, (4, 5, 6)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 2}, "hex27", "mixed", {"eps_par": 0.2}, (2, 3, 4)),
    ({"d": 10, "l": 30, "L": 30, "D_over_d": 4}, "hex27", "full", {"nv_vm": 1e-2}, (2, 3, 4)),
    ({"d": 10, "l_over_d": 5, "L_over_l": 1.2, "D_over_d": 3, "n_arc": 1}, "hex8", "mixed", {}, (2, 3, 4)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}, "hex27", "mixed",
     {"nv_vm": 1e-3}, (2, 3, 4)),
    (CAPPED27_FULL, "hex27", "full", {}, (3, 4, 5)),
    ({"d": 10, "l_over_d": 2, "L_over_l": 1.5, "D_over_d": 2.5, "n_arc": 1}, "hex27", "full",
     {"eps_par": 0.1, "nv_vm": 1e-3}, (2, 3, 4)),
]


@pytest.mark.slow
@pytest.mark.parametrize("cell, element, formulation, params, ms", FULL)
@pytest.mark.parametrize("m_run", [1, 2, 3])
def test_estimate_within_factor_3_full_set(cell, element, formulation, params, ms, m_run):
    if m_run >= ms[0]:
        pytest.skip("the run must be coarser than the reference meshes")
    _check_factor_3(cell, element, formulation, params, ms, m_run)


# ---------------------------------------------------------------- options and target_error
def test_none_says_not_estimated():
    out = scene({"d": 10, "l": 30, "L": 30, "D_over_d": 2}, 1, error_estimate="none").run(None)
    assert math.isnan(out["err_A"]) and out["headline"]["error estimate"].startswith("not estimated")
    assert out["estimate_s"] == 0


def test_auto_refuses_an_expensive_finer_companion_and_says_why():
    s = scene({"d": 10, "l_over_d": 2, "L_over_l": 2, "D_over_d": 2, "n_arc": 1}, 1, error_max_unknowns=10)
    out = s.run(None)
    assert math.isnan(out["err_A"]) and "error_max_unknowns = 10" in out["headline"]["error estimate"]


def test_the_finer_companion_is_sized_as_the_solver_will_solve_it():
    """A through fiber is solved as its z-invariant problem: the size check of the finer companion
    counts its node columns (3 per column off the fiber), not the 3-D nodes, and the count bounds
    the solve's own unknowns (the periodic ties remove the rest); in 3-D it is 3 per free node."""
    cell = {"d": 10, "l": 30, "L": 30, "D_over_d": 2}
    s = scene(cell, 2)
    n = CompanionEstimator.unknowns(s.geometry, s.solver)
    n3 = CompanionEstimator.unknowns(s.geometry)
    assert n < n3
    mesh = s.geometry.build()
    free = mesh.n_points - len(mesh.point_sets["fiber"])
    assert n3 == 3 * free
    solved = s.solver.solve(s.problem()).stats["mesh"]["n_unknowns"]
    assert 0.5 * n < solved <= n
    # admitted on the count it will solve: a limit between the two counts
    out = scene(cell, 1, error_max_unknowns=(n + n3) // 2).run(None)
    assert math.isfinite(out["err_A"]) and out["error_method"] == "refine 1 against refine 2"


def test_companions_are_the_coarser_meshes():
    est = CompanionEstimator()
    assert est.companion_factors(1) == [2] and est.companion_factors(2) == [1]
    assert est.companion_factors(4) == [3, 2]
    assert CompanionEstimator("finer").companion_factors(3) == [4]


def _target_run(tmp_path, cell, params, target, **kw):
    """A target_error run from a hex8 refine 1 case, and run.json's record of the choice."""
    import json

    from gelkit.output import RunContext

    run = RunContext(tmp_path)
    out = scene(cell, 1, target_error=target, name="t", **params, **kw).run(run)
    run.finish(out)
    return out, json.loads((tmp_path / "run.json").read_text())["records"]["target_error"]


def test_target_error_predicts_the_cheapest_family_on_a_through_fiber(tmp_path):
    """A prestretched through fiber at D/d = 2.7, target 1e-7 on A: no cheap run (refine 1, 2 of
    hex8 Q1/P0 and hex27 Q2/P1) meets it; hex8 would need refine > max_refine, so the search
    predicts hex27 Q2/P1 refine 3 and its own estimate (from refine 2, 1) verifies it. The true
    error, against Richardson of hex27 Q2/P1 refine 4, 5 (finer than any mesh the search ran),
    meets the target, and run.json records the choice and why."""
    cell, params = {"d": 10, "l": 30, "L": 30, "D_over_d": 2.7}, {"eps_par": 0.05}
    target = 1e-7
    out, rec = _target_run(tmp_path, cell, params, target)
    m = out["target_refine"]
    assert out["err_A"] <= target and out["refine"] == m >= 3
    assert out["target_discretisation"] == "hex27/mixed" and out["walk_s"] >= out["run_s"]
    assert rec["chosen"] == {"discretisation": "hex27/mixed", "element": "hex27", "formulation": "mixed",
                             "refine": m, "error": out["err_A"], "seconds": out["run_s"]}
    assert rec["reason"].startswith("predicted cheapest: hex27/mixed") and "max_refine" in rec["reason"]
    assert set(rec["families"]) == {"hex8/mixed", "hex27/mixed"}
    assert rec["families"]["hex8/mixed"]["solves"]["2"]["error"] > target  # its cheap runs miss it
    vals = [_values(cell, k, "hex27", "mixed", params)["A"] for k in (m + 1, m + 2)]
    ref = richardson(vals, [1 / (m + 1), 1 / (m + 2)], nominal=NOMINAL_ORDER["hex27", "mixed"])
    assert ref["uncertainty"] < 0.3 * target
    assert abs(out["A"] - ref["value"]) <= target


def test_target_error_is_met_on_a_capped_cell_the_test_did_not_tune(tmp_path):
    """A capped cell (l/d = 2.5, L/l = 1.6, D/d = 2.2, Nv/Vm = 5e-4), target 1e-3 on A: the
    cheapest cheap run that meets it is the answer. Its true error is bounded against hex27
    Q2/P1 refine 3 (one mesh finer than the search ran) plus three times that mesh's own
    estimate (the estimator's validated factor)."""
    cell = {"d": 10, "l_over_d": 2.5, "L_over_l": 1.6, "D_over_d": 2.2, "n_arc": 1}
    params, target = {"nv_vm": 5e-4}, 1e-3
    out, rec = _target_run(tmp_path, cell, params, target)
    assert out["err_A"] <= target and rec["chosen"]["refine"] == out["refine"] <= 2
    assert rec["reason"].startswith("the cheap runs already meet the target")
    assert rec["chosen"]["discretisation"] == out["target_discretisation"] in rec["reason"]
    ref = scene(cell, 3, "hex27", "mixed", **params).run(None)
    assert 3 * ref["err_A"] < 0.3 * target
    assert abs(out["A"] - ref["A"]) + 3 * ref["err_A"] <= target


def test_target_error_on_one_family_walks_on_when_the_prediction_misses(tmp_path):
    """Only hex8 Q1/P0: refine 2 of the through fiber misses 1e-4; the prediction from it (order
    2) gives the first refine to try, and the search ends at a mesh whose own estimate meets the
    target, estimated from its coarser companions; the true error (Richardson of finer hex8
    meshes) meets it too."""
    cell, params = {"d": 10, "l": 30, "L": 30, "D_over_d": 2.7}, {"eps_par": 0.05}
    target = 1e-4
    out, rec = _target_run(tmp_path, cell, params, target, target_candidates=["hex8/mixed"])
    m = out["target_refine"]
    assert out["err_A"] <= target and m >= 3 and out["target_discretisation"] == "hex8/mixed"
    first = rec["families"]["hex8/mixed"]["predictions"][0]
    assert first["from_refine"] == 2 and first["refine"] >= 3 and m >= first["refine"]
    assert out["error_method"] == f"refine {m} against refine {m - 1}, refine {m - 2}"
    ref = _reference(cell, "hex8", "mixed", params, (m + 1, m + 2, m + 3))
    assert abs(out["A"] - ref["A"]["value"]) <= target


def _case(**scene_kw):
    return {"scene": {"kind": "cell", **scene_kw}, "model": {"kind": "constant-chi"},
            "geometry": {"kind": "fiber-cell", "d": 10.0, "l": 30.0, "L": 30.0, "D_over_d": 2.0,
                         "element": "hex8"},
            "solver": {"kind": "hex-fe", "tol": 1e-8}}


def test_target_below_the_newton_tolerance_is_refused_at_validation():
    with pytest.raises(CaseError, match=r"scene.target_error: must be at least 1.0e-07 .*got 1e-09"):
        validate_case(_case(target_error=1e-9), "t.toml")
    with pytest.raises(CaseError, match="needs an error estimate"):
        validate_case(_case(target_error=1e-3, error_estimate="none"), "t.toml")
    validate_case(_case(target_error=1e-6), "t.toml")


def test_target_beyond_the_memory_is_refused(monkeypatch):
    import gelkit_builtins.scenes.cell as cell_mod

    monkeypatch.setattr(cell_mod, "available_memory", lambda: 300 * cell_mod.BYTES_PER_UNKNOWN)
    s = scene({"d": 10, "l": 30, "L": 30, "D_over_d": 2}, 1, target_error=1e-7)
    with pytest.raises(MemoryError, match="target_error = 1e-07 on A not reached: hex8/mixed: refine .* GiB available"):
        s.run(None)


# ---------------------------------------------------------------- extremum errors
def test_vertex_of_a_parabola():
    assert vertex((0.0, 1.0, 3.0), [-(x - 1.3) ** 2 for x in (0.0, 1.0, 3.0)]) == pytest.approx(1.3)


def test_extremum_location_error_from_value_errors_and_curvature():
    """y = 1 - c (x - x0)^2 on a bracket of spacing h: value errors e move the parabola's vertex by
    at most sum_i |dx*/dy_i| e, which is the largest shift over every sign pattern of +-e (to
    first order); the value's error is e plus the parabola's drop over xtol."""
    c, x0, h, e = 2.0, 3.0, 0.25, 1e-4
    xs = (x0 - h, x0, x0 + h)
    ys = [1 - c * (x - x0) ** 2 for x in xs]
    found = Extremum(x0, 1.0, False, 3, True, tuple(zip(xs, ys)))
    verr, xerr = extremum_errors(found, dict.fromkeys(xs, e), xtol=1e-6)
    worst = max(abs(vertex(xs, [y + s * e for y, s in zip(ys, signs)]) - x0)
                for signs in [(a, b, d) for a in (-1, 1) for b in (-1, 1) for d in (-1, 1)])
    assert xerr == pytest.approx(worst, rel=1e-3)
    assert verr == pytest.approx(e + c * 1e-12, rel=1e-6)
    # a coarse search: its xtol dominates
    assert extremum_errors(found, dict.fromkeys(xs, 1e-12), xtol=0.05)[1] == 0.05


def test_a_failed_companion_leaves_the_run_and_says_so(monkeypatch):
    """A companion solve that does not converge costs the estimate, not the run."""
    from gelkit.errors import ConvergenceError

    s = scene({"d": 10, "l": 30, "L": 30, "D_over_d": 2}, 2)

    def fail(geometry):
        raise ConvergenceError("load step 3 failed", step=3)

    est = s.estimator().estimate(s, {q: 1.0 for q in ("alpha_perp", "alpha_par", "A", "mean_phi")}, fail)
    assert not est.estimated and "companion solve on refine 1 failed: load step 3 failed" in est.note
    assert len(est.companions) == 1


def test_sweep_points_and_refined_extremum_carry_errors(tmp_path):
    """A refine search for the maximum of A on a small capped cell (hex8 refine 2, companion
    refine 1): every point of sweep.csv has its estimate, and the extremum in refined.csv has the
    error of its value and of its location (at least the search's xtol)."""
    import csv

    from gelkit import sweep
    from gelkit.output import RunContext

    data = {"scene": {"kind": "cell"}, "model": {"kind": "constant-chi"},
            "geometry": {"kind": "fiber-cell", "d": 10.0, "l_over_d": 3.0, "L_over_l": 1.5, "D_over_d": 2.0,
                         "element": "hex8", "refine": 2, "n_arc": 1},
            "solver": {"kind": "hex-fe", "formulation": "mixed", "tol": 1e-9},
            "sweep": {"executor": "serial", "parameters": {"geometry.D_over_d": [1.6, 2.6, 4.0]},
                      "refine": [{"over": "geometry.D_over_d", "maximize": "A", "max_evals": 3, "xtol": 0.05}]}}
    run = RunContext(tmp_path, case={}, case_file="sweep.toml", quiet=True)
    out = sweep.run_sweep(data, "sweep.toml", tmp_path, run)
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert len(rows) == 3 and all(float(r["err_A"]) > 0 and float(r["estimate_s"]) > 0 for r in rows)
    (ext,) = out["refined"]
    assert not ext["on_boundary"], "the maximum of A lies inside the grid for this cell"
    grid_err = min(float(r["err_A"]) for r in rows)
    assert ext["err_A"] >= 0.5 * grid_err and ext["err_geometry.D_over_d"] >= 0.05
    table = list(csv.DictReader(open(tmp_path / "refined.csv")))
    assert {"err_A", "err_geometry.D_over_d"} <= set(table[0])
    # the sweep figure draws them: error bars on every panel, the extremum's in x and y
    from matplotlib.container import ErrorbarContainer

    from gelkit.runner import sweep_plot
    from gelkit_builtins.scenes.cell_plots import plot_sweep

    fig = plot_sweep(out["rows"], ["geometry.D_over_d"], out["refined"])
    bars = [[c for c in ax.containers if isinstance(c, ErrorbarContainer)] for ax in fig.axes]
    assert [len(b) for b in bars] == [1, 1, 2]
    assert bars[2][1].has_xerr and bars[2][1].has_yerr
    generic = sweep_plot(out["rows"], ["geometry.D_over_d"], out["refined"])
    assert all(any(isinstance(c, ErrorbarContainer) for c in ax.containers) for ax in generic.axes[:3])


def test_a_run_writes_its_error_against_run_time(tmp_path):
    """NAME_error.csv has the run (its errors and seconds) and each companion (its seconds and
    values); run.json records the same under error_estimate."""
    import csv
    import json

    from gelkit.output import RunContext

    run = RunContext(tmp_path)
    out = scene({"d": 10, "l": 30, "L": 30, "D_over_d": 2.5}, 3, name="c").run(run)
    run.finish(out)
    rows = list(csv.DictReader(open(tmp_path / "c_error.csv")))
    assert [(r["solve"], r["refine"]) for r in rows] == [("run", "3"), ("companion", "2"), ("companion", "1")]
    assert float(rows[0]["err_A"]) == pytest.approx(out["err_A"]) and float(rows[0]["seconds"]) > 0
    assert sum(float(r["seconds"]) for r in rows[1:]) == pytest.approx(out["estimate_s"])
    # the companions' own values reproduce the estimate (Richardson with the order used)
    a = {int(r["refine"]): float(r["A"]) for r in rows}
    assert out["err_A"] == pytest.approx(abs(a[3] - a[2]) / (1.5 ** out["error_order"] - 1), rel=1e-9)
    rec = json.loads((tmp_path / "run.json").read_text())["records"]["error_estimate"]
    assert [c["refine"] for c in rec["companions"]] == [2, 1] and rec["errors"]["A"] == pytest.approx(out["err_A"])


# ---------------------------------------------------------------- cell-field's stress range
def test_cell_field_stress_range_carries_its_estimate(tmp_path):
    """Scene cell-field on a through fiber (hex8 Q1/P0 refine 2, companion refine 1): the
    smallest sigma_zz over the cells carries an estimate at the stress order 1 that lies within a
    factor of 3 of its true error (Richardson limit, observed order, of refine 3, 4, 5); the range's
    errors reach NAME_error.csv, run.json and the headline."""
    from gelkit_builtins.scenes.cell_field import CellField, FieldCell

    from gelkit.output import RunContext

    cell = {"d": 10, "l": 30, "L": 30, "D_over_d": 3}
    run = RunContext(tmp_path, case={}, quiet=True)
    solver = HexFESolver(HexFESolver.Params(formulation="mixed", tol=1e-10))
    sc = CellField(CellField.Params(output_steps="none"), ConstantChi(),
                   FiberCell(FiberCell.Params(**cell, element="hex8", refine=2)), solver)
    out = sc.run(run)
    key = "sigma_zz_min_over_nv_vm"
    est = out["err_" + key]
    fine = []
    for m in (3, 4, 5):
        f = FieldCell(CellContraction.Params(error_estimate="none", output_steps="none"), ConstantChi(),
                      FiberCell(FiberCell.Params(**cell, element="hex8", refine=m)), solver, "zz")
        f.run(None)
        fine.append(f.run_values[key])
    r = richardson(fine, [1 / 3, 1 / 4, 1 / 5])
    assert r["observed"] and 0.5 < r["order"] < 2, r
    true = abs(out[key] - r["value"])
    assert 1 / 3 <= est / true <= 3, (est, true, r)
    assert out["err_sigma_zz_max_over_nv_vm"] > 0
    assert "+- " in out["headline"]["sigma_zz/(Nv/Vm) range"]
    text = (tmp_path / "cell_error.csv").read_text().splitlines()
    assert "err_" + key in text[0].split(",") and len(text) == 3
    assert run.records["error_estimate"]["errors"][key] == est
