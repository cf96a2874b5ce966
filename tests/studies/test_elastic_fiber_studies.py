"""Coarse runs of the shipped elastic-fiber studies (scene ``fiber-contrast``): A against the
stiffness contrast for the Fig. 5 through fiber and the Fig. 7 capped fiber, and Fig. 7 at
finite contrasts. Each threshold contrast is checked against the 1/c asymptote of the rigid
limit, A_rigid - A(c) ~ C/c, with C measured at the largest contrast of the run."""

import copy

import numpy as np
import pytest

from gelkit.case import validate_case
from gelkit.output import RunContext

from .conftest import by, coarse, run_coarse, shipped


def run_scene(name, tmp_path, scene=None, geometry=None):
    data = copy.deepcopy(shipped(name))
    data["scene"].update(scene or {})
    if "level" in (geometry or {}):
        data["geometry"].pop("refine", None)   # a level given replaces the shipped refine
    data["geometry"].update(geometry or {})
    run = RunContext(tmp_path, case={}, quiet=True)
    out = validate_case(data, name).build().run(run)
    return out, run


RTOL = 0.05     # search tolerance of the coarse runs (relative, in c)


def _check_thresholds(out, run, c_large):
    rows = run.records["fiber_contrast"]["rows"]
    grid = sorted((r for r in rows if r["kind"] == "grid"), key=lambda r: r["contrast"])
    A = np.array([r["A"] for r in grid])
    assert np.all(np.diff(A) > 0) and A[-1] < out["A_rigid"]
    C = c_large * (out["A_rigid"] - out[f"A_c{c_large:g}"])          # A_rigid - A ~ C / c
    for t in run.records["fiber_contrast"]["thresholds"]:
        f, c = t["fraction"], t["contrast"]
        # c within RTOL: A within dA/dln c * RTOL = (A_rigid - A) RTOL of its target
        assert t["A"] == pytest.approx(f * out["A_rigid"], abs=1.5 * RTOL * (1 - f) * out["A_rigid"])
        if f >= 0.99:                                                 # in the asymptotic range
            assert c == pytest.approx(C / ((1 - f) * out["A_rigid"]), rel=0.1)
    return grid


def _threshold_on(sc, m, f, c0, slope):
    """The contrast where A = f A_rigid on refine m of the scene's cell (no estimate): secant
    iterations in ln c from c0, the first step with ``slope`` (dA/d ln c of a coarser mesh),
    to 1e-3 in ln c."""
    import math

    from gelkit_builtins.scenes.fiber_contrast import FiberContrast

    p = sc.params.model_copy(update={"error_estimate": "none"})
    geo = type(sc.geometry)(sc.geometry.params.model_copy(update={"level": 0, "refine": m}))
    fine = FiberContrast(p, sc.model, geo, sc.solver)
    target = f * fine.solve(None, "rigid")["A"]
    g = lambda x: fine.solve(math.exp(x), "t")["A"] - target
    x0, g0 = math.log(c0), g(math.log(c0))
    x1 = x0 - g0 / slope
    g1 = g(x1)
    while abs(x1 - x0) > 1e-3:
        x0, x1, g0 = x1, x1 - g1 * (x1 - x0) / (g1 - g0), g1
        g1 = g(x1)
    return math.exp(x1)


def test_elastic_through_fiber_contrast_coarse(tmp_path):
    """Fig. 5 cell (D/d = 3) at hex8 level 0: A rises with c towards the rigid value; A reaches
    99 % of it where the 1/c asymptote says; the figure is written.

    Every quantity carries its estimate (refine 1 against its companion refine 2): the CSV rows,
    the thresholds and the summary; run.json records the method and its cost. The 95 %
    threshold's estimate (signed estimates of A(c*) and A_rigid, plus the search tolerance) lies
    within a factor of 3 of its true error, the distance to the threshold of refine 3 (whose own
    error is about 1/9 of refine 1's at order 2)."""
    out, run = run_scene("elastic_fiber_fig5_Dd3.toml", tmp_path,
                         scene={"contrasts": [1.0, 100.0, 1e4], "search_rtol": RTOL},
                         geometry={"element": "hex8", "n_arc": 1})
    grid = _check_thresholds(out, run, 1e4)
    assert out["alpha_par_rigid"] == pytest.approx(1.0, abs=1e-12)   # a rigid through fiber
    assert 20 < out["contrast_95pct"] < out["contrast_99pct"] < 1e3
    assert grid[0]["A"] == pytest.approx(1.0, abs=0.01)
    assert (tmp_path / "contrast.png").stat().st_size > 10_000
    assert (tmp_path / "thresholds.csv").read_text().count("\n") == 3
    # the error estimates
    rows = run.records["fiber_contrast"]["rows"]
    assert all(r["err_A"] > 0 and r["error_method"] == "refine 1 against refine 2" for r in rows)
    header = (tmp_path / "contrast.csv").read_text().splitlines()[0].split(",")
    assert {"err_alpha_perp", "err_alpha_par", "err_A", "error_method", "estimate_s", "err_A_over_rigid"} <= set(header)
    assert {"err_contrast", "err_A"} <= set((tmp_path / "thresholds.csv").read_text().splitlines()[0].split(","))
    cost = run.records["fiber_contrast"]["error_estimate"]
    assert cost["estimate_seconds"] > 0 and cost["solves"] == len(rows)
    assert out["err_A_rigid"] > 0 and out["err_A_c100"] > 0
    c1, err = out["contrast_95pct"], out["err_contrast_95pct"]
    near = sorted((r for r in rows if r["kind"] == "search 0.95"), key=lambda r: abs(np.log(r["contrast"] / c1)))[:2]
    slope = (near[1]["A"] - near[0]["A"]) / np.log(near[1]["contrast"] / near[0]["contrast"])
    data = copy.deepcopy(shipped("elastic_fiber_fig5_Dd3.toml"))
    data["geometry"].update(element="hex8", n_arc=1)
    c3 = _threshold_on(validate_case(data, "x").build(), 3, 0.95, c1, slope)
    assert 1 / 3 <= err / abs(c1 - c3) <= 3, (err, c1, c3)


