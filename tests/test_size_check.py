"""The size of a job is estimated before any work and refused when it cannot fit in memory:
without allocating the job, and with an estimate that matches the mesh it stands for."""

import time
import tracemalloc

import pytest
from typer.testing import CliRunner

from gelkit.cli import app
from gelkit.errors import CaseError
from gelkit.runner import case_of
from gelkit.sizes import format_bytes, memory_limit, parse_bytes

MAP = {"scene": {"kind": "amax-map", "nv_vm": [1e-2], "plot": False,
                 "phi_i": {"start": 0.05, "stop": 0.5, "num": 4},
                 "eps_par": {"start": -0.5, "stop": 1.0, "num": 3}},
       "model": {"kind": "constant-chi"}}
CELL = {"scene": {"kind": "cell"}, "model": {"kind": "constant-chi"},
        "geometry": {"kind": "fiber-cell", "d": 10, "l": 200, "D": 40, "L": 400},
        "solver": {"kind": "hex-fe"}}


def _with(base, section, **kw):
    return {**base, section: {**base[section], **kw}}


HUGE = {
    "range num = 10**9": _with(MAP, "scene", phi_i={"start": 0.05, "stop": 0.5, "num": 10**9}),
    "1e9-point sweep": {**MAP, "sweep": {"parameters": {"scene.alpha0": {"start": 0.5, "stop": 0.9,
                                                                         "num": 10**9}}}},
    "a 1e9-point product of lists": {**MAP, "sweep": {"parameters": {
        "scene.alpha0": [0.5 + k * 1e-4 for k in range(1000)],
        "scene.nv_vm": [[1e-3]] * 1000, "scene.plot": [False] * 1000}}},
    "geometry.level = 8": _with(CELL, "geometry", level=8),
    "n_arc = 10**5 at level 4": _with(CELL, "geometry", n_arc=10**5, level=4),
}


@pytest.mark.parametrize("name", list(HUGE))
def test_a_huge_job_is_refused_by_validation_without_allocating_it(name):
    case_of(MAP, "warm.toml"), case_of(CELL, "warm.toml")  # imports are not the job
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(CaseError, match="the job needs about .* of memory") as err:
        case_of(HUGE[name], "huge.toml")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20e6, f"validation allocated {format_bytes(peak)}"  # the job would need TBs
    assert time.perf_counter() - t0 < 5.0  # a generous ceiling; the point is: nothing was built
    assert "this machine has" in str(err.value) and ("lower" in str(err.value) or "fewer" in str(err.value))


def test_the_memory_limit_can_be_lowered_and_a_normal_map_is_then_refused(monkeypatch, tmp_path):
    monkeypatch.setenv("GELKIT_MEMORY_LIMIT", "1M")
    assert memory_limit() == (1e6, "GELKIT_MEMORY_LIMIT")
    case = tmp_path / "map.toml"
    case.write_text('[scene]\nkind = "amax-map"\nphi_i = {start = 0.01, stop = 0.5, num = 200}\n'
                    '[model]\nkind = "constant-chi"\n')
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "scene: the job needs about 120 MB" in res.output and "GELKIT_MEMORY_LIMIT" in res.output, res.output
    assert not out.exists()
    monkeypatch.delenv("GELKIT_MEMORY_LIMIT")
    assert memory_limit()[0] > 1e8  # this machine: MemAvailable or a cgroup limit


def test_byte_sizes_read_and_print():
    assert parse_bytes("8G") == 8e9 and parse_bytes("512MB") == 512e6 and parse_bytes("1.5e9") == 1.5e9
    assert format_bytes(2.5e9) == "2.5 GB" and format_bytes(999) == "999 B"


@pytest.mark.parametrize("kind, geometry", [
    ("fiber-cell", dict(l_over_d=20, D_over_d=4, L_over_l=2, element="hex27")),
    ("fiber-cell", dict(l_over_d=20, D_over_d=4, L_over_l=2, element="hex8", level=1)),
    ("fiber-cell", dict(l_over_d=3, D_over_d=1.5, L_over_l=1, element="hex8", refine=3, part="whole")),
    ("fiber-cell", dict(l_over_d=3, D_over_d=8, L_over_l=1.5, element="hex27", n_arc=1, n_out=2)),
    ("fiber-cell", dict(l_over_d=4, D_over_d=3, L_over_l=1.5, element="hex8",
                        fiber={"kind": "neo-hookean", "contrast": 1e3})),
    ("fiber-cell", dict(l_over_d=3, D_over_d=3, L_over_l=1, element="hex27",
                        fiber={"kind": "neo-hookean", "contrast": 1e3})),
    ("packed-cell", dict(packing="hexagonal", D_over_d=2.0, element="hex8")),
    ("packed-cell", dict(packing="hexagonal", fiber_fraction=0.3, element="hex27", refine=3, part="whole")),
    ("packed-cell", dict(packing="square", D_over_d=4.0, element="hex27", level=1, n_layers=2)),
])
def test_the_mesh_estimate_counts_the_cells_exactly_and_bounds_the_nodes(kind, geometry):
    """The estimate reads the block layout only; the built mesh is the independent count."""
    from gelkit import registry
    from gelkit.case import validate_params

    cls = registry.load("geometry", kind)
    cell = cls(validate_params(cls.Params, dict(d=10.0, **geometry)))
    est, mesh = cell.estimate(), cell.build()
    assert est["cells"] == mesh.n_cells
    assert mesh.n_points <= est["points"] <= 3 * mesh.n_points
    assert est["nodes_per_cell"] == mesh.nodes_per_cell


def test_sweep_workers_side_by_side_must_fit_together(monkeypatch):
    """Each point fits alone; two local workers running points at once do not: refused at
    sweep.workers, while the serial executor (one point at a time) is accepted."""
    from gelkit.case import estimate

    one = estimate(case_of(CELL, "c.toml").sections).bytes
    monkeypatch.setenv("GELKIT_MEMORY_LIMIT", str(1.5 * one))
    sweep = {"parameters": {"geometry.D_over_d": [3.0, 4.0]}}
    grid = {k: v for k, v in CELL.items()}
    grid["geometry"] = {k: v for k, v in CELL["geometry"].items() if k != "D"}
    with pytest.raises(CaseError, match="sweep.workers: the job needs about .*2 points side by side") as err:
        case_of({**grid, "sweep": {**sweep, "workers": 2}}, "s.toml")
    assert "lower sweep.workers" in str(err.value)
    case_of({**grid, "sweep": {**sweep, "executor": "serial"}}, "s.toml")


def test_an_unreachable_dask_scheduler_is_refused_within_its_timeout(tmp_path):
    pytest.importorskip("dask.distributed")
    case = tmp_path / "c.toml"
    case.write_text('[scene]\nkind = "amax-map"\nnv_vm = [1e-3]\nplot = false\n'
                    'phi_i = {start = 0.05, stop = 0.5, num = 2}\neps_par = {start = 0, stop = 0.5, num = 2}\n'
                    '[model]\nkind = "constant-chi"\n[sweep]\nexecutor = "dask"\n'
                    'scheduler = "tcp://127.0.0.1:9"\ntimeout = 1\n[sweep.parameters]\n"scene.alpha0" = [0.7, 0.8]\n')
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert "sweep.scheduler: no Dask scheduler answered at tcp://127.0.0.1:9 within 1 s" in res.output, res.output
    assert "Traceback" not in res.output
    assert res.output.startswith(str(case)) and not (tmp_path / "out").exists()  # nothing written
