"""Property: whatever validation accepts runs or fails cleanly.

Hypothesis draws the parameters of the built-in theory scenes (and of their models) from well
beyond their ranges, small grids only. A case that validation refuses must be refused with exit 2
and a line naming a field; a case it accepts must finish with exit 0, or exit 1 with a message,
and never with a traceback. For the fiber cell the property is checked on the geometry (an
accepted geometry gives a mesh without inverted elements, its size checked first) and on the
cell scene end to end with small hex8 cells (scene, geometry and solver parameters drawn).
"""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from gelkit.cli import app
from gelkit.errors import CaseError

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def toml_text(case: dict) -> str:
    return "".join(f"[{sec}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items())
                   for sec, table in case.items())


def numbers(lo, hi, margin=0.2):
    """Mostly floats inside [lo, hi] (a valid range), sometimes beyond it by ``margin`` of its
    width, an integer, or a string or a boolean."""
    w = margin * (hi - lo)
    return mostly(st.floats(lo, hi, allow_nan=False), st.floats(lo - w, hi + w, allow_nan=False),
                  st.integers(math.ceil(lo - w), math.floor(hi + w)), st.sampled_from(["0.5", True]))


def mostly(usual, *others, odds=6):
    """``usual`` about ``odds`` times in ``odds + 1``, else one of ``others``."""
    return st.tuples(st.integers(0, odds), usual, st.one_of(*others)).map(
        lambda t: t[1] if t[0] else t[2])


def ranges(lo, hi, max_num):
    return st.fixed_dictionaries({"start": numbers(lo, hi), "stop": numbers(lo, hi),
                                  "num": mostly(st.integers(1, max_num), st.sampled_from([0, 2.0]))},
                                 optional={"log": st.booleans()})


positive_lists = mostly(st.lists(st.floats(1e-6, 1e3), min_size=1, max_size=2), st.just([]), st.just([-1.0]))
fraction_lists = st.lists(numbers(1e-4, 0.999), min_size=0, max_size=2)
models = st.one_of(st.just({"kind": "constant-chi"}),
                   st.fixed_dictionaries({"kind": st.just("peo")},
                                         optional={"f_v": numbers(1e-3, 10), "chi_A": numbers(-100, 100),
                                                   "dE_w": numbers(-2e4, 2e4), "dS_p": numbers(-50, 50)}))

SCENES = {
    "amax-map": st.fixed_dictionaries(
        {"kind": st.just("amax-map"), "plot": st.just(False), "phi_i": ranges(1e-4, 0.999, 4),
         "eps_par": ranges(-0.999, 20, 3)},
        optional={"alpha0": numbers(1e-3, 1), "nv_vm": positive_lists}),
    "t-phi": st.fixed_dictionaries(
        {"kind": st.just("t-phi"), "plot": st.just(False), "phi": ranges(1e-4, 0.999, 5)},
        optional={"nv_vm": numbers(1e-6, 1e3), "phi_c": fraction_lists}),
    "chi-curves": st.fixed_dictionaries(
        {"kind": st.just("chi-curves"), "plot": st.just(False), "phi": ranges(1e-4, 0.999, 5)},
        optional={"stimulus": st.lists(numbers(-50, 800), max_size=3)}),
    "chi-phi": st.fixed_dictionaries(
        {"kind": st.just("chi-phi"), "plot": st.just(False), "phi": ranges(1e-4, 0.999, 5)},
        optional={"nv_vm": numbers(1e-6, 1e3), "phi_c": fraction_lists}),
}


def _check_accepted_runs_or_fails_cleanly(tmp_path, case: dict) -> bool:
    from gelkit.runner import case_of

    path = tmp_path / "case.toml"
    path.write_text(toml_text(case))
    out = tmp_path / "out"
    try:
        case_of(case, str(path))
        accepted = True
    except CaseError:
        accepted = False
    res = CliRunner().invoke(app, ["run", str(path), "--out", str(out), "--quiet"])
    shown = f"exit {res.exit_code}\n{toml_text(case)}\n{res.output}"
    assert res.exception is None or isinstance(res.exception, SystemExit), shown  # no traceback
    assert "Traceback" not in res.output, shown
    if not accepted:
        assert res.exit_code == 2 and res.output.startswith(f"{path}: "), shown
        assert not out.exists(), shown
    else:
        assert res.exit_code in (0, 1), shown
        if res.exit_code == 1:
            assert res.output.strip(), shown
    return accepted