def test_elastic_capped_fiber_contrast_coarse(tmp_path):
    """Fig. 7 cell (l/d = 20) at hex8 level 0, n_arc = 1: the same monotone approach and 99 %
    threshold on a capped fiber."""
    out, run = run_scene("elastic_fiber_fig7_ld20.toml", tmp_path,
                         scene={"contrasts": [100.0, 1e4], "fractions": [0.99], "search_rtol": RTOL, "plot": False},
                         geometry={"level": 0, "n_arc": 1})
    _check_thresholds(out, run, 1e4)
    assert out["A_rigid"] > 1.2


def test_fig7_at_finite_contrasts_coarse(tmp_path):
    """Fig. 7 at l/d = 5 and 20 with n_arc = 1: at every l/d a stiffer fiber gives a larger A, all
    below the rigid curve, and A rises with l/d on every curve."""
    name = "elastic_fiber_fig7_aspect_ratio.toml"
    data = coarse(name, {"geometry.l_over_d": [5.0, 20.0]}, geometry={"n_arc": 1},
                  scene={"contrasts": [1e2, 1e4]})
    out = run_coarse(data, name, tmp_path)
    rows = by(out["rows"], "geometry.l_over_d")
    assert len(rows) == 2
    for r in rows:
        assert r["A_c100"] < r["A_c10000"] < r["A_rigid"]
    for key in ("A_c100", "A_c10000", "A_rigid"):
        assert rows[1][key] > rows[0][key]
    from gelkit_builtins.scenes.fiber_contrast import plot_sweep

    assert plot_sweep(out["rows"], ["geometry.l_over_d"], []) is not None


@pytest.mark.slow
@pytest.mark.parametrize("name, c95, c99", [("elastic_fiber_fig5_Dd3.toml", (30, 80), (200, 400)),
                                            ("elastic_fiber_fig7_ld20.toml", (70, 200), (450, 1100))])
def test_elastic_fiber_contrast_full(name, c95, c99, tmp_path):
    """The shipped contrast studies: monotone approach to the rigid values over c = 1 .. 1e6,
    the difference at c = 1e6 of order 1e-5 (1/c), and the 99 % threshold on its 1/c asymptote."""
    from gelkit.runner import run_case

    from .conftest import CASES

    info = run_case(CASES / name, out=tmp_path / "o")
    s = info["summary"]
    rows = [r for r in info["records"]["fiber_contrast"]["rows"] if r["kind"] == "grid"]
    A = np.array([r["A"] for r in sorted(rows, key=lambda r: r["contrast"])])
    assert np.all(np.diff(A) > 0) and 0 < s["A_rigid"] - A[-1] < 2e-5
    assert c95[0] < s["contrast_95pct"] < c95[1] and c99[0] < s["contrast_99pct"] < c99[1]
    C = 1e4 * (s["A_rigid"] - s["A_c10000"])
    assert s["contrast_99pct"] == pytest.approx(C / (0.01 * s["A_rigid"]), rel=0.1)


@pytest.mark.slow
def test_fig7_at_finite_contrasts_full(tmp_path):
    """Fig. 7 at c = 1e2, 1e3, 1e4: below the rigid curve at every l/d, and the shortfall grows
    with l/d (a longer fiber carries more load and must be stiffer)."""
    from gelkit.runner import run_case

    from .conftest import CASES

    info = run_case(CASES / "elastic_fiber_fig7_aspect_ratio.toml", out=tmp_path / "o")
    rows = by(info["summary"]["rows"], "geometry.l_over_d")
    short = np.array([1 - r["A_c100"] / r["A_rigid"] for r in rows])
    assert all(r["A_c100"] < r["A_c1000"] < r["A_c10000"] < r["A_rigid"] for r in rows)
    assert np.all(np.diff(short) > 0)
