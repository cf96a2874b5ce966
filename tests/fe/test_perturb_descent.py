"""The descent of ``on_unstable = "perturb"``: from a state pushed off a saddle along its unstable
mode, descent Newton minimises the energy down to a stable state below the saddle, however small
the push (through fiber D/d = 3, hex27 full integration, 3-D, level 0, Nv/Vm = 1e-6: the path
loses stability at chi ~ 0.5595, README "What the known unstable states are")."""

import numpy as np
import pytest

from gelkit.interfaces import CellProblem
from gelkit_builtins.fe.solver import HexFESolver
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.theory.flory_rehner import chi_free

from .conftest import PHI_I

fiber_cell = pytest.importorskip("gelkit_builtins.geometry.fiber_cell")

NV_VM = 1e-6
S_UNSTABLE = 0.5600


@pytest.fixture(scope="module")
def saddle():
    """(problem, q, verdict) at chi = 0.56 on the Nv/Vm = 1e-6 path, past the onset."""
    chi_i = float(chi_free(PHI_I, NV_VM))
    mesh = fiber_cell.FiberCell(fiber_cell.FiberCell.Params(d=10.0, l=30.0, L=30.0, D_over_d=3.0,
                                                            element="hex27", level=0)).build()
    problem = CellProblem(mesh, ConstantChi(), NV_VM, PHI_I, (chi_i, float(chi_free(PHI_I / 0.8**3, NV_VM))))
    _, cons, _, newton, _ = HexFESolver(HexFESolver.Params(reduction="none")).build(problem)
    q = np.zeros(cons.n_q)
    for t in np.linspace(0, 1, 6)[1:]:
        q, _ = newton.solve_at(q, chi_i + t * (S_UNSTABLE - chi_i), check=False)
    v = newton.stability(q, S_UNSTABLE)
    assert v.status == "unstable" and v.min_eigenvalue < 0
    return problem, q, v


@pytest.mark.parametrize("linear,sign", [("direct", 1.0), ("direct", -1.0), ("amg", 1.0)])
def test_descent_from_a_pushed_saddle_reaches_a_stable_state_below_it(saddle, linear, sign):
    """Pushed by 1e-6, 1e-4 or 1e-2 of the cell size along +-mode, the descent converges to a state
    that is stable (inertia of its tangent) and lower in energy than the saddle, the same state
    from every push. Its directions come from a positive definite shifted tangent (by inertia
    with the direct solver; with AMG, forced here to judge it by CG's negative curvature as above
    ``stability_max_dofs``): with a shift chosen only to make R.d < 0, the pushes of 1e-6 and
    1e-4 went back towards the saddle and the line search then found no decrease (measured), as
    the thin end gap's descent crept at the saddle's residual until it hit the cap on
    line-search cuts."""
    from gelkit_builtins.fe import stability as st

    problem, q, v = saddle
    _, cons, _, newton, _ = HexFESolver(HexFESolver.Params(reduction="none", linear=linear)).build(problem)
    newton.opt.stability_max_dofs = 0
    asm = newton.asm
    E_u = asm.energy(cons.expand(q), S_UNSTABLE)
    size = float(np.ptp(asm.mesh.points, axis=0).max())
    d = sign * v.mode
    ends = []
    for push in (1e-6, 1e-4, 1e-2):
        a = push * size / float(np.abs(cons.T @ d).max())
        newton._descent_sigma = 2 * abs(v.min_eigenvalue)
        q_b, hist = newton._newton(q + a * d, S_UNSTABLE, descent=True)
        assert hist["residual"][-1] < newton.opt.tol
        _, _, K = newton.residual_q(q_b, S_UNSTABLE)
        assert st.inertia_check(K, cons, eigen=False).status == "stable"
        E_b = asm.energy(cons.expand(q_b), S_UNSTABLE)
        assert E_b < E_u - 1e-12 * abs(E_u)
        ends.append((cons.T @ q_b, E_b))
    u_ref, E_ref = ends[-1]
    moved = float(np.abs(u_ref - cons.T @ q).max())
    assert moved > 1e-3 * size  # the stable state is not the saddle
    for u_b, E_b in ends[:-1]:
        assert float(np.abs(u_b - u_ref).max()) < 1e-6 * moved
        assert E_b == pytest.approx(E_ref, rel=1e-13, abs=1e-13 * abs(E_u))
