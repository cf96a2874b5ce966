"""The material's tensor methods are its contract; the assembler's fast path must agree with it.

:class:`GelMaterial` states Eq. 22 as tensors (``first_piola``, ``tangent``, ``cauchy``). For
speed, :class:`Assembler` never calls them: it rebuilds stress and tangent from the scalar pieces
(``c1``, ``pressure_terms``) with spatial gradients. These tests assemble the element forces and
stiffness from the tensor methods at random deformation gradients (distorted cells, random
displacements, both elements, two mixing models) and require the fast path to give the same.
"""

import numpy as np
import pytest

from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.fe.material import GelMaterial
from gelkit_builtins.models.constant_chi import ConstantChi
from gelkit_builtins.models.peo import PEODormidontova
from gelkit_builtins.theory.network import GaussianNetwork

from .conftest import NV_VM, PHI_I

MODELS = [(ConstantChi(), 0.56), (PEODormidontova(), 330.0)]


def _tensor_path(asm, u, s):
    """Element forces f_aic = sum_q dV P_iJ dN_aJ and stiffness K_aibkc = sum_q dV A_iJkL dN_aJ dN_bL
    from the material's tensor methods (the contract), one cell chunk at a time."""
    mat = asm.material
    f_aic, K_aibkc = [], []
    for sl in asm._slices:
        dNdX_aJqc, F_iJqc = asm._kinematics(u, sl)
        dV_qc = asm.dV_qc[:, sl]
        P_iJqc = mat.first_piola(F_iJqc, s)
        A_iJkLqc = mat.tangent(F_iJqc, s)
        f_aic.append(np.einsum("iJqc,aJqc,qc->aic", P_iJqc, dNdX_aJqc, dV_qc, optimize=True))
        K_aibkc.append(np.einsum("iJkLqc,aJqc,bLqc,qc->aibkc", A_iJkLqc, dNdX_aJqc, dNdX_aJqc, dV_qc,
                                 optimize=True))
    return np.concatenate(f_aic, axis=-1), np.concatenate(K_aibkc, axis=-1)


@pytest.mark.parametrize("element", ["hex8", "hex27"])
@pytest.mark.parametrize("mixing,s", MODELS, ids=["constant-chi", "peo"])
def test_the_assemblers_fast_path_equals_the_materials_tensors(mixing, s, element, rng):
    mesh = box_mesh((2, 1, 2), size=(1.0, 1.3, 0.8), element=element)
    mesh.points[:] += 0.03 * rng.standard_normal(mesh.points.shape)      # distorted cells
    asm = Assembler(mesh, GelMaterial(mixing, GaussianNetwork(NV_VM), PHI_I), "full")
    u = 0.03 * rng.standard_normal(asm.n_dof)                            # random F per Gauss point
    assert asm.admissible(u)                                             # J > phi0 everywhere
    _, F_iJqc = asm._kinematics(u, slice(None))
    assert np.ptp(F_iJqc, axis=(2, 3)).max() > 0.05                      # F really varies
    f_aic, K_aibkc = _tensor_path(asm, u, s)
    # scatter the tensor path with the mesh's dofs, exactly as any assembler would
    dof_aic = asm.dof_aic
    f_ref = np.bincount(dof_aic.ravel(), weights=f_aic.ravel(), minlength=asm.n_dof)
    rows = np.broadcast_to(dof_aic[:, :, None, None, :], K_aibkc.shape).ravel()
    cols = np.broadcast_to(dof_aic[None, None, :, :, :], K_aibkc.shape).ravel()
    K_ref = np.zeros((asm.n_dof, asm.n_dof))
    np.add.at(K_ref, (rows, cols), K_aibkc.ravel())
    f, K = asm.residual(u, s)
    np.testing.assert_allclose(f, f_ref, rtol=0, atol=1e-12 * np.abs(f_ref).max())
    np.testing.assert_allclose(K.toarray(), K_ref, rtol=0, atol=1e-12 * np.abs(K_ref).max())


@pytest.mark.parametrize("mixing,s", MODELS, ids=["constant-chi", "peo"])
def test_cell_stress_equals_the_materials_cauchy(mixing, s, rng):
    mesh = box_mesh((2, 2, 1), size=(1.0, 1.0, 1.0), element="hex8")
    mesh.points[:] += 0.02 * rng.standard_normal(mesh.points.shape)
    asm = Assembler(mesh, GelMaterial(mixing, GaussianNetwork(NV_VM), PHI_I), "full")
    u = 0.03 * rng.standard_normal(asm.n_dof)
    assert asm.admissible(u)
    _, F_iJqc = asm._kinematics(u, slice(None))
    sig_ijqc = asm.material.cauchy(F_iJqc, s)
    ref_cij = np.einsum("ijqc,qc->cij", sig_ijqc, asm.dV_qc) / asm.V_c[:, None, None]
    got = asm.cell_fields(u, s)["cauchy_stress"]
    np.testing.assert_allclose(got, ref_cij, rtol=0, atol=1e-12 * np.abs(ref_cij).max())
