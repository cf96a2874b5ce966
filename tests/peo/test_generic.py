"""Generic (any-model) Flory-Rehner roots and the Fig. 3 A_max protocol for PEO."""


import numpy as np
import pytest

from gelkit import thermo
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova
from gelkit_builtins.theory import flory_rehner as fr
from gelkit_builtins.theory import amax, generic

PEO = PEODormidontova()
PHI3, EPS3 = np.meshgrid(np.linspace(0.05, 0.275, 19), np.linspace(-0.5, 1.0, 16), indexing="ij")
ALPHA0, NV = 0.8, 0.002


@pytest.fixture(scope="module")
def fig3():
    return (amax.amax_phi_dependent(PEO, ALPHA0, NV, PHI3, EPS3),
            amax.amax_grid(ConstantChi(), ALPHA0, NV, PHI3, EPS3))


@pytest.mark.parametrize("nv", [1e-2, 1e-3, 1e-4])
def test_generic_path_reproduces_the_constant_chi_closed_forms(nv):
    phi, eps = np.meshgrid(np.linspace(0.01, 0.5, 15), np.linspace(-0.5, 1.0, 15), indexing="ij")
    g = amax.amax_phi_dependent(ConstantChi(), ALPHA0, nv, phi, eps)
    c = amax.amax_grid(ConstantChi(), ALPHA0, nv, phi, eps)
    both = np.isfinite(c["A_max"]) & np.isfinite(g["A_max"])
    assert both.sum() > 0.9 * phi.size
    for k in ("s_i", "s_f", "phi_ci", "phi_cf", "A_max"):
        assert np.allclose(g[k][both], c[k][both], rtol=1e-10, atol=1e-12), k
    # the rest is missing for a stated reason (chi outside ConstantChi.stimulus_bounds)
    assert all("stimulus_bounds" not in r or "(-50.0, 50.0)" in r for r in g["reason"][~both])
    assert (g["note"] == "").all() == (c["note"] == "").all()


def test_held_roots_match_flory_rehner_three_branches():
    """Where Eq. 6 has three roots (small nv_vm, large lam_par) the generic solver finds all three."""
    nv, lam = 1e-4, 1000.0
    pa, pb = fr.critical_points(nv, lam)
    chi = 0.5 * (fr.chi_constrained(pa, nv, lam) + fr.chi_constrained(pb, nv, lam))
    ref = fr.phi_constrained_roots(chi, nv, lam)
    got = generic.constrained_phi_roots_generic(ConstantChi(), nv, lam, chi)
    assert np.isfinite(ref).all()
    assert np.allclose(got[..., :3], ref, rtol=1e-10)
    crit = generic.critical_points(ConstantChi(), nv, chi)
    # dP/dphi = n/2 + phi f'' vanishes there (independent of lam_par)
    assert np.allclose(0.5 * nv + crit * ConstantChi().d2f_mix(crit, chi), 0, atol=1e-14)


def test_free_relation_two_roots_contracting_branch_chosen():
    fs = generic.free_stimulus(PEO, NV, np.array([0.1, 0.3]))
    assert (fs["n_roots"] == 2).all()                      # LCST branch and upper closed-loop branch
    assert np.allclose(fs["s"], fs["roots"][:, 0])         # the lower, rising one
    assert fs["rising"][:, 0].all() and not fs["rising"][:, 1].any()
    assert fs["monotonic"].all() and (fs["dsdphi"] > 0).all()
    # every root solves the free relation (Pi_mix = n (phi^1/3 - phi/2))
    for k in range(2):
        res = thermo.pi_mix(PEO, np.array([0.1, 0.3]), fs["roots"][:, k]) - NV * (np.array([0.1, 0.3]) ** (1 / 3) - np.array([0.1, 0.3]) / 2)
        assert np.abs(res).max() < 1e-12
    # free gel contracts continuously over 0.05 <= phi <= 0.54 (calibration target)
    phi = np.linspace(0.05, 0.54, 50)
    s = generic.free_stimulus(PEO, NV, phi)["s"]
    assert np.isfinite(s).all() and (np.diff(s) > 0).all()


def test_fig3_points_solve_the_relations(fig3):
    m, _ = fig3
    assert (m["reason"] == "").all()
    P = lambda phi, s, lam: thermo.pi_mix(PEO, phi, s) - NV * (1 / lam - phi / 2)  # noqa: E731
    assert np.abs(P(m["phi_ci"], m["s_i"], m["lam_par"])).max() < 1e-12
    assert np.abs(P(m["phi_cf"], m["s_f"], m["lam_par"])).max() < 1e-12
    # unstretched gel: phi'_i = phi_i
    e0 = np.isclose(m["eps_par"], 0.0)
    if e0.any():
        assert np.allclose(m["phi_ci"][e0], m["phi_i"][e0], rtol=1e-9)


def test_fig3_paper_claims(fig3):
    m, c = fig3
    bound = ALPHA0**-1.5
    over = m["A_max"] > bound
    assert over.any()
    assert (m["eps_par"][over] > 0).all()                  # A_max > alpha0^-3/2 only where eps_par > 0
    assert (c["eps_par"][c["A_max"] > bound] > 0).all()
    km = np.unravel_index(np.nanargmax(m["A_max"]), PHI3.shape)
    kc = np.unravel_index(np.nanargmax(c["A_max"]), PHI3.shape)
    assert km != kc                                        # the maximum shifts
    assert PHI3[km] > PHI3[kc]


def test_fig3_flags(fig3):
    m, _ = fig3
    hot = np.fmax(m["s_i"], m["s_f"]) > 373.15
    assert hot.any()
    assert all("T above 373 K" in n for n in m["note"][hot])
    assert not any("T above 373 K" in n for n in m["note"][~hot])
    assert not m["jump"].any()


def test_fig3_key_numbers_snapshot(fig3, ndarrays_regression):
    m, c = fig3
    km = np.unravel_index(np.nanargmax(m["A_max"]), PHI3.shape)
    kc = np.unravel_index(np.nanargmax(c["A_max"]), PHI3.shape)
    key = {"peo_peak": np.array([m["A_max"][km], PHI3[km], EPS3[km]]),
           "const_peak": np.array([c["A_max"][kc], PHI3[kc], EPS3[kc]]),
           "peo_T_i_row": m["s_i"][:, 0], "peo_T_f_row": m["s_f"][:, 0]}
    # independent check beside the snapshot: the peak's A_max from its own roots
    assert key["peo_peak"][0] == pytest.approx(np.sqrt(m["phi_cf"][km] / m["phi_ci"][km]), rel=1e-14)
    ndarrays_regression.check(key, default_tolerance=dict(atol=1e-9, rtol=1e-9))


def test_coarse_map_snapshot(ndarrays_regression):
    phi, eps = np.meshgrid(np.linspace(0.05, 0.275, 4), np.linspace(-0.5, 1.0, 4), indexing="ij")
    m = amax.amax_phi_dependent(PEO, ALPHA0, NV, phi, eps)
    # independent check beside the snapshot: unstretched column stays below the bound (Eq. 13)
    e0 = eps <= 0
    assert (m["A_max"][e0] < ALPHA0**-1.5).all()
    ndarrays_regression.check({"A_max": m["A_max"], "phi_cf": m["phi_cf"], "T_f": m["s_f"]},
                              default_tolerance=dict(atol=1e-9, rtol=1e-9))
