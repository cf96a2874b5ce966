"""The full FE studies of the paper as shipped (marked slow: minutes to tens of minutes each on
2 cores; run with ``pytest -m slow tests/studies``). Each runs its case file unchanged and checks
the paper's claims on the result; the measured numbers are in the issue-5 report."""

import math

import numpy as np
import pytest

from gelkit.runner import run_case

from .conftest import CASES, by

pytestmark = pytest.mark.slow

LOWER = 0.71614


def _groups(rows, key):
    out = {}
    for r in rows:
        out.setdefault(r[key], []).append(r)
    return out


def test_fig5_full(tmp_path):
    info = run_case(CASES / "fig5_through_fiber.toml", out=tmp_path / "o")
    rows = by(info["summary"]["rows"], "geometry.D_over_d")
    assert len(rows) == 12
    ap = np.array([r["alpha_perp"] for r in rows])
    assert np.all(np.diff(ap) < 0) and np.all(ap > LOWER) and ap[-1] - LOWER < 5e-3
    assert all(abs(r["alpha_par"] - 1) < 1e-10 for r in rows)


def test_fig6_full(tmp_path):
    """Every point converges; A has an interior maximum for every L/l > 1 and it rises as L/l
    falls; alpha_par -> 1 as L/l -> 1; the minimum of alpha_perp moves to larger D/d as L/l falls
    (the paper's Fig. 6b arrow)."""
    info = run_case(CASES / "fig6_capped_fibers.toml", out=tmp_path / "o")
    s = info["summary"]
    rows = s["rows"]
    assert [r["point"] for r in rows if r["status"] != "ok"] == []
    ref = {f["geometry.L_over_l"]: f for f in s["refined"] if f["extremum"] == "max A"}
    ap_min = {f["geometry.L_over_l"]: f for f in s["refined"] if f["extremum"] == "min alpha_perp"}
    capped = sorted(k for k in ref if k > 1.0)
    assert ref[1.0]["on_boundary"] and ap_min[1.0]["on_boundary"]
    for k in capped:
        assert not ref[k]["on_boundary"] and not ap_min[k]["on_boundary"]
        assert ref[k]["converged"] and ap_min[k]["converged"]
    amax = [ref[k]["A"] for k in capped]
    assert all(a > b for a, b in zip(amax, amax[1:]))       # rises as L/l falls
    at_min = [ap_min[k]["geometry.D_over_d"] for k in capped]
    assert all(a > b for a, b in zip(at_min, at_min[1:]))   # moves out as L/l falls
    g = _groups(rows, "geometry.L_over_l")
    mean_par = [np.mean([r["alpha_par"] for r in g[k]]) for k in capped]
    assert all(a > b for a, b in zip(mean_par, mean_par[1:]))  # alpha_par -> 1 as L/l -> 1
    assert all(abs(r["alpha_par"] - 1) < 1e-10 for r in g[1.0])


def test_fig6_near_through_full(tmp_path):
    """Between L/l = 1.05 and 1.02 the maximum of A leaves D/d ~ 3.5 for larger D/d."""
    info = run_case(CASES / "fig6_near_through.toml", out=tmp_path / "o")
    s = info["summary"]
    assert [r["point"] for r in s["rows"] if r["status"] != "ok"] == []
    ref = {f["geometry.L_over_l"]: f for f in s["refined"] if f["extremum"] == "max A"}
    assert not ref[1.05]["on_boundary"] and not ref[1.02]["on_boundary"]
    assert 3.0 < ref[1.05]["geometry.D_over_d"] < 4.0
    assert ref[1.02]["geometry.D_over_d"] > ref[1.05]["geometry.D_over_d"] + 0.5
    assert ref[1.02]["A"] > ref[1.05]["A"]


def test_fig7_full(tmp_path):
    info = run_case(CASES / "fig7_aspect_ratio.toml", out=tmp_path / "o")
    rows = by(info["summary"]["rows"], "geometry.l_over_d")
    apar = np.array([r["alpha_par"] for r in rows])
    A = np.array([r["A"] for r in rows])
    assert 0.8 < apar[0] < 0.85 and apar[-1] > 0.93        # paper: just above 0.8 .. ~0.96
    assert np.all(np.diff(apar) > 0) and np.all(np.diff(A) > 0)


def test_figS4_full(tmp_path):
    from gelkit_builtins.scenes.cell_plots import lower_limit

    info = run_case(CASES / "figS4_prestretched.toml", out=tmp_path / "o")
    for eps, grp in _groups(info["summary"]["rows"], "scene.eps_par").items():
        grp = by(grp, "geometry.D_over_d")
        ap = np.array([r["alpha_perp"] for r in grp])
        assert np.all(np.diff(ap) < 0) and np.all(ap > lower_limit(grp[0]))


def test_figS6_full(tmp_path):
    """The maximum of A over D/d at Nv/Vm = 1e-4, 1e-3, 1e-2 (paper: it does not move)."""
    info = run_case(CASES / "figS6_nv_vm.toml", out=tmp_path / "o")
    ref = info["summary"]["refined"]
    assert len(ref) == 3 and not any(f["on_boundary"] for f in ref)
    where = [f["geometry.D_over_d"] for f in ref]
    assert max(where) - min(where) < 1.0


@pytest.mark.parametrize("case", ["convergence_fig5_Dd3.toml", "convergence_fig7_ld20.toml"])
def test_convergence_studies(tmp_path, case):
    info = run_case(CASES / case, out=tmp_path / "o")
    s = info["summary"]
    orders = {r["variant"]: r for r in s["richardson"] if r["quantity"] == "A"}
    assert set(orders) == {"hex8-mixed", "hex8-full", "hex27-full", "hex27-mixed"}
    assert all(math.isfinite(r["order"]) for r in orders.values())
    assert s["cheapest"]["0.001"] is not None
    # at least four meshes per variant, and the locking-free variants agree on the limit
    assert all(len(r["values"].split()) >= 4 for r in orders.values()), orders
    q2, q1 = orders["hex27-mixed"], orders["hex8-mixed"]
    assert q2["order_observed"] and q1["order_observed"]
    assert abs(q2["extrapolated"] - q1["extrapolated"]) <= 3 * (q2["uncertainty"] + q1["uncertainty"])
