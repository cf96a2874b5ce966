"""Scenes chi-curves and t-phi work for any model (run through a RunContext that writes to tmp)."""

import csv

import numpy as np
import pytest

from gelkit.output import RunContext
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova
from gelkit_builtins.scenes.peo_scenes import ChiCurves, TPhiCurves


@pytest.mark.parametrize("model,stim", [(PEODormidontova(), [300.0, 370.0]), (ConstantChi(), [0.4, 0.6])])
def test_chi_curves(tmp_path, model, stim):
    sc = ChiCurves(ChiCurves.Params(stimulus=stim, phi={"start": 0.01, "stop": 0.7, "num": 30}), model=model)
    out = sc.run(RunContext(tmp_path))
    rows = list(csv.DictReader(open(tmp_path / "chi_curves.csv")))
    assert len(rows) == 60 and (tmp_path / "chi_curves.png").exists()
    assert set(out["curves"]) == {f"{s:g}" for s in stim}
    if isinstance(model, ConstantChi):
        assert np.allclose([float(r["chi_bar_osmotic"]) for r in rows], [float(r["stimulus"]) for r in rows])


@pytest.mark.parametrize("model,nv", [(PEODormidontova(), 0.002), (ConstantChi(), 0.01)])
def test_t_phi(tmp_path, model, nv):
    sc = TPhiCurves(TPhiCurves.Params(nv_vm=nv, phi={"start": 0.05, "stop": 0.5, "num": 25}, phi_c=[0.1]),
                    model=model)
    out = sc.run(RunContext(tmp_path))
    assert (tmp_path / "t_phi.csv").exists() and (tmp_path / "t_phi.png").exists()
    assert out["free"]["non_monotonic_stretches"] == []
    rows = list(csv.DictReader(open(tmp_path / "t_phi.csv")))
    # the held curve meets the free one at phi_c
    k = int(np.argmin([abs(float(r["phi"]) - 0.1) for r in rows]))
    r = rows[k]
    if abs(float(r["phi"]) - 0.1) < 1e-12:
        assert float(r["s_held_phi_c=0.1"]) == pytest.approx(float(r["s_free"]), rel=1e-9)


def test_t_phi_where_no_phi_has_a_free_state_says_so(tmp_path):
    """Nv/Vm = 100: chi_free(phi) is below -6e4 on phi = 0.02 .. 0.05, out of the constant-chi
    model's bounds, so no phi has a free state. The summary says so (no NaN min/max, no numpy
    warning); the held curves are still written."""
    import warnings

    sc = TPhiCurves(TPhiCurves.Params(nv_vm=100, phi={"start": 0.02, "stop": 0.05, "num": 5},
                                      phi_c=[0.03], plot=False), model=ConstantChi())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = sc.run(RunContext(tmp_path))
    assert out["free"]["s_min"] is None and out["free"]["s_max"] is None
    assert out["free"]["n_phi_with_free_state"] == 0
    (shown,) = [v for k, v in out["headline"].items() if k.startswith("free chi")]
    assert shown.startswith("none: no contracting root of the free relation for chi in (-50.0, 50.0)")
    assert (tmp_path / "t_phi.csv").exists()
