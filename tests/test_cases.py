"""Every shipped case validates; the analytic ones run and give their key number."""

from pathlib import Path

import pytest

from gelkit.runner import load_case
from gelkit.runner import run_case

CASES = Path(__file__).resolve().parents[1] / "cases"
ALL = sorted(CASES.glob("*.toml"))


@pytest.mark.parametrize("case", ALL, ids=[c.stem for c in ALL])
def test_shipped_case_validates(case):
    load_case(case)


def test_fig2_case_reproduces_the_paper_peak(tmp_path):
    info = run_case(CASES / "fig2_amax_map.toml", out=tmp_path / "o")
    peak = info["summary"]["peaks"][0]
    assert peak["nv_vm"] == 1e-2 and abs(peak["A_max_peak"] - 1.54) < 0.005  # paper section 3.2
    assert peak["eps_par_at_peak"] == 1.0
    assert (tmp_path / "o" / "amax_nv_vm_1e-02.png").stat().st_size > 10_000


def test_fig1b_case_meets_at_phi_c(tmp_path):
    from gelkit_builtins.theory.flory_rehner import chi_free

    info = run_case(CASES / "fig1b_chi_phi.toml", out=tmp_path / "o")
    assert float(info["summary"]["chi_at_phi_c"]["0.125"]) == pytest.approx(chi_free(0.125, 1e-3))


def test_fig3_case_peo_peak_moves_against_constant_chi(tmp_path):
    info = run_case(CASES / "fig3_peo_amax.toml", out=tmp_path / "o")
    peo, ref = info["summary"]["peaks"][0], info["summary"]["peaks_constant_chi"][0]
    # paper section 3.3: the prestretch mechanism still works, but the maximum shifts
    assert peo["A_max_peak"] > peo["bound"] and peo["max_A_max_eps_le_0"] < peo["bound"]
    assert peo["phi_i_at_peak"] != ref["phi_i_at_peak"]


def _cell_points(case):
    """(point, built scene) of every sweep point of a shipped ``cell`` case (the case itself if
    it has no sweep)."""
    import tomllib

    from gelkit.case import validate_case
    from gelkit.sweep.spec import apply, expand, parse_spec

    data = tomllib.loads(case.read_text())
    points = expand(parse_spec(data, str(case))) if "sweep" in data else [{}]
    for point in points:
        yield point, validate_case(apply(data, point), str(case)).build()


FE_CELL_CASES = [c for c in ALL if 'kind = "cell"' in c.read_text() and "fiber-cell" in c.read_text()]


@pytest.mark.parametrize("case", FE_CELL_CASES, ids=[c.stem for c in FE_CELL_CASES])
def test_shipped_cell_cases_estimate_every_point_by_default(case):
    """Every point of a shipped FE cell case carries an error estimate with its default settings:
    its mesh has a coarser companion (refine >= 2), or its finer companion is small enough for
    error_estimate = "auto" (the estimator's own rule, no solve)."""
    from gelkit_builtins.scenes.estimate import CompanionEstimator

    for point, scene in _cell_points(case):
        est = scene.estimator()
        assert est.mode != "none", f"{case.name} {point}: error_estimate = none"
        m = est.factor(scene.geometry)
        assert m is not None, f"{case.name} {point}: the geometry has no refine family"
        ks = est.companion_factors(m)
        if ks == [m + 1] and est.mode == "auto":
            n = est.unknowns(CompanionEstimator.on_factor(scene.geometry, m + 1))
            assert n <= est.max_unknowns, (f"{case.name} {point}: refine {m} would be 'not estimated' "
                                           f"(its finer companion has {n} unknowns > {est.max_unknowns})")
