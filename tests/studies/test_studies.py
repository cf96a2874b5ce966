"""Coarse variants of the paper's FE studies (Figs. 5, 6, 7, S3-S6) and the convergence scene:
frozen key numbers (explicit tolerances) and the paper's physics beside them.

Each test runs the shipped case file with fewer points at the lowest mesh level, serially; the
full studies are in test_full_studies.py (marked slow)."""

import copy
import math

import numpy as np
import pytest

from gelkit.errors import CaseError
from gelkit.output import RunContext
from gelkit_builtins.theory.flory_rehner import chi_free, phi_constrained_roots

from .conftest import CASES, by, coarse, run_coarse, shipped

NV_VM, PHI_I, ALPHA0 = 1e-4, 0.125, 0.8
CHI_F = float(chi_free(PHI_I / ALPHA0**3, NV_VM))
LOWER = math.sqrt(PHI_I / float(phi_constrained_roots(CHI_F, NV_VM, PHI_I ** (-1 / 3))[..., 0]))
#: FE numbers of these coarse runs are reproducible to round-off; 1e-7 leaves room for BLAS /
#: ordering differences across machines while catching any change of the discretisation
TOL = dict(atol=1e-7, rtol=0.0)


def test_lower_limit_is_the_papers():
    assert LOWER == pytest.approx(0.71614, abs=1e-5)


def test_fig5_coarse(tmp_path, ndarrays_regression):
    """Fig. 5: alpha_perp falls monotonically with D/d towards (and above) the lower limit;
    alpha_par = 1 to 1e-10 for a through fiber."""
    name = "fig5_through_fiber.toml"
    out = run_coarse(coarse(name, {"geometry.D_over_d": [1.5, 3.0, 6.0]}, error_estimate="auto"),
                     name, tmp_path)
    rows = by(out["rows"], "geometry.D_over_d")
    assert len(rows) == 3
    # every point carries its own estimate (refine 1: the finer companion refine 2), in sweep.csv
    import csv

    table = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert {"err_alpha_perp", "err_alpha_par", "err_A", "estimate_s"} <= set(table[0])
    for r in rows:
        assert r["error_method"] == "refine 1 against refine 2"
        assert 0 < r["err_alpha_perp"] < 1e-3 and r["err_alpha_par"] < 1e-9 and r["estimate_s"] > 0
    ap = np.array([r["alpha_perp"] for r in rows])
    assert np.all(np.diff(ap) < 0) and np.all(ap > LOWER)
    for r in rows:
        assert abs(r["alpha_par"] - 1.0) < 1e-10
    ndarrays_regression.check({"alpha_perp": ap, "A": np.array([r["A"] for r in rows])},
                              default_tolerance=TOL)


