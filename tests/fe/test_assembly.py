"""Vectorised assembly: shape functions, residual = energy gradient, tangent = residual gradient."""

import numpy as np
import pytest

from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.box import box_mesh
from gelkit_builtins.lagrange import HEX8, HEX27
from gelkit_builtins.fe.material import GelMaterial
from gelkit_builtins.theory.network import GaussianNetwork

from .conftest import NV_VM, PHI_I

CASES = [("hex8", "full"), ("hex8", "mixed"), ("hex27", "full"), ("hex27", "mixed")]


def test_vtk_node_order_matches_vtk():
    vtk = pytest.importorskip("vtk")
    for el, cell in ((HEX8, vtk.vtkHexahedron()), (HEX27, vtk.vtkTriQuadraticHexahedron())):
        pc = cell.GetParametricCoords()
        ref = np.array([pc[i] for i in range(3 * el.n_nodes)]).reshape(-1, 3)
        np.testing.assert_allclose((el.xi_nodes + 1) / 2, ref)


@pytest.mark.parametrize("el", [HEX8, HEX27])
def test_shape_functions_interpolate_and_partition_unity(el):
    N, dN = el.shape(el.xi_nodes.T)
    np.testing.assert_allclose(N, np.eye(el.n_nodes), atol=1e-14)
    xi, _ = el.default_quadrature()
    N, dN = el.shape(xi)
    np.testing.assert_allclose(N.sum(0), 1, atol=1e-14)
    np.testing.assert_allclose(dN.sum(0), 0, atol=1e-13)


def _projected(J, X, dV, degree):
    """theta = L2(dV) projection of J onto polynomials of degree 0 or 1 in X, cell by cell
    (weighted least squares, independent of the assembler's orthonormal basis)."""
    theta = np.empty_like(J)
    for c in range(J.shape[1]):
        A = np.ones((J.shape[0], 1)) if degree == 0 else np.column_stack([np.ones(J.shape[0]), X[:, :, c].T])
        w = dV[:, c]
        coef = np.linalg.solve(A.T @ (w[:, None] * A), A.T @ (w * J[:, c]))
        theta[:, c] = A @ coef
    return theta


def _energy(asm, u, s):
    """Total energy (full: int W(F) dV; mixed: int [c1 I1 + U_net(J) + U_mix(Pi J)] dV, the
    network's -ln J at the Gauss points and only the mixing energy projected)."""
    from gelkit.thermo import mixing_density
    from gelkit_builtins.fe.material import det3

    mat = asm.material
    tot = 0.0
    X = np.einsum("aIc,aq->Iqc", np.transpose(asm.mesh.points[asm.mesh.cells], (1, 2, 0)), asm.N_aq)
    for sl in asm._slices:
        _, F = asm._kinematics(u, sl)
        dV = asm.dV_qc[:, sl]
        if asm.formulation == "full":
            tot += float((mat.energy(F, s) * dV).sum())
            continue
        I1 = np.einsum("iJqc,iJqc->qc", F, F)
        theta = _projected(det3(F), X[..., sl], dV, asm.element.order - 1)
        p0 = mat.phi0
        el = 0.5 * NV_VM * p0 * (p0 ** (-2 / 3) * I1 - 3)
        vol = -0.5 * NV_VM * p0 * np.log(det3(F) / p0) + mixing_density(mat.mixing, theta, p0, s)[0]
        tot += float(((el + vol) * dV).sum())
    return tot


@pytest.mark.parametrize("element,formulation", CASES)
def test_residual_and_tangent_against_finite_differences(model, rng, element, formulation):
    mesh = box_mesh((2, 1, 2), size=(1.0, 1.3, 0.8), element=element)
    mesh.points[:] += 0.03 * rng.standard_normal(mesh.points.shape)  # distorted cells
    asm = Assembler(mesh, GelMaterial(model, GaussianNetwork(NV_VM), PHI_I), formulation)
    u = 0.03 * rng.standard_normal(asm.n_dof)
    s = 0.56
    f, K = asm.residual(u, s)
    v = rng.standard_normal(asm.n_dof)
    h = 1e-5
    dE = (_energy(asm, u + h * v, s) - _energy(asm, u - h * v, s)) / (2 * h)
    assert dE == pytest.approx(f @ v, rel=1e-6)
    h = 1e-6
    df = (asm.residual(u + h * v, s, False) - asm.residual(u - h * v, s, False)) / (2 * h)
    assert np.abs(K @ v - df).max() < 1e-6 * np.abs(df).max()
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()


def test_unit_translation_has_no_force_and_volume(model):
    mesh = box_mesh((2, 2, 1), size=(2.0, 1.0, 3.0), element="hex27")
    asm = Assembler(mesh, GelMaterial(model, GaussianNetwork(NV_VM), PHI_I))
    assert asm.volume == pytest.approx(6.0, rel=1e-13)
    u = np.tile([0.3, -0.2, 0.1], mesh.n_points)
    f, K = asm.residual(u, 0.5432091280)
    assert np.abs(K @ u).max() < 1e-12 * abs(K).max()


