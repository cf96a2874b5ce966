"""Vectorised residual and tangent of the gel on a hexahedral mesh (no loop over elements).

Arrays carry the element-local indices first and ``(q, c)`` (quadrature point, cell) last, with
the index names in the variable names: ``dNdX_aJqc``, ``dV_qc``, ``F_iJqc``. The tangent of one
chunk of cells is one array ``K_aibkc`` (node a, component i; node b, component k; cell c) that
is summed into a fixed CSR pattern through a precomputed map, so a tangent costs a few einsums
and one ``np.bincount``.

Formulations
------------
``full``  the energy of :mod:`material` at every Gauss point (hex8 2^3, hex27 3^3).
``mixed`` three-field (u, p, theta) with p and theta discontinuous and condensed per element:
          Q1/P0 on hex8 (mean dilatation), Q2/P1-disc on hex27 (the inf-sup stable pair; P1 in
          physical coordinates, which keeps its order on curved elements). The mixing energy
          U_mix (the stiff, nearly incompressible part) is evaluated at theta = Pi J, the L2(dV)
          projection of J onto the element's pressure space, which removes volumetric locking.
          The network's -ln J term (Eq. 2) stays at the Gauss points: it is soft (Nv/Vm), so it
          does not lock, and it is a barrier that keeps every Gauss point at J > 0 where the
          gel is squeezed towards phi = 1 (a projected energy alone lets single points collapse).
          The condensed energy is sum_c int [c1 I1 + U_net(J) + U_mix(Pi J)] dV; Pi is
          self-adjoint, so its residual is the full one with p = U_net'(J) + Pi U_mix'(theta),
          and its tangent is exact and symmetric.

With g_ai = dN_a/dx_i = dN_a/dX_J Fi_Ji (spatial gradients) the consistent tangent reads
    K_aibk = sum_q dV [ 2 c1 d_ik dN_a.dN_b + J (p + J p'_q) g_ai g_bk - p J g_ak g_bi ]
             + sum_kl c_k,ai H_kl c_l,bk                                    (mixed only)
with p'_q the Gauss-point part of dp/dJ (full: all of it; mixed: the network's), Q_qk the
pressure basis orthonormal in L2(dV) on the cell, c_k,ai = sum_q dV Q_qk J g_ai (the projected
variation of J) and H_kl = sum_q dV U_mix''(theta) Q_qk Q_ql. For P0 (one basis function
1/sqrt(V_c)) the last term is V_c U_mix''(theta_c) b_ai b_bk with b = c / sqrt(V_c).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from gelkit.thermo import mixing_density
from gelkit_builtins.fe.material import adj3, det3, inv3
from gelkit_builtins.lagrange import element_for

FORMULATIONS = ("full", "mixed")


class Assembler:
    """Residual and tangent of the gel for displacement vectors u (n_points*3, interleaved).

    Parameters
    ----------
    mesh : :class:`gelkit.mesh.Mesh` (hex8 or hex27, VTK order).
    material : :class:`gelkit_builtins.fe.material.GelMaterial`.
    formulation : "full" or "mixed" (Q1/P0 on hex8, Q2/P1-disc on hex27).
    chunk : cells per vectorised block (bounds the memory of one ``K_aibkc`` block).
    """

    def __init__(self, mesh, material, formulation: str = "full", chunk: int | None = None):
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
        self.mesh, self.material, self.formulation = mesh, material, formulation
        self.element = element_for(mesh.nodes_per_cell)
        self.n_dof = 3 * mesh.n_points
        #: the nodes whose displacements enter each cell's kinematics (n_c, n_a), the offset of
        #: F's diagonal not carried by them (zero here; a prescribed stretch in subclasses)
        self.cell_nodes, self.F_offset = mesh.cells, np.zeros(3)
        X_Iqc = self._geometry(mesh)
        n_a = self.cell_nodes.shape[1]
        self.V_c = self.dV_qc.sum(axis=0)
        self.volume = float(self.V_c.sum())
        if formulation == "mixed":
            self.Q_qkc = pressure_basis(X_Iqc, self.dV_qc, self.element.order - 1)
        # chunks of cells: keep one K_aibkc block below ~40 MB
        nk = (3 * n_a) ** 2
        self.chunk = int(chunk or max(64, 150_000 // nk))
        n_c = len(self.cell_nodes)
        self._slices = [slice(i, min(i + self.chunk, n_c)) for i in range(0, n_c, self.chunk)]
        # element dofs (a, i, c) and the CSR pattern with the map of each (a,i,b,k,c) entry
        self.dof_aic = (3 * self.cell_nodes.T[:, None, :] + np.arange(3)[None, :, None])
        t0 = time.perf_counter()
        self._build_pattern()
        self.setup_time = time.perf_counter() - t0
        self.timings = {"residual": 0.0, "tangent": 0.0, "n_residual": 0, "n_tangent": 0}

    def _geometry(self, mesh):
        """Shape functions, their physical gradients ``dNdX_aJqc`` and the weights ``dV_qc`` at
        the element's full Gauss rule (hex8 2^3, hex27 3^3); returns the Gauss points X_Iqc the
        pressure basis of the mixed formulation is built on."""
        xi_Jq, w_q = self.element.default_quadrature()
        self.N_aq, dNdxi_aJq = self.element.shape(xi_Jq)
        X_aIc = np.transpose(mesh.points[mesh.cells], (1, 2, 0))
        self.dNdX_aJqc, self.dV_qc = physical_gradients(X_aIc, dNdxi_aJq, w_q)
        return np.einsum("aIc,aq->Iqc", X_aIc, self.N_aq)

    # ------------------------------------------------------------------ sparsity
    def _build_pattern(self):
        """CSR pattern of the tangent and the position ``map_cE`` of each cell entry in it.

        Node m carries DOFs 3m, 3m+1, 3m+2, so the pattern is the node graph (nodes sharing a
        cell) with every entry a full 3x3 block: node a with neighbours m_0 < m_1 < ... (deg_a of
        them, starting at nptr_a in the node graph) has DOF rows 3a+i starting at
        9 nptr_a + 3 i deg_a, and column 3 m_j + k at offset 3 j + k in them. Only the node graph
        (n_a^2 pairs per cell, not (3 n_a)^2) is sorted; the DOF pattern and the map follow
        chunk by chunk, with indices int32 where they fit.
        """
        cells = self.cell_nodes
        n_c, n_a = cells.shape
        n_p = self.n_dof // 3
        key = (cells[:, :, None].astype(np.int64) * n_p + cells[:, None, :]).ravel()
        pairs, pos_cab = np.unique(key, return_inverse=True)
        del key
        row, col = np.divmod(pairs, n_p)
        del pairs
        deg = np.bincount(row, minlength=n_p)
        nptr = np.concatenate([[0], np.cumsum(deg)])
        self.nnz = nnz = 9 * int(nptr[-1])
        itype = np.int32 if nnz < 2**31 else np.int64
        start_pi = 9 * nptr[:-1, None] + 3 * np.arange(3) * deg[:, None]   # DOF row 3a + i
        self.indptr = np.append(start_pi.ravel(), nnz).astype(itype)
        # row 3a + i repeats node a's DOF columns 3 m_j + k (j over its neighbours, k = 0..2)
        cols_jk = (3 * col[:, None] + np.arange(3)).astype(itype).ravel()
        del row, col
        shift = np.repeat((start_pi - 3 * nptr[:-1, None]).ravel().astype(itype), 3 * np.repeat(deg, 3))
        shift -= np.arange(nnz, dtype=itype)
        self.indices = cols_jk[np.negative(shift, out=shift)]
        del cols_jk, shift
        # every tangent shares them (no copy per tangent): read-only against in-place changes
        self.indptr.flags.writeable = self.indices.flags.writeable = False
        # map of (c, a, i, b, k): 9 nptr_a + 3 i deg_a + 3 j_ab + k; each chunk adds into the data
        # range it touches (small for spatially ordered cells), the map relative to its start
        j_cab = pos_cab.reshape(n_c, n_a, n_a) - nptr[cells][:, :, None]
        del pos_cab
        self.map_cE = np.empty((n_c, 9 * n_a * n_a), dtype=itype)
        self._ranges = []
        for sl in self._slices:
            m = (start_pi[cells[sl]][:, :, :, None, None] + 3 * j_cab[sl][:, :, None, :, None]
                 + np.arange(3)).reshape(len(cells[sl]), -1)
            lo, hi = int(m.min()), int(m.max()) + 1
            self.map_cE[sl] = m - lo
            self._ranges.append((lo, hi))

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self, u, sl):
        u_aic = u.reshape(-1, 3)[self.cell_nodes[sl]].transpose(1, 2, 0)
        dNdX_aJqc = self.dNdX_aJqc[..., sl]
        F_iJqc = np.einsum("aic,aJqc->iJqc", u_aic, dNdX_aJqc)
        for i in range(3):
            F_iJqc[i, i] += 1.0 + self.F_offset[i]
        return dNdX_aJqc, F_iJqc

    def _project(self, f_qc, sl):
        """Pi f: L2(dV) projection of a Gauss-point field (..., q, c) onto each cell's pressure
        space (leading axes: several fields at once)."""
        Q_qkc = self.Q_qkc[..., sl]
        return np.einsum("qkc,...kc->...qc", Q_qkc, np.einsum("qkc,...qc->...kc", Q_qkc, f_qc * self.dV_qc[:, sl]))

    def _stress_terms(self, F_iJqc, s, sl):
        """Fi, J, c1, p and the two parts of dp/dJ per Gauss point: (dp_q, dp_theta).
        Full: dp_q is all of dp/dJ, dp_theta None. Mixed: p = U_net'(J) + Pi U_mix'(theta),
        dp_q = U_net''(J) at the Gauss points, dp_theta = U_mix''(theta) (for H of the tangent)."""
        Fi_JiQc, J_qc = inv3(F_iJqc)
        I1_qc = np.einsum("iJqc,iJqc->qc", F_iJqc, F_iJqc)
        c1_qc = self.material.c1(I1_qc, J_qc)
        if self.formulation == "full":
            p, dp = self.material.pressure_terms(I1_qc, J_qc, s)
            return Fi_JiQc, J_qc, c1_qc, p, dp, None
        p_net, dp_net = self.material.network_pressure(I1_qc, J_qc)
        p_mix, dp_mix = self.material.mixing_pressure(self._project(J_qc, sl), s)
        return Fi_JiQc, J_qc, c1_qc, p_net + self._project(p_mix, sl), dp_net, dp_mix

    def min_volume_ratio(self, u):
        """Smallest J (full) or theta (mixed) and smallest Gauss-point J: admissibility checks."""
        jmin, tmin = np.inf, np.inf
        for sl in self._slices:
            _, F_iJqc = self._kinematics(u, sl)
            J_qc = det3(F_iJqc)
            jmin = min(jmin, float(J_qc.min()))
            if self.formulation == "mixed":
                tmin = min(tmin, float(self._project(J_qc, sl).min()))
        return (jmin if self.formulation == "full" else tmin), jmin

    def admissible(self, u, margin: float = 0.0) -> bool:
        """True if every point keeps J > phi0 (full) or theta > phi0 and J > 0 (mixed)."""
        vol, jmin = self.min_volume_ratio(u)
        phi0 = self.material.phi0
        return bool(np.isfinite(vol) and vol > phi0 * (1 + margin) and jmin > 0)

    # ------------------------------------------------------------------ energy / boundary
    def energy(self, u, s, margin: float | None = None) -> float:
        """Total energy E(u) of the cell (kT/v times volume), whose gradient is :meth:`residual`.

        Full: sum_c int W(F) dV with W of Eq. 22. Mixed: sum_c int [phi0 W_net(I1, J) + J f_mix at
        theta = Pi J] dV, the network (Eq. 2, with its -ln J barrier) at the Gauss points and only
        the mixing energy on the projected volume ratio (module docstring). Requires an admissible
        u (:meth:`admissible`); the free macroscopic stretch does no external work, so equilibrium
        is a stationary point of E and a stable one a local minimum. With ``margin``, u is checked
        as :meth:`admissible` does, on the same kinematics, and E = inf where it is not (the
        material is then not evaluated on an inadmissible cell chunk).
        """
        mat = self.material
        phi0 = mat.phi0
        floor = None if margin is None else phi0 * (1 + margin)
        E = 0.0
        for sl in self._slices:
            _, F_iJqc = self._kinematics(u, sl)
            dV_qc = self.dV_qc[:, sl]
            if self.formulation == "full":
                if floor is not None and not det3(F_iJqc).min() > floor:
                    return np.inf
                W_qc = mat.energy(F_iJqc, s)
            else:
                I1_qc = np.einsum("iJqc,iJqc->qc", F_iJqc, F_iJqc)
                J_qc = det3(F_iJqc)
                theta_qc = self._project(J_qc, sl)
                if floor is not None and not (theta_qc.min() > floor and J_qc.min() > 0):
                    return np.inf
                W_qc = (phi0 * mat.network.energy(phi0 ** (-2 / 3) * I1_qc, J_qc / phi0)
                        + mixing_density(mat.mixing, theta_qc, phi0, s)[0])
            E += float((W_qc * dV_qc).sum())
        return E

    def max_step(self, u, du, fraction: float = 0.95, margin: float = 0.0, cap: float = 1.0) -> float:
        """Largest alpha in (0, cap] such that u + a du keeps every Gauss point admissible for all
        0 <= a <= alpha, with at most ``fraction`` of each point's distance to the boundary used up
        (fraction-to-boundary rule of interior-point methods):

            J_q(a) - b >= (1 - fraction) (J_q(0) - b),   b = phi0 (1 + margin)   (full: J; mixed: theta)
            J_q(a) >= (1 - fraction) J_q(0)                                      (mixed: Gauss-point J)

        J_q(a) = det(F + a G) = det F + a adj(F):G^T + a^2 adj(G):F^T + a^3 det G (adj the adjugate,
        inv3's cofactor matrix) is a cubic in a, its coefficients products of F's and G's entries (no
        inverse); theta = Pi J is the same cubic with projected coefficients. The first root of
        each cubic in (0, cap] is found directly (:func:`first_root`), so no trial is rejected.
        """
        phi0 = self.material.phi0
        b = phi0 * (1 + margin)
        alpha = float(cap)
        uu_pix = np.stack([u.reshape(-1, 3), du.reshape(-1, 3)], axis=-1)
        for sl in self._slices:
            # F (x = 0) and G (x = 1) in one batched product over cells, and their adjugates
            dNdX_aJqc = self.dNdX_aJqc[..., sl]
            n_a, _, n_q, n_c = dNdX_aJqc.shape
            FG_cixJq = np.matmul(uu_pix[self.cell_nodes[sl]].transpose(0, 2, 3, 1).reshape(n_c, 6, n_a),
                                 dNdX_aJqc.transpose(3, 0, 1, 2).reshape(n_c, n_a, 3 * n_q))
            FG_iJxqc = np.ascontiguousarray(FG_cixJq.reshape(n_c, 3, 2, 3, n_q).transpose(1, 3, 2, 4, 0))
            for i in range(3):
                FG_iJxqc[i, i, 0] += 1.0 + self.F_offset[i]
            adj_ijxqc = adj3(FG_iJxqc)
            det_xqc = np.einsum("jxqc,jxqc->xqc", FG_iJxqc[0], adj_ijxqc[:, 0])  # Laplace on row 0
            mix_xqc = np.einsum("ijxqc,jixqc->xqc", adj_ijxqc, FG_iJxqc[:, :, ::-1])  # adj F:G^T, adj G:F^T
            coef_kqc = np.stack([det_xqc[0], mix_xqc[0], mix_xqc[1], det_xqc[1]])
            if self.formulation == "full":
                vol_kqc, floor = coef_kqc, b
            else:
                vol_kqc = self._project(coef_kqc, sl)  # the four coefficients at once
                floor = b
                gauss = coef_kqc.copy()
                gauss[0] *= fraction  # J_q(a) - (1 - fraction) J_q(0)
                alpha = min(alpha, first_root(gauss.reshape(4, -1), alpha))
            slack_kqc = vol_kqc.copy()
            slack_kqc[0] = fraction * (vol_kqc[0] - floor)
            alpha = min(alpha, first_root(slack_kqc.reshape(4, -1), alpha))
        return alpha

    # ------------------------------------------------------------------ residual / tangent
    def residual(self, u, s, tangent: bool = True):
        """Internal force f (n_dof,) and, if ``tangent``, the CSR tangent K (n_dof, n_dof)."""
        t0 = time.perf_counter()
        f = np.zeros(self.n_dof)
        data = np.zeros(self.nnz) if tangent else None
        f_aic_all = np.empty(self.dof_aic.shape)
        for sl, (lo, hi) in zip(self._slices, self._ranges):
            f_aic_all[..., sl], K_cE = self._cell_arrays(u, s, sl, tangent)
            if tangent:
                data[lo:hi] += np.bincount(self.map_cE[sl].ravel(), weights=K_cE.ravel(), minlength=hi - lo)
        f += np.bincount(self.dof_aic.ravel(), weights=f_aic_all.ravel(), minlength=self.n_dof)
        dt = time.perf_counter() - t0
        if tangent:
            self.timings["tangent"] += dt
            self.timings["n_tangent"] += 1
            K = sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_dof, self.n_dof))
            return f, K
        self.timings["residual"] += dt
        self.timings["n_residual"] += 1
        return f

    def _cell_arrays(self, u, s, sl, tangent):
        dNdX_aJqc, F_iJqc = self._kinematics(u, sl)
        Fi_JiQc, J_qc, c1_qc, p, dp_q, dp_theta = self._stress_terms(F_iJqc, s, sl)
        dV_qc = self.dV_qc[:, sl]
        g_aiqc = np.einsum("aJqc,Jiqc->aiqc", dNdX_aJqc, Fi_JiQc)
        pJdV_qc = p * J_qc * dV_qc
        f_aic = np.einsum("iJqc,aJqc,qc->aic", F_iJqc, dNdX_aJqc, 2 * c1_qc * dV_qc, optimize=True)
        f_aic += np.einsum("aiqc,qc->aic", g_aiqc, pJdV_qc)
        if not tangent:
            return f_aic, None
        # the (A = (a, i)) x (B = (b, k)) products run as batched matrix products over cells
        n_a, n_q, n_c = g_aiqc.shape[0], g_aiqc.shape[2], g_aiqc.shape[3]
        nA = 3 * n_a
        g_cqA = np.ascontiguousarray(g_aiqc.reshape(nA, n_q, n_c).transpose(2, 1, 0))
        dN_cqJa = np.ascontiguousarray(dNdX_aJqc.transpose(3, 2, 1, 0)).reshape(n_c, n_q * 3, n_a)
        w_cq = np.ascontiguousarray((2 * c1_qc * dV_qc).T)
        M_cab = np.matmul((dN_cqJa * np.repeat(w_cq, 3, axis=1)[:, :, None]).transpose(0, 2, 1), dN_cqJa)
        pJdV_cq = np.ascontiguousarray(pJdV_qc.T)
        # -p J g_ak g_bi: the (i, k)-swapped copy of sum_q pJdV g_ai g_bk
        G_cAB = np.matmul((g_cqA * pJdV_cq[:, :, None]).transpose(0, 2, 1), g_cqA)
        K_caibk = -G_cAB.reshape(n_c, n_a, 3, n_a, 3).transpose(0, 1, 4, 3, 2)
        wg_cq = np.ascontiguousarray((J_qc * (p + J_qc * dp_q) * dV_qc).T)
        K_cAB = np.matmul((g_cqA * wg_cq[:, :, None]).transpose(0, 2, 1), g_cqA)
        if self.formulation == "mixed":
            Q_ckq = np.ascontiguousarray(self.Q_qkc[..., sl].transpose(2, 1, 0))
            c_ckA = np.matmul(Q_ckq * (J_qc * dV_qc).T[:, None, :], g_cqA)
            H_ckl = np.matmul(Q_ckq * (dp_theta * dV_qc).T[:, None, :], Q_ckq.transpose(0, 2, 1))
            K_cAB += np.matmul(c_ckA.transpose(0, 2, 1), np.matmul(H_ckl, c_ckA))
        K_caibk = K_caibk + K_cAB.reshape(n_c, n_a, 3, n_a, 3)
        for i in range(3):
            K_caibk[:, :, i, :, i] += M_cab
        return f_aic, K_caibk

    # ------------------------------------------------------------------ post-processing
    def cell_fields(self, u, s):
        """Cell averages: J, polymer fraction phi0/J, Cauchy stress (n_c, 3, 3)."""
        J_c = np.empty(self.mesh.n_cells)
        sig_cij = np.empty((self.mesh.n_cells, 3, 3))
        for sl in self._slices:
            _, F_iJqc = self._kinematics(u, sl)
            _, J_qc, c1_qc, p, _, _ = self._stress_terms(F_iJqc, s, sl)
            dV_qc = self.dV_qc[:, sl]
            V_c = self.V_c[sl]
            # Cauchy: 2 c1 F F^T / J + p I
            B_ijqc = np.einsum("iKqc,jKqc->ijqc", F_iJqc, F_iJqc)
            sig_ijqc = 2 * c1_qc * B_ijqc / J_qc
            for i in range(3):
                sig_ijqc[i, i] += p
            sig_cij[sl] = (np.einsum("ijqc,qc->cij", sig_ijqc, dV_qc) / V_c[:, None, None])
            J_c[sl] = (J_qc * dV_qc).sum(axis=0) / V_c  # = the mean of theta (Pi keeps means)
        return {"J": J_c, "polymer_fraction": self.material.phi0 / J_c, "cauchy_stress": sig_cij}

    def force_scale(self):
        """mu * || sum_q |dN/dX| dV || : the size of the nodal forces of a unit strain at shear
        modulus mu. Residual norms are divided by it (relative tolerance)."""
        w_aqc = np.sqrt(np.einsum("aJqc,aJqc->aqc", self.dNdX_aJqc, self.dNdX_aJqc))
        w_ac = np.einsum("aqc,qc->ac", w_aqc, self.dV_qc)
        nodal = np.bincount(self.cell_nodes.T.ravel(), weights=w_ac.ravel(), minlength=self.mesh.n_points)
        return self.material.shear_modulus * float(np.linalg.norm(np.repeat(nodal, 3)))


def physical_gradients(X_aIc, dNdxi_aJq, w_q):
    """(dNdX_aJqc, dV_qc): shape-function gradients in physical coordinates and quadrature
    weights times det(dX/dxi) of cells with nodes X_aIc; raises on an inverted cell."""
    dXdxi_IJqc = np.einsum("aIc,aJq->IJqc", X_aIc, dNdxi_aJq)
    dxidX_JIqc, detJ_qc = inv3(dXdxi_IJqc)
    if np.any(detJ_qc <= 0):
        bad = np.unique(np.nonzero(detJ_qc <= 0)[1])
        raise ValueError(f"{len(bad)} cells have non-positive Jacobians (first: {bad[:10].tolist()}); "
                         "the mesh is inverted or not in VTK node order")
    return np.einsum("aKq,KJqc->aJqc", dNdxi_aJq, dxidX_JIqc), detJ_qc * w_q[:, None]


def first_root(coef_kn, cap: float, iterations: int = 60) -> float:
    """Smallest a in (0, cap] where any cubic p_n(a) = sum_k coef_kn[k] a^k (coef_kn[0] > 0) reaches
    zero, or ``cap`` if none does. Between successive critical points (roots of p', closed form)
    p is monotone, so the first candidate (critical point or cap) with p <= 0 brackets the first
    root after the previous candidate; the roots are then bisected for all cubics at once (those
    whose bracket starts beyond another's end dropped: they cannot hold the smallest)."""
    # p(a) >= c0 + cap min(c1, 0) + cap^2 min(c2, 0) + cap^3 min(c3, 0) on [0, cap]: most cubics
    # (Gauss points far from their boundary) have no root there, and only the others are searched
    c0, c1, c2, c3 = coef_kn
    low = c0 + cap * (np.minimum(c1, 0) + cap * (np.minimum(c2, 0) + cap * np.minimum(c3, 0)))
    near = np.flatnonzero(~(low > 0))
    if near.size == 0:
        return float(cap)
    coef_kn = coef_kn[:, near]
    c0, c1, c2, c3 = coef_kn
    pval = lambda a: c0 + a * (c1 + a * (c2 + a * c3))  # noqa: E731
    # critical points of p: 3 c3 a^2 + 2 c2 a + c1 = 0
    qa, qb, qc = 3 * c3, 2 * c2, c1
    disc = qb**2 - 4 * qa * qc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        r1 = np.where(qa != 0, (-qb - sq) / (2 * qa), np.where(qb != 0, -qc / qb, np.nan))
        r2 = np.where(qa != 0, (-qb + sq) / (2 * qa), np.nan)
    crit = np.sort(np.stack([r1, r2]), axis=0)  # nan sorts last
    cand = np.concatenate([crit, np.full((1, len(c0)), float(cap))])
    cand = np.where((cand > 0) & (cand < cap), cand, np.nan)
    cand[2] = cap
    cand = np.sort(cand, axis=0)
    lo = np.zeros(len(c0))
    hi = np.full(len(c0), np.nan)
    for a in cand:  # at most three candidates, ascending
        ok = np.isfinite(a) & np.isnan(hi)
        neg = ok & (pval(np.where(ok, a, 0.0)) <= 0)
        hi = np.where(neg, a, hi)
        lo = np.where(ok & ~neg, a, lo)
    bad = np.isfinite(hi)
    if not np.any(bad):
        return float(cap)
    lo, hi = lo[bad], hi[bad]
    keep = lo < hi.min()  # a bracket beyond another cubic's end does not hold the smallest root
    lo, hi = lo[keep], hi[keep]
    c0, c1, c2, c3 = (ck[bad][keep] for ck in coef_kn)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        pos = pval(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    return float(min(lo.min(), cap))


def pressure_basis(X_Iqc, dV_qc, degree: int):
    """Q_qkc: a basis of the polynomials of total degree <= ``degree`` (0 or 1) in the physical
    coordinates of each cell, at its Gauss points, orthonormal in L2(dV) on the cell."""
    V_c = dV_qc.sum(axis=0)
    if degree == 0:
        return (1.0 / np.sqrt(V_c))[None, None, :] * np.ones((dV_qc.shape[0], 1, 1))
    Xc_Ic = np.einsum("Iqc,qc->Ic", X_Iqc, dV_qc) / V_c
    Y_Iqc = (X_Iqc - Xc_Ic[:, None, :]) / np.cbrt(V_c)  # centred, O(1)
    P_cqk = np.concatenate([np.ones((1,) + dV_qc.shape), Y_Iqc]).transpose(2, 1, 0)
    G_ckl = np.matmul(P_cqk.transpose(0, 2, 1) * dV_qc.T[:, None, :], P_cqk)
    L_ckl = np.linalg.cholesky(G_ckl)
    Q_cqk = np.linalg.solve(L_ckl, P_cqk.transpose(0, 2, 1)).transpose(0, 2, 1)  # P L^-T
    return np.ascontiguousarray(Q_cqk.transpose(1, 2, 0))