def test_fig6_coarse(tmp_path, ndarrays_regression):
    """Fig. 6 at level 0 with n_arc = 1 (hex27 Q2/P1, ~1.3k unknowns): A has an interior maximum
    in D/d at L/l = 1.5 (found by the refine search inside the grid); alpha_par = 1 for L/l = 1
    and alpha0 < alpha_par < 1 otherwise."""
    name = "fig6_capped_fibers.toml"
    data = coarse(name, {"geometry.D_over_d": [2.0, 3.5, 6.0], "geometry.L_over_l": [1.0, 1.5]},
                  refine=True, geometry={"n_arc": 1})
    for r in data["sweep"]["refine"]:
        r.update(max_evals=4, xtol=0.2)
    out = run_coarse(data, name, tmp_path)
    rows = out["rows"]
    thr = by([r for r in rows if r["geometry.L_over_l"] == 1.0], "geometry.D_over_d")
    cap = by([r for r in rows if r["geometry.L_over_l"] == 1.5], "geometry.D_over_d")
    for r in thr:
        assert abs(r["alpha_par"] - 1.0) < 1e-10
    assert np.all(np.diff([r["alpha_perp"] for r in thr]) < 0)
    assert all(ALPHA0 < r["alpha_par"] < 1.0 and r["A"] > 1.0 for r in cap)
    A = [r["A"] for r in cap]
    assert A[1] > A[0] and A[1] > A[2]  # interior maximum on the grid
    (ref,) = [f for f in out["refined"] if f["geometry.L_over_l"] == 1.5 and f["extremum"] == "max A"]
    assert not ref["on_boundary"] and 2.0 < ref["geometry.D_over_d"] < 6.0
    # sweep.refine returns the best point it saw, the grid's included; the mesh's element counts
    # change in steps with D, so A(D/d) at a fixed level jumps by about its discretisation error
    # (~1e-3 at this level): the refined maximum is at least the grid's and within that error
    assert A[1] <= ref["A"] < A[1] + 2e-3
    thr_ref = [f for f in out["refined"] if f["geometry.L_over_l"] == 1.0]
    assert len(thr_ref) == 2 and all(f["on_boundary"] for f in thr_ref)  # through: monotone in D/d
    (ap_min,) = [f for f in out["refined"] if f["geometry.L_over_l"] == 1.5 and f["extremum"] == "min alpha_perp"]
    # alpha_par falls with D/d beyond the maximum of A, so alpha_perp has its minimum further out
    assert not ap_min["on_boundary"] and ref["geometry.D_over_d"] < ap_min["geometry.D_over_d"] < 6.0
    assert ap_min["alpha_perp"] <= min(r["alpha_perp"] for r in cap)
    ndarrays_regression.check(
        {"alpha_perp": np.array([r["alpha_perp"] for r in thr + cap]),
         "alpha_par": np.array([r["alpha_par"] for r in thr + cap]),
         "A": np.array([r["A"] for r in thr + cap]),
         "A_max": np.array([ref["A"]]), "D_over_d_at_max": np.array([ref["geometry.D_over_d"]]),
         "alpha_perp_min": np.array([ap_min["alpha_perp"]]),
         "D_over_d_at_alpha_perp_min": np.array([ap_min["geometry.D_over_d"]])},
        default_tolerance=TOL, tolerances={"D_over_d_at_max": dict(atol=1e-4, rtol=0.0),
                                           "D_over_d_at_alpha_perp_min": dict(atol=1e-4, rtol=0.0)})
    from gelkit_builtins.scenes.cell_plots import plot_sweep

    fig = plot_sweep(rows, ["geometry.D_over_d", "geometry.L_over_l"], out["refined"])
    assert len(fig.axes) == 3
    assert [len(ax.get_legend().get_texts()) > 0 for ax in (fig.axes[0], fig.axes[2])] == [True, True]


def test_capped_cases_carry_their_estimate(tmp_path):
    """A shipped capped case on its own mesh (refine 2, one small point: L/l = 1.1, D/d = 1.5)
    with its default error_estimate: the point is estimated against its refine-1 companion, the
    sweep CSV's error columns are filled and run.json records the estimate with its cost."""
    import csv
    import json

    name = "fig6_capped_fibers.toml"
    data = copy.deepcopy(shipped(name))
    assert data["geometry"]["refine"] == 2 and "error_estimate" not in data["scene"]
    data["sweep"].update(parameters={"geometry.D_over_d": [1.5], "geometry.L_over_l": [1.1]},
                         executor="serial")
    data["sweep"].pop("workers", None)
    data["sweep"].pop("refine", None)
    out = run_coarse(data, name, tmp_path)
    (row,) = out["rows"]
    assert row["status"] == "ok" and row["error_method"] == "refine 2 against refine 1"
    (table,) = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    for q in ("alpha_perp", "alpha_par", "A"):
        assert 0 < float(table[f"err_{q}"]) < 1e-3, (q, table[f"err_{q}"])
    assert 0 < float(table["estimate_s"]) < float(table["run_s"])
    (point,) = [p for p in (tmp_path / "points").iterdir() if (p / "run.json").is_file()]
    rec = json.loads((point / "run.json").read_text())["records"]["error_estimate"]
    assert rec["method"] == "refine 2 against refine 1" and rec["companions"][0]["refine"] == 1
    assert all(math.isfinite(rec["errors"][q]) for q in ("alpha_perp", "alpha_par", "A"))


