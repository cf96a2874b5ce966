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


def test_elastic_through_fiber_contrast_coarse(tmp_path):
    """Fig. 5 cell (D/d = 3) at hex8 level 0: A rises with c towards the rigid value; A reaches
    99 % of it where the 1/c asymptote says; the figure is written."""
    out, run = run_scene("elastic_fiber_fig5_Dd3.toml", tmp_path,
                         scene={"contrasts": [1.0, 100.0, 1e4], "search_rtol": RTOL},
                         geometry={"element": "hex8", "n_arc": 1})
    grid = _check_thresholds(out, run, 1e4)
    assert out["alpha_par_rigid"] == pytest.approx(1.0, abs=1e-12)   # a rigid through fiber
    assert 20 < out["contrast_95pct"] < out["contrast_99pct"] < 1e3
    assert grid[0]["A"] == pytest.approx(1.0, abs=0.01)
    assert (tmp_path / "contrast.png").stat().st_size > 10_000
    assert (tmp_path / "thresholds.csv").read_text().count("\n") == 3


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