@pytest.mark.parametrize("element", ["hex8", "hex27"])
def test_mixed_equals_full_for_homogeneous_deformation(model, element):
    """Pi J = J when J is constant: the mixed and full forces agree under a uniform stretch."""
    mesh = box_mesh((2, 1, 2), size=(1.0, 1.3, 0.8), element=element)
    mat = GelMaterial(model, GaussianNetwork(NV_VM), PHI_I)
    Fm = np.array([[1.05, 0.02, 0.0], [0.0, 0.93, 0.01], [0.03, 0.0, 1.1]])
    u = ((mesh.points @ Fm.T) - mesh.points).ravel()
    f_full = Assembler(mesh, mat, "full").residual(u, 0.56, False)
    f_mixed = Assembler(mesh, mat, "mixed").residual(u, 0.56, False)
    np.testing.assert_allclose(f_mixed, f_full, atol=1e-12 * np.abs(f_full).max())


def test_pressure_basis_is_orthonormal_and_reproduces_linear_fields(rng):
    """Q2/P1: the basis is L2(dV)-orthonormal and the projection keeps linear fields exactly."""
    mesh = box_mesh((2, 2, 1), size=(1.0, 1.3, 0.8), element="hex27")
    mesh.points[:] += 0.03 * rng.standard_normal(mesh.points.shape)
    asm = Assembler(mesh, GelMaterial(None, GaussianNetwork(NV_VM), PHI_I), "mixed")
    Q, dV = asm.Q_qkc, asm.dV_qc
    np.testing.assert_allclose(np.einsum("qkc,qlc,qc->klc", Q, Q, dV), np.eye(4)[:, :, None] * np.ones(mesh.n_cells), atol=1e-12)
    X = np.einsum("aIc,aq->Iqc", np.transpose(mesh.points[mesh.cells], (1, 2, 0)), asm.N_aq)
    lin = 0.3 + X[0] - 2 * X[1] + 0.5 * X[2]
    np.testing.assert_allclose(asm._project(lin, slice(None)), lin, atol=1e-12)
    quad = X[0] ** 2
    assert np.abs(asm._project(quad, slice(None)) - quad).max() > 1e-4  # a proper projection


@pytest.mark.parametrize("element,formulation", CASES)
def test_pattern_from_the_node_graph_is_the_global_pattern_and_assembles_the_cell_sum(model, rng, element,
                                                                                     formulation):
    """The CSR pattern built from the node graph chunk by chunk (Assembler._build_pattern) is the
    one-shot pattern of all cells' (3 n_a)^2 DOF pairs, every cell entry sits at its (row, column),
    and the tangent is the plain sum of the cell blocks; cells shuffled and small chunks, so the
    chunks' data ranges overlap."""
    sp = pytest.importorskip("scipy.sparse")
    mesh = box_mesh((3, 2, 2), size=(1.0, 1.3, 0.8), element=element)
    mesh.points[:] += 0.03 * rng.standard_normal(mesh.points.shape)
    mesh.cells[:] = mesh.cells[rng.permutation(mesh.n_cells)]
    asm = Assembler(mesh, GelMaterial(model, GaussianNetwork(NV_VM), PHI_I), formulation, chunk=5)
    n, n_c = asm.n_dof, mesh.n_cells
    dof_cA = asm.dof_aic.reshape(-1, n_c).T
    nA = dof_cA.shape[1]
    rows, cols = np.repeat(dof_cA, nA, axis=1), np.tile(dof_cA, nA)
    ref = sp.csr_matrix((np.ones(rows.size), (rows.ravel(), cols.ravel())), shape=(n, n))
    ref.sum_duplicates()
    ref.sort_indices()
    np.testing.assert_array_equal(asm.indptr, ref.indptr)
    np.testing.assert_array_equal(asm.indices, ref.indices)
    assert asm.nnz == ref.nnz and asm.indices.dtype == np.int32 and not asm.indices.flags.writeable
    lo_c = np.concatenate([np.full(sl.stop - sl.start, lo) for sl, (lo, _) in zip(asm._slices, asm._ranges)])
    pos = asm.map_cE + lo_c[:, None]
    np.testing.assert_array_equal(np.repeat(np.arange(n), np.diff(asm.indptr))[pos], rows)
    np.testing.assert_array_equal(asm.indices[pos], cols)
    u = 0.03 * rng.standard_normal(n)
    _, K = asm.residual(u, 0.56)
    dense = np.zeros((n, n))
    for sl in asm._slices:
        np.add.at(dense, (rows[sl], cols[sl]), asm._cell_arrays(u, 0.56, sl, True)[1].reshape(len(rows[sl]), -1))
    np.testing.assert_allclose(K.toarray(), dense, rtol=0, atol=1e-13 * np.abs(dense).max())
    assert np.shares_memory(K.indices, asm.indices)   # no copy of the pattern per tangent