def test_fig6_case_stepping_saves_newton_iterations_on_a_large_cell():
    """The Fig. 6 case's [solver] (load steps grown x1.3 after an easy one, below the default
    x1.5) on its D/d = 8, L/l = 2 cell at level 0: fewer Newton iterations than the same
    settings with the default growth, for the same A to Newton's tolerance (the default's grown
    steps are cut back more often, each cut costing the iterations spent on it;
    bench/bench_fig6_cost.py measures it on the shipped mesh, where this cell gains too)."""
    from gelkit_builtins.fe.solver import HexFESolver
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.models.constant_chi import ConstantChi
    from gelkit_builtins.scenes.cell import CellContraction

    data = shipped("fig6_capped_fibers.toml")
    geo = {k: v for k, v in data["geometry"].items() if k not in ("kind", "refine")}
    geo.update(level=0, D_over_d=8.0, L_over_l=2.0)
    case_solver = {k: v for k, v in data["solver"].items() if k != "kind"}
    assert case_solver["growth"] < HexFESolver.Params().growth
    runs = {}
    for name, solver in (("case", case_solver), ("default growth", {**case_solver, "growth": HexFESolver.Params().growth})):
        sc = CellContraction(CellContraction.Params(output_steps="none", error_estimate="none"), model=ConstantChi(),
                             geometry=FiberCell(FiberCell.Params(**geo)), solver=HexFESolver(HexFESolver.Params(**solver)))
        out = sc.run(None)
        runs[name] = (sc.result.stats["iterations"]["newton"], out["A"], out["stability_verdict"])
    (n_case, A_case, v_case), (n_default, A_default, v_default) = runs["case"], runs["default growth"]
    assert n_case < n_default, runs
    assert A_case == pytest.approx(A_default, abs=1e-8) and v_case == v_default == "stable"


def test_fig6_near_through_coarse(tmp_path, ndarrays_regression):
    """Towards the through fiber the maximum of A leaves for large D/d (at L/l = 1, A = 1/alpha_perp
    grows with D/d): at L/l = 1.05 A still falls from D/d = 3.5 to 5, at L/l = 1.02 it rises."""
    name = "fig6_near_through.toml"
    out = run_coarse(coarse(name, {"geometry.D_over_d": [3.5, 5.0], "geometry.L_over_l": [1.02, 1.05]},
                            geometry={"n_arc": 1}), name, tmp_path)
    A = {L: [r["A"] for r in by([r for r in out["rows"] if r["geometry.L_over_l"] == L], "geometry.D_over_d")]
         for L in (1.02, 1.05)}
    assert len(A[1.02]) == len(A[1.05]) == 2
    assert A[1.02][1] > A[1.02][0] and A[1.05][1] < A[1.05][0]
    assert all(ALPHA0 < r["alpha_par"] < 1.0 for r in out["rows"])
    ndarrays_regression.check({"A_1.02": np.array(A[1.02]), "A_1.05": np.array(A[1.05])},
                              default_tolerance=TOL)


def test_fig7_coarse(tmp_path, ndarrays_regression):
    """Fig. 7 at level 0 with n_arc = 1: longer fibers hold the gel more along their axis
    (alpha_par rises with l/d, from near alpha0 at l/d = 5) and A rises."""
    name = "fig7_aspect_ratio.toml"
    data = coarse(name, {"geometry.l_over_d": [5.0, 20.0]}, geometry={"n_arc": 1})
    data["geometry"].pop("n_gap", None)  # the level-0 layout of the snapshot (conformal O-grid)
    out = run_coarse(data, name, tmp_path)
    rows = by(out["rows"], "geometry.l_over_d")
    apar = np.array([r["alpha_par"] for r in rows])
    A = np.array([r["A"] for r in rows])
    assert ALPHA0 < apar[0] < 0.9 and apar[1] > apar[0] and A[1] > A[0]
    ndarrays_regression.check({"alpha_perp": np.array([r["alpha_perp"] for r in rows]),
                               "alpha_par": apar, "A": A}, default_tolerance=TOL)


def test_figS4_coarse(tmp_path, ndarrays_regression):
    """Fig. S4: prestretched through fiber, alpha_perp falls with D/d above its own lower limit."""
    from gelkit_builtins.scenes.cell_plots import lower_limit

    name = "figS4_prestretched.toml"
    out = run_coarse(coarse(name, {"geometry.D_over_d": [2.0, 6.0], "scene.eps_par": [0.2]}),
                     name, tmp_path)
    rows = by(out["rows"], "geometry.D_over_d")
    assert all(r["chi_bar_is_stimulus"] is True for r in rows)  # constant chi, recorded
    lim = lower_limit(rows[0])
    assert lim is not None and lim < rows[1]["alpha_perp"] < rows[0]["alpha_perp"]
    assert all(abs(r["alpha_par"] - 1.0) < 1e-10 for r in rows)
    ndarrays_regression.check({"alpha_perp": np.array([r["alpha_perp"] for r in rows]),
                               "lower_limit": np.array([lim])}, default_tolerance=TOL)


