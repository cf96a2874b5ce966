"""A mixing model that returns NaN is reported by the FE solver with its name, the step, the
stimulus and the cells, instead of propagating NaN or being mistaken for a step-size problem."""

import numpy as np
import pytest

from gelkit.errors import ConvergenceError
from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.theory.flory_rehner import chi_free

NV_VM, PHI_I, PHI_F = 1e-4, 0.125, 0.125 / 0.8**3
CHI_I, CHI_F = float(chi_free(PHI_I, NV_VM)), float(chi_free(PHI_F, NV_VM))


class NaNAbove(ConstantChi):
    """Constant chi that breaks (NaN) once phi exceeds ``phi_bad``: a buggy third-party model."""

    phi_bad = 0.2

    def _poison(self, phi, value):
        return np.where(np.asarray(phi) > self.phi_bad, np.nan, value)

    def f_mix(self, phi, s):
        return self._poison(phi, super().f_mix(phi, s))

    def df_mix(self, phi, s):
        return self._poison(phi, super().df_mix(phi, s))

    def d2f_mix(self, phi, s):
        return self._poison(phi, super().d2f_mix(phi, s))


def test_nan_from_the_mixing_model_is_reported_with_step_stimulus_cells_and_name():
    mesh = box_mesh((2, 2, 2), size=(15.0, 15.0, 15.0), fiber=(1, 1))
    problem = CellProblem(mesh, NaNAbove(), NV_VM, PHI_I, (CHI_I, CHI_F))
    with pytest.raises(ConvergenceError) as info:
        HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
    e, msg = info.value, str(info.value)
    assert "non-finite" in msg and "NaNAbove" in msg and "chi =" in msg, msg
    assert "cell" in msg and "phi =" in msg, msg
    assert e.step >= 1 and CHI_I <= e.reached < e.stimulus <= CHI_F
    assert len(e.history["steps"]) == e.step  # finished steps kept
    assert e.history["stats"]["iterations"]["cutbacks"] == 0  # not mistaken for a too-large step
    assert all(np.isfinite(r["alpha_perp"]) for r in e.history["steps"])


def test_nan_in_the_initial_state_names_step_0():
    class NaNEverywhere(NaNAbove):
        phi_bad = 0.0

    mesh = box_mesh((1, 1, 1), size=(10.0, 10.0, 10.0))
    problem = CellProblem(mesh, NaNEverywhere(), NV_VM, PHI_I, (CHI_I, CHI_F))
    with pytest.raises(ConvergenceError) as info:
        HexFESolver(HexFESolver.Params(linear="direct")).solve(problem)
    assert info.value.step == 0 and "NaNEverywhere" in str(info.value)


def test_a_fiber_cells_nonfinite_stress_is_not_described_as_a_polymer_fraction():
    """An elastic fiber's cells (the bonded assembler's ``body``) have a J but no polymer
    fraction: the diagnosis names them as fiber cells; a gel cell keeps its phi."""
    from types import SimpleNamespace

    from gelkit_builtins.fe.newton import Newton

    def diagnose(bad_cell):
        sig = np.zeros((4, 3, 3))
        sig[bad_cell] = np.nan
        asm = SimpleNamespace(material=SimpleNamespace(phi0=PHI_I, mixing=ConstantChi()),
                              body=np.array([2, 3]),
                              cell_fields=lambda u, s: {"J": np.array([1.0, 1.25, 0.5, 0.9]),
                                                        "cauchy_stress": sig})
        return Newton.where_nonfinite(SimpleNamespace(asm=asm, stimulus_name="chi"), None, CHI_I,
                                      None, "tangent")

    msg = diagnose(2)
    assert "1 of 4 cells have a non-finite stress (1 in the fiber; first: cell 2, a fiber cell, " \
           "J = 0.5;" in msg and "phi" not in msg, msg
    msg = diagnose(1)
    assert f"(0 in the fiber; first: cell 1, J = 1.25, phi = {PHI_I / 1.25:.6g};" in msg, msg
