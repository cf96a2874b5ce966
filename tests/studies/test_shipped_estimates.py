"""Every shipped FE case estimates the error of every grid point it runs, with its default
``error_estimate = "auto"``: a point on refine m >= 2 has the coarser companions; a point on refine 1
only gets one when its finer companion (refine 2) has at most ``error_max_unknowns`` unknowns
(scenes/estimate.py). A case shipped on a mesh whose points would print "not estimated" fails here.
Only the meshes are built (no solve)."""

from __future__ import annotations

import tomllib

import pytest

from gelkit.case import validate_case
from gelkit.sweep.spec import apply, expand, parse_spec
from gelkit_builtins.scenes.estimate import CompanionEstimator

from .conftest import CASES

ESTIMATED_SCENES = ("CellContraction", "CellField", "FiberContrast")


def _geometry_points(data: dict, name: str) -> list[dict]:
    """The case's grid points, one per distinct [geometry] (the other parameters do not change
    the mesh)."""
    if "sweep" not in data:
        return [data]
    points, seen = [], set()
    for point in expand(parse_spec(data, name)):
        case = apply(data, point)
        key = repr(sorted(case["geometry"].items()))
        if key not in seen:
            seen.add(key)
            points.append(case)
    return points


def _not_estimated(path) -> list[str]:
    name = path.name
    data = tomllib.loads(path.read_text())
    missing = []
    for case in _geometry_points(data, name):
        sweepless = {k: v for k, v in case.items() if k != "sweep"}
        scene = validate_case(sweepless, name).build()
        if type(scene).__name__ not in ESTIMATED_SCENES or scene.params.error_estimate != "auto":
            continue
        m = CompanionEstimator.factor(scene.geometry)
        assert m is not None, f"{name}: the geometry has no refine family"
        if m >= 2:
            continue
        n = CompanionEstimator.unknowns(CompanionEstimator.on_factor(scene.geometry, 2))
        if n > scene.params.error_max_unknowns:
            missing.append(f"{name} {case['geometry']}: refine 1, refine 2 has {n} unknowns")
    return missing


@pytest.mark.parametrize("name", sorted(p.name for p in CASES.glob("*.toml")))
def test_every_shipped_fe_point_is_estimated_by_default(name):
    assert not _not_estimated(CASES / name)


def test_a_refine_1_case_with_a_large_finer_mesh_is_caught(tmp_path):
    """The check itself: the Fig. 7 elastic-fiber case on hex8 level 0 (refine 1) has points whose
    refine-2 companion exceeds error_max_unknowns."""
    data = (CASES / "elastic_fiber_fig7_aspect_ratio.toml").read_text()
    text = data.replace("refine = 2\nn_arc = 1\n", "level = 0\n")  # as shipped before
    assert text != data
    (tmp_path / "level0.toml").write_text(text)
    assert len(_not_estimated(tmp_path / "level0.toml")) >= 1