def test_figS6_coarse(tmp_path, ndarrays_regression):
    """Fig. S6 at level 0 with n_arc = 1: A at three D/d for Nv/Vm = 1e-4 and 1e-2 (snapshot); a stiffer network
    contracts less anisotropically."""
    name = "figS6_nv_vm.toml"
    out = run_coarse(coarse(name, {"geometry.D_over_d": [2.0, 3.5, 6.0], "scene.nv_vm": [1e-4, 1e-2]},
                            geometry={"n_arc": 1}), name, tmp_path)
    A = {nv: [r["A"] for r in by([r for r in out["rows"] if r["scene.nv_vm"] == nv], "geometry.D_over_d")]
         for nv in (1e-4, 1e-2)}
    for nv in A:
        assert A[nv][1] > A[nv][0] and A[nv][1] > A[nv][2]
    ndarrays_regression.check({"A_1e-4": np.array(A[1e-4]), "A_1e-2": np.array(A[1e-2])},
                              default_tolerance=TOL)


def test_figS3_case_matches_eq5_6_7(tmp_path):
    from gelkit.runner import run_case

    info = run_case(CASES / "figS3_homogeneous.toml", out=tmp_path / "o")
    s = info["summary"]
    assert s["points"] >= 40
    assert s["max_abs_d_chi"] < 1e-10 and s["max_abs_d_sigma_over_nv_vm"] < 1e-8
    assert (tmp_path / "o" / "homogeneous.png").stat().st_size > 10_000


def test_figS5_writes_vtu_and_slice(tmp_path):
    """Fig. S5 at level 0: sigma_zz written to VTU and a PNG slice; the gel along the fiber is in
    tension near the fiber (it is held from contracting) and the slice is not empty."""
    import tomllib

    from gelkit.case import validate_case

    data = tomllib.loads((CASES / "figS5_fiber_end_stress.toml").read_text())
    data["geometry"]["level"] = 0
    data["geometry"]["l_over_d"] = 5.0
    case = validate_case(data, "figS5")
    run = RunContext(tmp_path)
    out = case.build().run(run)
    assert out["sigma_zz_max_over_nv_vm"] > 0
    assert (tmp_path / "cell_sigma_zz.png").stat().st_size > 10_000
    assert (tmp_path / "cell.pvd").exists() and list((tmp_path / "cell").glob("cell_*.vtu"))
    # every step file the PVD lists reads back in meshio with its time and the stress field
    import xml.etree.ElementTree as ET

    import meshio

    steps = [(float(d.get("timestep")), tmp_path / d.get("file"))
             for d in ET.parse(tmp_path / "cell.pvd").getroot().iter("DataSet")]
    assert len(steps) >= 2
    for t, vtu in steps:
        m = meshio.read(vtu)
        assert m.cells[0].type == "hexahedron" and m.field_data["TimeValue"][0] == t
        assert np.isfinite(m.cell_data["sigma_zz_over_nv_vm"][0]).all()


def test_slice_y0_tiles_the_gel_on_the_plane():
    """The y = 0 faces of a through-fiber cell tile the gel strip r <= x <= D/2, 0 <= z <= L/2
    exactly (its edges are straight), counter-clockwise, one value per face."""
    from gelkit_builtins.geometry.fiber_cell import FiberCell
    from gelkit_builtins.scenes.cell_field import slice_y0

    mesh = FiberCell(FiberCell.Params(d=10.0, l=30.0, L=30.0, D=40.0, element="hex8", level=1,
                                      n_fiber=3)).build()
    polys, vals = slice_y0(mesh, mesh.points, np.arange(mesh.n_cells, dtype=float))
    x, z = polys[..., 0], polys[..., 1]
    area = 0.5 * (x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z).sum(axis=1)
    assert polys.shape[1:] == (4, 2) and np.all(area > 0)
    assert area.sum() == pytest.approx((20.0 - 5.0) * 15.0, rel=1e-12)
    assert len(set(vals.tolist())) == len(vals) and vals.shape == (len(polys),)


def test_richardson_recovers_order_and_limit():
    from gelkit_builtins.richardson import richardson

    h = 0.5 ** np.arange(4)
    est = richardson(2.0 + 0.3 * h**2 - 0.1 * h**3)
    assert est["observed"] and est["order"] == pytest.approx(2.0, abs=0.2)
    assert abs(est["value"] - 2.0) < 2e-3 and est["uncertainty"] > 0
    assert richardson([1.0, 1.0, 1.0])["uncertainty"] == 0.0
    two = richardson([1.1, 1.025], nominal=2.0)
    assert not two["observed"] and two["value"] == pytest.approx(1.0, abs=1e-12)
    osc = richardson([1.0, 1.1, 1.05, 1.06], nominal=4.0)
    assert not osc["observed"] and osc["order"] == 4.0


