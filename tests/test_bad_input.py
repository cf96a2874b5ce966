"""Bad input, table-driven: exit code 2, one clear line per problem naming the file and the
field (and the allowed values), no traceback, and no output folder left behind."""

import pytest
from typer.testing import CliRunner

from gelkit.cli import app

MAP = """
[scene]
kind = "amax-map"
nv_vm = [1e-2]
phi_i = { start = 0.05, stop = 0.5, num = 4 }
eps_par = { start = -0.5, stop = 1.0, num = 3 }
[model]
kind = "constant-chi"
"""

CELL = """
[scene]
kind = "cell"
[model]
kind = "constant-chi"
[geometry]
kind = "fiber-cell"
d = 10
l = 200
D = 40
L = 400
[solver]
kind = "hex-fe"
"""


def sub(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# (id, case text, substrings every one of which the message must contain)
CASES = [
    ("unknown-top-key", "colour = 'red'\n" + MAP, ["colour: unknown top-level key"]),
    ("unknown-scene-key", sub(MAP, "nv_vm", "nv_mv = [1]\nnv_vm"), ["scene.nv_mv: unknown key", "nv_vm"]),
    ("wrong-type", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = 'big'"), ["scene.alpha0", "'big'"]),
    ("missing-scene", MAP.split("[model]")[0].replace("[scene]", "[other]").split("[other]")[0] + "[model]\nkind='constant-chi'\n",
     ["scene: missing section", "amax-map"]),
    ("scene-without-kind", sub(MAP, 'kind = "amax-map"', ""), ["scene.kind: required", "amax-map"]),
    ("kind-not-string", sub(MAP, 'kind = "amax-map"', "kind = 3"), ["scene.kind: required"]),
    ("unknown-scene", sub(MAP, '"amax-map"', '"amax-mpa"'), ["scene.kind", "did you mean 'amax-map'"]),
    ("unknown-model", sub(MAP, '"constant-chi"', '"constant-chii"'), ["model.kind", "did you mean 'constant-chi'"]),
    ("missing-model", MAP.split("[model]")[0], ["model: scene 'amax-map' needs a [model]"]),
    ("unused-section", MAP + "[solver]\nkind = 'hex-fe'\n", ["solver: scene 'amax-map' does not use"]),
    ("section-not-table", "geometry = 3\n" + MAP, ["geometry: must be a table"]),
    ("phi-zero", sub(MAP, "start = 0.05", "start = 0.0"), ["scene.phi_i", "(0, 1)"]),
    ("phi-above-one", sub(MAP, "stop = 0.5", "stop = 1.2"), ["scene.phi_i", "(0, 1)", "1.2"]),
    ("alpha0-zero", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = 0"), ["scene.alpha0", "0 < alpha0 <= 1"]),
    ("alpha0-above-one", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = 1.2"), ["scene.alpha0", "alpha0 <= 1", "1.2"]),
    ("alpha0-nan", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = nan"), ["scene.alpha0", "finite"]),
    ("nv-vm-negative", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [-1e-2]"), ["scene.nv_vm", "0 < nv_vm"]),
    ("nv-vm-empty", sub(MAP, "nv_vm = [1e-2]", "nv_vm = []"), ["scene.nv_vm", "at least one"]),
    ("nv-vm-inf", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [inf]"), ["scene.nv_vm"]),
    ("eps-below-minus-one", sub(MAP, "start = -0.5", "start = -1.5"), ["scene.eps_par", "-1 < eps_par <= 1000"]),
    ("range-num-zero", sub(MAP, "num = 4", "num = 0"), ["scene.phi_i.num", "num"]),
    ("range-missing-stop", sub(MAP, "stop = 0.5, ", ""), ["scene.phi_i.stop: required"]),
    ("range-unknown-key", sub(MAP, "num = 4", "num = 4, step = 2"), ["scene.phi_i.step: unknown key", "start"]),
    ("log-range-negative", sub(MAP, "num = 3", "num = 3, log = true"), ["scene.eps_par", "log range"]),
    ("model-unknown-param", MAP + "chi = 0.5\n", ["model.chi: unknown key", "takes no parameters"]),
    ("title-not-string", "title = 3\n" + MAP, ["title: must be a string"]),
    ("toml-syntax", MAP + "[scene\n", ["TOML syntax error"]),
    ("sweep-empty", MAP + "[sweep.parameters]\n'scene.alpha0' = []\n", ["sweep.parameters", "empty list"]),
    ("sweep-bad-field", MAP + "[sweep.parameters]\n'colour.x' = [1]\n", ["sweep.parameters", "dotted field"]),
    ("sweep-bad-point", MAP + "[sweep.parameters]\n'scene.alpha0' = [0.5, 3.0]\n", ["scene.alpha0", "sweep point 1"]),
    ("sweep-refine-not-swept", MAP + "[sweep.parameters]\n'scene.alpha0' = [0.5]\n[sweep.refine]\nover='scene.x'\nmaximize='A'\n",
     ["sweep.refine.over", "not a swept field"]),
    ("sweep-empty-range", MAP + "[sweep.parameters]\n'scene.alpha0' = {start=0.5, stop=0.9, num=0}\n", ["sweep.parameters", "num"]),
    ("geometry-D-le-d", sub(CELL, "D = 40", "D = 8"), ["geometry.D: must be larger than d", "d = 10"]),
    ("geometry-L-lt-l", sub(CELL, "L = 400", "L = 100"), ["geometry", "L"]),
    ("geometry-negative-d", sub(CELL, "d = 10", "d = -10"), ["geometry", "d"]),
    ("output-name-escapes", sub(CELL, 'kind = "cell"', 'kind = "cell"\nname = "../../evil"'), ["scene.name", "pattern"]),
    ("output-name-absolute", sub(CELL, 'kind = "cell"', 'kind = "cell"\nname = "/tmp/evil"'), ["scene.name"]),
    ("geometry-unknown-key", sub(CELL, "d = 10", "d = 10\nradius = 5"), ["geometry.radius: unknown key"]),
    ("geometry-ambiguous", sub(CELL, "D = 40", "D = 40\nD_over_d = 4"), ["geometry", "D"]),
    # strict types: a string or a boolean is not a number, a float is not an integer
    ("float-as-string", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = \"0.7\""),
     ["scene.alpha0: must be a number, not the string '0.7' (write the number without quotes)",
      "0 < alpha0 <= 1"]),
    ("float-as-bool", sub(MAP, "nv_vm = [1e-2]", "nv_vm = [1e-2]\nalpha0 = true"),
     ["scene.alpha0: must be a number, not the boolean true"]),
    ("int-as-string", sub(MAP, "num = 4", 'num = "4"'), ["scene.phi_i.num: must be an integer, not the string '4'"]),
    ("int-as-float", sub(MAP, "num = 4", "num = 4.0"), ["scene.phi_i.num: must be an integer, not the number 4.0 (write 4)"]),
    ("bool-as-string", sub(MAP, "nv_vm = [1e-2]", 'nv_vm = [1e-2]\nplot = "yes"'),
     ["scene.plot: must be true or false, not the string 'yes'"]),
    ("list-element-as-string", sub(MAP, "nv_vm = [1e-2]", 'nv_vm = ["1e-2"]'), ["scene.nv_vm.0: must be a number"]),
    ("sweep-workers-as-string", MAP + "[sweep]\nworkers = \"2\"\n[sweep.parameters]\n'scene.alpha0' = [0.5]\n",
     ["sweep.workers: must be an integer, not the string '2'"]),
    ("geometry-level-as-float", sub(CELL, "d = 10", "d = 10\nlevel = 1.0"), ["geometry.level: must be an integer"]),
    # every parameter has a range
    ("solver-chunk-negative", CELL + "chunk = -1\n", ["solver.chunk: must satisfy 1 <= chunk", "(got -1)"]),
    ("solver-tol-one", CELL + "tol = 1\n", ["solver.tol: must satisfy 0 < tol < 1"]),
    ("solver-linear-misspelt", CELL + "linear = \"pardso\"\n",
     ["solver.linear: must be one of 'auto', 'amg', 'direct', 'pardiso' (did you mean 'pardiso'?) (got 'pardso')"]),
    ("amg-precision", CELL + "[solver.amg]\nprecision = \"half\"\n",
     ["solver.amg.precision: must be one of 'double', 'single' (got 'half')"]),
    ("amg-unknown-stage", CELL + "[solver.amg]\nsmooth = \"jacobo\"\n",
     ["solver.amg.smooth: unknown pyamg smooth 'jacobo'; allowed: jacobi, richardson, energy"]),
    ("amg-unknown-stage-with-options", CELL + "[solver.amg]\npresmoother = [\"gauss_sidel\", {iterations = 1}]\n",
     ["solver.amg.presmoother: unknown pyamg presmoother 'gauss_sidel'", "gauss_seidel"]),
    ("amg-unknown-option", CELL + "[solver.amg]\nsmooth = [\"jacobi\", {omgea = 1.0}]\n",
     ["solver.amg.smooth: smooth 'jacobi' has no option 'omgea'; its options:", "omega"]),
    ("amg-unknown-geometric-option", CELL + "[solver.amg]\naggregate = [\"geometric\", {bta = 1.0}]\n",
     ["solver.amg.aggregate: aggregate 'geometric' has no option 'bta'; its options: beta"]),
    ("amg-coarse-solver-unknown-option", CELL + "[solver.amg]\ncoarse_solver = [\"cg\", {tl = 1e-8}]\n",
     ["solver.amg.coarse_solver: coarse_solver 'cg' has no option 'tl'; its options:", "maxiter", "tol"]),
    ("amg-coarse-solver-relaxation-option", CELL + "[solver.amg]\ncoarse_solver = [\"gauss_seidel\", {iteration = 3}]\n",
     ["solver.amg.coarse_solver: coarse_solver 'gauss_seidel' has no option 'iteration'; its options:", "iterations"]),
    ("amg-coarse-solver-per-level", CELL + "[solver.amg]\ncoarse_solver = [\"splu\", \"lu\"]\n",
     ["solver.amg.coarse_solver: coarse_solver is one solver (of the coarsest level)", "not a list of 2"]),
    ("geometry-grading-inverts", sub(CELL, "d = 10", "d = 10\ngrading = 1e4"), ["geometry.grading: must satisfy 1 <= grading <= 100"]),
    ("geometry-gap-inverts", sub(CELL, "D = 40", "D = 10.00000001"), ["geometry.D: must exceed d by at least 1e-06 d"]),
    ("geometry-length-overflows", sub(CELL, "d = 10", "d = 1e300"), ["geometry.d: must satisfy 0 < d <= 1000000.0"]),
    ("geometry-n-arc-zero", sub(CELL, "d = 10", "d = 10\nn_arc = 0"), ["geometry.n_arc: must satisfy 1 <= n_arc"]),
    ("cell-eps-par-compression", sub(CELL, 'kind = "cell"', 'kind = "cell"\neps_par = -0.9'),
     ["scene.eps_par: must satisfy -0.5 <= eps_par <= 10"]),
    ("peo-f-v-negative", sub(MAP, '"constant-chi"', '"peo"\nf_v = -1'), ["model.f_v: must satisfy 0 < f_v <= 10"]),
    ("peo-energy-overflows", sub(MAP, '"constant-chi"', '"peo"\ndE_w = -1e6'), ["model.dE_w: must satisfy"]),
    # the size of the job, before any work
    ("map-too-large", sub(MAP, "num = 4", "num = 1000000000"),
     ["scene: the job needs about", "of memory (1 map(s) x phi_i.num 1000000000 x eps_par.num 3 = 3,000,000,000 points)",
      "this machine has", "lower scene.phi_i.num or scene.eps_par.num"]),
    ("sweep-too-large", MAP + "[sweep.parameters]\n'scene.alpha0' = {start = 0.5, stop = 0.9, num = 1000000000}\n",
     ["sweep.parameters: the job needs about", "1,000,000,000 points", "sweep fewer values"]),
    ("geometry-level-8", sub(CELL, "d = 10", "d = 10\nlevel = 8"),
     ["geometry: the job needs about", "cells", "unknowns", "lower geometry.level or geometry.refine"]),
    ("geometry-n-arc-huge", sub(CELL, "d = 10", "d = 10\nn_arc = 100000"), ["geometry: the job needs about", "cells"]),
    # deep nesting, reserved names, refine targets
    ("toml-nested-too-deep", "x = " + "[" * 3000 + "]" * 3000 + "\n" + MAP, ["line 1 (x): nested more than 12 levels"]),
    ("value-nested-too-deep", sub(MAP, "nv_vm = [1e-2]", "nv_vm = " + "[" * 20 + "1e-2" + "]" * 20),
     ["scene.nv_vm.0.0.0", "nested more than 12 levels"]),
    ("name-run-json", sub(CELL, 'kind = "cell"', 'kind = "cell"\nname = "run.json"'),
     ["scene.name: 'run.json' would write run.json, a name gelkit keeps for its own records"]),
    ("name-sweep", sub(CELL, 'kind = "cell"', 'kind = "cell"\nname = "sweep"'), ["scene.name: 'sweep' would write sweep.csv"]),
    ("name-points", sub(CELL, 'kind = "cell"', 'kind = "cell"\nname = "Points"'), ["scene.name: 'Points' would write Points"]),
    ("refine-target-not-an-output", MAP + "[sweep.parameters]\n'scene.alpha0' = [0.6, 0.7, 0.8]\n"
     "[sweep.refine]\nover = 'scene.alpha0'\nmaximize = 'A_max_peek'\n",
     ["sweep.refine.maximize: 'A_max_peek' is not an output of scene 'amax-map'", "A_max_peak"]),
    ("sweep-scheduler-not-an-address", MAP + "[sweep]\nexecutor = 'dask'\nscheduler = 'localhost'\n"
     "[sweep.parameters]\n'scene.alpha0' = [0.5]\n", ["sweep.scheduler", "tcp"]),
    ("chi-curves-stimulus-outside-model", '[scene]\nkind = "chi-curves"\nstimulus = [100.0, 300.0]\n[model]\nkind = "peo"\n',
     ["scene.stimulus: T = 100 outside the model's range 200 <= T <= 800"]),
    ("cell-no-free-state", sub(sub(CELL, '"constant-chi"', '"peo"'), 'kind = "cell"', 'kind = "cell"\nphi_i = 0.5'),
     ["scene: no free-gel stimulus for phi", "choose phi_i, alpha0 or nv_vm"]),
]


@pytest.mark.parametrize("name,text,expect", CASES, ids=[c[0] for c in CASES])
def test_malformed_case(tmp_path, name, text, expect):
    case = tmp_path / f"{name}.toml"
    case.write_text(text)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
    msg = f"exit {res.exit_code}\n{res.output}"
    assert res.exit_code == 2, msg
    assert "Traceback" not in res.output, msg
    assert res.output.startswith(str(case) + ": "), msg
    for part in expect:
        assert part in res.output, f"{part!r} missing from:\n{msg}"
    assert not out.exists(), "bad input must leave no output folder"


def test_case_that_does_not_exist(tmp_path):
    res = CliRunner().invoke(app, ["run", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2 and "does not exist" in res.output, res.output


def test_case_that_is_a_folder(tmp_path):
    res = CliRunner().invoke(app, ["validate", str(tmp_path)])
    assert res.exit_code == 2 and "is a folder" in res.output, res.output


def test_case_that_is_not_text(tmp_path):
    case = tmp_path / "bin.toml"
    case.write_bytes(b"\xff\xfe\x00garbage")
    res = CliRunner().invoke(app, ["validate", str(case)])
    assert res.exit_code == 2 and "UTF-8" in res.output, res.output


@pytest.mark.parametrize("kind", ["file", "under-file"])
def test_output_folder_that_cannot_be_written(tmp_path, kind):
    case = tmp_path / "c.toml"
    case.write_text(MAP)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    out = blocker if kind == "file" else blocker / "sub"
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
    assert res.exit_code == 2 and "--out" in res.output and "Traceback" not in res.output, res.output
    assert blocker.read_text() == "a file, not a folder"


def test_output_names_cannot_escape_the_run_folder(tmp_path):
    from gelkit.errors import CaseError
    from gelkit.output import RunContext

    run = RunContext(tmp_path / "o")
    (tmp_path / "o").mkdir()
    with pytest.raises(CaseError, match="escapes"):
        run.path("../evil.txt")
    with pytest.raises(CaseError, match="escapes"):
        run.path("/etc/evil.txt")


class _BadShape:
    """f_mix that ignores its input shape."""

    from gelkit.schema import StrictModel as _S

    class Params(_S):
        pass

    stimulus = "chi"
    stimulus_bounds = (0.0, 1.0)

    def __init__(self, params):
        pass

    def f_mix(self, phi, s):
        import numpy as np

        return np.zeros(3)


class _NaN(_BadShape):
    def f_mix(self, phi, s):
        import numpy as np

        return np.where(phi > 0.4, np.nan, 0.0)


class _Raises(_BadShape):
    def __init__(self, params):
        raise RuntimeError("licence server unreachable")


@pytest.mark.parametrize("cls,expect", [(_BadShape, "shape (3,)"), (_NaN, "not finite"),
                                        (_Raises, "failed to start")])
def test_a_broken_model_plugin_is_named_and_writes_nothing(tmp_path, cls, expect):
    from gelkit import registry

    registry.register("model", "broken", cls)
    try:
        case = tmp_path / "c.toml"
        case.write_text(MAP.replace('"constant-chi"', '"broken"'))
        out = tmp_path / "out"
        res = CliRunner().invoke(app, ["run", str(case), "--out", str(out)])
        assert res.exit_code == 1 and "model plugin 'broken'" in res.output and expect in res.output, res.output
        assert not out.exists()
        # the other plugins and cases are unaffected
        ok = CliRunner().invoke(app, ["run", str(tmp_path / "ok.toml"), "--out", str(tmp_path / "o2")]
                                ) if (tmp_path / "ok.toml").write_text(MAP) else None
        assert ok.exit_code == 0, ok.output
        assert CliRunner().invoke(app, ["plugins"]).exit_code == 0
    finally:
        registry.unregister("model", "broken")


class _NaNWindow:
    """Constant chi, except that f_mix is NaN for 0.3 < phi < 0.35: finite at the start-up
    probe's phi (1e-3, 0.1, 0.5, 0.9), broken where a run goes."""

    from gelkit.schema import StrictModel as _S

    class Params(_S):
        pass

    stimulus = "chi"
    stimulus_bounds = (-50.0, 50.0)

    def __init__(self, params):
        pass

    def f_mix(self, phi, chi):
        import numpy as np

        phi = np.asarray(phi, dtype=float)
        f = (1 - phi) * np.log1p(-phi) + chi * phi * (1 - phi)
        return np.where((phi > 0.3) & (phi < 0.35), np.nan, f)


@pytest.mark.parametrize("scene", [
    'kind = "amax-map"\nnv_vm = [1e-3]\nplot = false\nphi_i = {start = 0.2, stop = 0.4, num = 5}\n'
    'eps_par = {start = 0.0, stop = 0.5, num = 2}',
    'kind = "t-phi"\nplot = false\nphi = {start = 0.2, stop = 0.4, num = 9}',
])
def test_a_model_non_finite_in_a_phi_window_is_blamed_on_the_model(tmp_path, scene):
    from gelkit import registry

    registry.register("model", "nan-window", _NaNWindow)
    try:
        case = tmp_path / "c.toml"
        case.write_text(f'[scene]\n{scene}\n[model]\nkind = "nan-window"\n')
        res = CliRunner().invoke(app, ["run", str(case), "--out", str(tmp_path / "out")])
    finally:
        registry.unregister("model", "nan-window")
    msg = res.output
    assert res.exit_code == 1 and "Traceback" not in msg, msg
    assert "model plugin 'nan-window'" in msg and "_NaNWindow" in msg, msg
    assert "f_mix = nan at phi = 0.3" in msg and "chi = " in msg, msg
    assert "fault of the model" in msg and "no contracting root" not in msg, msg


def test_a_misspelt_solver_name_says_only_what_a_case_file_can_give(tmp_path):
    """solver.linear also takes a solver object from Python; a case file's bad name must not
    also be told that pydantic cannot check that object's type from JSON."""
    case = tmp_path / "c.toml"
    case.write_text(CELL + "linear = \"pardso\"\n")
    res = CliRunner().invoke(app, ["run", str(case), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert "isinstance" not in res.output and res.output.count("solver.linear") == 1, res.output
