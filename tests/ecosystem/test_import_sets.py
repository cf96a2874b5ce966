"""A run imports only what it uses: an FE run never loads vtk (VTU files are written with numpy)
nor meshio, matplotlib, scipy.optimize or scipy.spatial; a theory case never loads the FE stack;
a scene with ``plot = false`` never loads matplotlib. Functional checks of the module set left in
``sys.modules`` when ``gelkit run`` ends, not timings."""

import json
import subprocess
import sys

import pytest

from ..conftest import tiny_fiber_cell

#: run the CLI, then print the modules that were imported (a module whose loading is deferred
#: to its first use, and never used, does not count: its code never ran)
PROBE = """
import atexit, json, sys
atexit.register(lambda: print("MODULES", json.dumps(sorted(
    n for n, m in sys.modules.items() if type(m).__name__ != "_LazyModule"))))
from gelkit.cli import main
main()
"""

TINY_FE = tiny_fiber_cell(head='title = "import set"\n',
                          scene='output_steps = "{steps}"\nerror_estimate = "none"\n')

THEORY = """title = "import set"
[scene]
kind = "chi-phi"
nv_vm = 1e-3
phi_c = [0.125]
phi = {{ start = 0.02, stop = 0.6, num = 20 }}
plot = {plot}
[model]
kind = "constant-chi"
"""


def _imported(tmp_path, text):
    case = tmp_path / "case.toml"
    case.write_text(text)
    res = subprocess.run([sys.executable, "-c", PROBE, "run", str(case), "--out", str(tmp_path / "out"),
                          "--quiet"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(s for s in res.stdout.splitlines() if s.startswith("MODULES "))
    modules = json.loads(line[len("MODULES "):])
    return {m.split(".")[0] for m in modules}, set(modules)


def _loaded(tops, mods, names):
    return sorted(n for n in names if (n in mods if "." in n else n in tops))


#: never needed by an FE run of the cell scene (drawing, other formats, root finding, k-d trees)
NOT_FOR_FE = ("vtk", "vtkmodules", "meshio", "h5py", "matplotlib", "scipy.optimize", "scipy.spatial",
              "scipy.special")


#: what importing scipy would load and a run never uses: numpy's Fortran wrapper generator (with
#: the charset detector it imports) and its test helpers (with unittest); the command line
#: defers them to their first use (gelkit/startup.py)
NOT_AT_START = ("numpy.f2py", "numpy.testing", "charset_normalizer", "unittest")


@pytest.mark.parametrize("steps", ["none", "all"])
def test_an_fe_run_imports_neither_vtk_nor_meshio_nor_matplotlib(tmp_path, steps):
    tops, mods = _imported(tmp_path, TINY_FE.format(steps=steps))
    assert _loaded(tops, mods, NOT_FOR_FE + NOT_AT_START) == []
    assert "gelkit_builtins" in tops and "scipy.sparse.linalg" in mods      # it did solve
    wrote = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert ("cell.pvd" in wrote) == (steps == "all")
    if steps == "all":                                     # and the VTUs are there, written without vtk
        assert len(list((tmp_path / "out" / "cell").glob("cell_*.vtu"))) >= 2


#: the through-fiber point as fig5_through_fiber.toml ships it (hex27 Q2/P1, a VTU per step, the
#: default error estimate, the stability check), at level 0
SHIPPED_LIKE = tiny_fiber_cell(head='title = "import set"\n', element='"hex27"') + 'formulation = "mixed"\n'


def test_a_shipped_through_fiber_point_imports_no_amg_stack(tmp_path):
    """Direct solves, the companion solve of the error estimate and the stability check (its
    inertia from the direct solver's factorisation): pyamg (and with it gelkit's p-multigrid and
    geometric aggregation, which need it) is never imported, nor the modules an FE run never needs."""
    tops, mods = _imported(tmp_path, SHIPPED_LIKE)
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["records"]["fe"]["linear"]["chosen"] == "direct"
    summary = run["summary"]["headline"]
    assert str(summary["stability"]).startswith("stable") and "refine" in str(summary["error estimate"])
    assert _loaded(tops, mods, ("pyamg", "gelkit_builtins.fe.p_multigrid", *NOT_FOR_FE, *NOT_AT_START)) == []
    assert "scipy.sparse.linalg" in mods and "numpy.polynomial" in mods   # what it uses, it loaded
    assert len(list((tmp_path / "out" / "cell").glob("cell_*.vtu"))) >= 2


def test_a_deferred_numpy_module_is_the_real_one_at_its_first_use(tmp_path):
    """After the command line has deferred numpy.f2py and numpy.testing and scipy is imported,
    using them runs their code: the attribute a caller reads is numpy's own."""
    code = ("import sys; from gelkit.startup import defer_unused_numpy_modules; defer_unused_numpy_modules(); import scipy.sparse, numpy\n"
            "assert 'charset_normalizer' not in sys.modules and 'unittest' not in sys.modules\n"
            "numpy.testing.assert_allclose(numpy.ones(2), [1.0, 1.0])\n"
            "from numpy.f2py import run_main\n"
            "assert 'unittest' in sys.modules and type(sys.modules['numpy.f2py']).__name__ == 'module'\n"
            "print('ok', callable(run_main))")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.split() == ["ok", "True"], res.stdout + res.stderr


def test_a_direct_solve_does_not_import_pyamg_an_amg_solve_does(tmp_path):
    """The cell above has a few hundred unknowns: linear = "auto" picks the direct solver and pyamg
    is not imported. linear = "amg" through the command line imports it, and its CG solves reach
    the direct run's alpha_perp (Newton converges on either linear solver). A small coarsest
    level (max_coarse) gives the cell's 20 unknowns a hierarchy of several levels."""
    alphas = {}
    for linear in ("auto", "amg"):
        folder = tmp_path / linear
        folder.mkdir()
        extra = f'linear = "{linear}"\n' + ("[solver.amg]\nmax_coarse = 6\n" if linear == "amg" else "")
        tops, _mods = _imported(folder, TINY_FE.format(steps="none") + extra)
        record = json.loads((folder / "out" / "run.json").read_text())
        fe = record["records"]["fe"]
        assert fe["linear"].get("chosen", fe["linear"]["name"]) == ("direct" if linear == "auto" else "amg")
        assert ("pyamg" in tops) == (linear == "amg")
        if linear == "amg":
            assert fe["linear"]["levels"] > 1 and fe["iterations"]["krylov"] > 0
        alphas[linear] = float(record["summary"]["headline"]["alpha_perp"])
    assert alphas["amg"] == pytest.approx(alphas["auto"], rel=1e-7)


def test_a_theory_case_imports_no_fe_stack(tmp_path):
    tops, mods = _imported(tmp_path, THEORY.format(plot="true"))
    assert _loaded(tops, mods, ("pyamg", "vtk", "vtkmodules", "meshio", "h5py")) == []
    assert "matplotlib" in tops and (tmp_path / "out" / "chi_phi.png").is_file()


def test_plot_off_never_imports_matplotlib(tmp_path):
    tops, mods = _imported(tmp_path, THEORY.format(plot="false"))
    assert _loaded(tops, mods, ("matplotlib", "pyamg", "vtk", "vtkmodules", "meshio")) == []
    assert not list((tmp_path / "out").glob("*.png"))