def test_richardson_on_any_decreasing_mesh_sizes():
    """h = 1/m for m = 1, 2, 3, 4: the order and limit of an exact power law come back to
    round-off; with halving sizes the general root equals the closed form log2 of the ratio."""
    from gelkit_builtins.richardson import observed_order, richardson

    h = 1.0 / np.arange(1, 5)
    est = richardson(2.0 + 0.3 * h**2.5, h)
    assert est["observed"] and est["orders"] == pytest.approx([2.5, 2.5], abs=1e-9)
    assert est["value"] == pytest.approx(2.0, abs=1e-12)
    q = 1.0 + np.array([0.4, 0.1, 0.0])          # differences 0.3, 0.1: ratio 3
    assert observed_order(q, [1.0, 0.5, 0.25]) == pytest.approx(np.log2(3.0), abs=1e-12)
    assert observed_order(q, [1.0, 0.5, 0.25 * (1 + 1e-6)]) == pytest.approx(np.log2(3.0), abs=1e-4)
    assert np.isnan(observed_order([1.0, 1.1, 1.05], [1.0, 0.5, 1 / 3]))   # oscillating
    # a negative order (diverging differences) is found, and not trusted
    div = richardson(2.0 + 0.3 * h**-0.5, h)
    assert div["orders"][-1] == pytest.approx(-0.5, abs=1e-9) and not div["observed"]
    with pytest.raises(ValueError, match="decreasing mesh size"):
        richardson([1.0, 2.0], [0.5, 1.0])


def test_convergence_scene_with_subdivision_factors(tmp_path):
    """refine = [1, 2, 3] on the Fig. 5 cell: three hex8 Q1/P0 meshes h0/m; the observed order in
    A is second, the extrapolation agrees with the hex27 Richardson value, CSV marks the factor."""
    import csv
    import tomllib

    from gelkit.case import validate_case

    data = tomllib.loads((CASES / "convergence_fig5_Dd3.toml").read_text())
    data["scene"].update(levels=[0], tols=[1e-10], tol_levels=None, reference="hex8-mixed",
                         variants=[{"element": "hex8", "formulation": "mixed", "refine": [1, 2, 3]}])
    out = validate_case(data, "conv").build().run(RunContext(tmp_path))
    rich = {r["quantity"]: r for r in out["richardson"]}
    assert rich["A"]["refine"] == "1 2 3" and rich["A"]["levels"] == ""
    assert rich["A"]["order_observed"] and rich["A"]["order"] == pytest.approx(2.0, abs=0.1)
    assert abs(out["reference"]["A"] - 1.3416052) < 2e-6  # hex27 Richardson value 1.34160522
    rows = list(csv.DictReader(open(tmp_path / "convergence.csv")))
    assert [(r["level"], r["refine"]) for r in rows] == [("", "1"), ("", "2"), ("", "3")]
    bad = copy.deepcopy(data)
    bad["scene"]["variants"] = [{"element": "hex8", "levels": [0, 1], "refine": [1, 2]}]
    with pytest.raises(CaseError, match="levels or refine, not both"):
        validate_case(bad, "conv")


def test_convergence_scene_on_the_through_fiber(tmp_path):
    """Convergence scene on the Fig. 5 cell, hex8 mixed levels 0-2: observed order ~2 in alpha_perp
    and A, alpha_par exact, errors fall with level, files written."""
    import csv
    import tomllib

    from gelkit.case import validate_case

    data = tomllib.loads((CASES / "convergence_fig5_Dd3.toml").read_text())
    data["scene"].update(levels=[0, 1, 2], variants=[{"element": "hex8", "formulation": "mixed"},
                                                     {"element": "hex27", "formulation": "mixed",
                                                      "levels": [0], "tols": [1e-10]}],
                         tols=[1e-10, 1e-6], tol_levels=[1], reference="hex8-mixed")
    run = RunContext(tmp_path)
    out = validate_case(data, "conv").build().run(run)
    q2 = [r for r in out["rows"] if r["variant"] == "hex27-mixed"]
    assert [r["level"] for r in q2] == [0]  # the variant's own levels
    out["rows"] = [r for r in out["rows"] if r["variant"] == "hex8-mixed"]
    rich = {r["quantity"]: r for r in out["richardson"] if r["variant"] == "hex8-mixed"}
    assert rich["A"]["order_observed"] and rich["A"]["order"] == pytest.approx(2.0, abs=0.3)
    assert rich["alpha_par"]["uncertainty"] == 0.0
    err = [r["err_A"] for r in sorted(out["rows"], key=lambda r: r["level"]) if r["tol"] == 1e-10]
    assert err[0] > err[1] > err[2]
    assert abs(out["reference"]["A"] - 1.3416052) < 2e-5  # hex27 Richardson value 1.34160522
    loose = [r for r in out["rows"] if r["tol"] == 1e-6]
    assert len(loose) == 1 and abs(loose[0]["A"] - [r for r in out["rows"] if r["level"] == 1
                                                    and r["tol"] == 1e-10][0]["A"]) < 1e-5
    assert len(list(csv.DictReader(open(tmp_path / "convergence.csv")))) == 5
    assert (tmp_path / "convergence.png").stat().st_size > 10_000