@pytest.mark.parametrize("scene", list(SCENES))
def test_what_validation_accepts_runs_or_fails_cleanly(tmp_path_factory, scene):
    accepted = []

    @SETTINGS
    @given(scene_table=SCENES[scene], model=models)
    def check(scene_table, model):
        if scene in ("chi-phi",) and model["kind"] != "constant-chi":
            model = {"kind": "constant-chi"}
        accepted.append(_check_accepted_runs_or_fails_cleanly(
            tmp_path_factory.mktemp(scene), {"scene": scene_table, "model": model}))

    check()
    assert sum(accepted) >= 3, f"only {sum(accepted)} of {len(accepted)} drawn cases were accepted"


geometries = st.fixed_dictionaries(
    {"kind": st.just("fiber-cell"), "d": numbers(1e-3, 50),
     "l_over_d": numbers(1, 30), "D_over_d": st.one_of(numbers(1.01, 20), st.floats(1, 1 + 1e-5)),
     "L_over_l": st.one_of(numbers(1, 3), st.floats(1, 1 + 1e-4))},
    optional={"element": st.sampled_from(["hex8", "hex27", "hex20"]), "grading": numbers(1, 100),
              "n_arc": st.integers(-1, 3), "n_gap": st.integers(0, 8), "n_out": st.integers(0, 3),
              "n_fiber": st.integers(0, 3), "level": st.integers(-1, 9), "part": st.just("whole")})


def test_an_accepted_fiber_cell_geometry_meshes_without_inverted_elements():
    from gelkit.runner import case_of

    built = []

    @SETTINGS
    @given(geometry=geometries)
    def check(geometry):
        case = {"scene": {"kind": "cell"}, "model": {"kind": "constant-chi"}, "geometry": geometry,
                "solver": {"kind": "hex-fe"}}
        try:
            c = case_of(case, "case.toml")
        except CaseError as exc:
            assert all(": geometry" in p or ": scene" in p for p in exc.problems), exc.problems
            return
        _n, cls, params = c.sections["geometry"]
        fc = cls(params)
        if fc.estimate()["cells"] > 3000:  # accepted, but too slow to mesh in the default suite
            return
        mesh = fc.build()  # raises on an inverted element
        assert mesh.info["min_jacobian"] > 0
        built.append(mesh.n_cells)

    check()
    assert len(built) >= 3, f"only {len(built)} accepted geometries were meshed"


FE_SETTINGS = settings(max_examples=14, deadline=None, derandomize=True,
                       suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

cells = st.fixed_dictionaries(
    {"kind": st.just("cell"), "output_steps": st.just("none"), "error_estimate": st.just("none")},
    optional={"phi_i": numbers(0.02, 0.3), "alpha0": numbers(0.5, 0.99), "nv_vm": numbers(1e-5, 1e-2),
              "eps_par": numbers(-0.3, 0.5)})
small_geometries = st.fixed_dictionaries(
    {"kind": st.just("fiber-cell"), "element": st.just("hex8"), "d": st.just(10.0),
     "l_over_d": numbers(1.5, 4), "D_over_d": numbers(1.3, 5), "L_over_l": numbers(1, 2)})
solvers = st.fixed_dictionaries({"kind": st.just("hex-fe")},
                                optional={"tol": numbers(1e-10, 1e-6), "initial_substeps": st.integers(0, 4),
                                          "on_unstable": st.sampled_from(["warn", "stop", "perturb", "maybe"])})


def test_what_validation_accepts_of_a_cell_runs_or_fails_cleanly(tmp_path_factory):
    """The FE cell scene end to end on small hex8 cells: refused with exit 2 and nothing written,
    or run to exit 0, or failed with exit 1 and a message; never a traceback."""
    accepted = []

    @FE_SETTINGS
    @given(scene=cells, geometry=small_geometries, solver=solvers)
    def check(scene, geometry, solver):
        accepted.append(_check_accepted_runs_or_fails_cleanly(
            tmp_path_factory.mktemp("cell"), {"scene": scene, "model": {"kind": "constant-chi"},
                                              "geometry": geometry, "solver": solver}))

    check()
    assert sum(accepted) >= 4, f"only {sum(accepted)} of {len(accepted)} drawn cases were accepted"