def test_plot_layouts_from_swept_keys():
    from gelkit_builtins.scenes.cell_plots import lower_limit, plot_sweep

    chi_i = float(chi_free(PHI_I, NV_VM))
    base = {"status": "ok", "stimulus_i": chi_i, "stimulus_f": CHI_F, "chi_bar_is_stimulus": True}
    r5 = [dict(base, **{"geometry.D_over_d": x, "alpha_perp": 0.72 + 0.1 / x, "alpha_par": 1.0,
                        "A": 1 / (0.72 + 0.1 / x)}) for x in (2, 4, 8)]
    assert lower_limit(r5[0]) == pytest.approx(LOWER, abs=1e-12)
    # the row's model decides, not its numbers: a phi-dependent chi gets no constant-chi line
    # (the same stimuli, as a model may well give), and a row without the flag neither
    assert lower_limit(r5[0] | {"chi_bar_is_stimulus": False}) is None
    assert lower_limit({k: v for k, v in r5[0].items() if k != "chi_bar_is_stimulus"}) is None
    assert len(plot_sweep(r5, ["geometry.D_over_d"], []).axes) == 1
    r7 = [dict(base, **{"geometry.l_over_d": x, "alpha_perp": 0.75, "alpha_par": 0.8 + x / 400,
                        "A": (0.8 + x / 400) / 0.75}) for x in (5, 50)]
    fig = plot_sweep(r7, ["geometry.l_over_d"], [])
    assert len(fig.axes) == 1 and len(fig.axes[0].child_axes) == 1  # main + inset


def test_convergence_plot_drops_the_panel_of_a_quantity_exact_on_every_mesh():
    """Through fiber: alpha_par = 1 on every mesh, so its error is 0 everywhere and it gets no
    panel (the title names it); a capped fiber's three quantities all get one."""
    from gelkit_builtins.scenes.cell_plots import plot_error_vs_time

    def rows(err_par):
        return [{"variant": "hex8", "tol": 1e-8, "refine": m, "level": None, "wall_s": 0.1 * m,
                 "err_alpha_perp": 1e-3 / m**2, "err_alpha_par": err_par / m**2, "err_A": 2e-3 / m**2}
                for m in (1, 2, 3)]

    through = plot_error_vs_time(rows(0.0), "hex8", "through")
    assert [ax.get_title() for ax in through.axes] == ["alpha_perp", "A"]
    assert "exact on every mesh: alpha_par" in through._suptitle.get_text()
    capped = plot_error_vs_time(rows(1e-4), "hex8", "capped")
    assert [ax.get_title() for ax in capped.axes] == ["alpha_perp", "alpha_par", "A"]


def test_fig6_points_go_to_the_workers_largest_first():
    """The sweep hands its points to the workers largest estimated solve first (the outer gel
    layer, so the unknowns, grow with D/d and with L/l), so the last points to start are
    small; a point whose case does not validate keeps its place at the end."""
    from gelkit.sweep.run import largest_first
    from gelkit.sweep.spec import apply

    name = "fig6_capped_fibers.toml"
    data = shipped(name)
    points = [{"geometry.D_over_d": D, "geometry.L_over_l": L}
              for D in (1.5, 10.0, 3.5) for L in (1.1, 2.0)]
    raws = [apply(data, p) for p in points] + [apply(data, {"geometry.D_over_d": -1.0})]
    order = largest_first(list(range(7)), raws, str(CASES / name))
    assert [points[k] for k in order[:3]] == [
        {"geometry.D_over_d": 10.0, "geometry.L_over_l": 2.0},
        {"geometry.D_over_d": 10.0, "geometry.L_over_l": 1.1},
        {"geometry.D_over_d": 3.5, "geometry.L_over_l": 2.0}]
    assert order[-1] == 6 and sorted(order) == list(range(7))
