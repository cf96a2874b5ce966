"""Two bonded materials on one mesh: the gel of Eq. 22 on the gel cells and an elastic fiber (a
:class:`gelkit.interfaces.SolidMaterial` plugin) on the fiber's cells, sharing the interface
nodes (perfect bonding) and one displacement vector.

:class:`SolidAssembler` assembles any solid material with the generic hyperelastic kernel

    f_ai = sum_q dV P_iJ(H) dN_a/dX_J,    K_aibk = sum_q dV dN_a/dX_J A_iJkL(H) dN_b/dX_L,

H = grad u (the displacement gradient, never F: see :mod:`fiber_material`). It reuses the gel
assembler's chunking and fixed CSR pattern (it is an :class:`Assembler` of the fiber's cells
with another cell kernel). :class:`BondedAssembler` keeps the gel's own fast assembler on the
gel cells and sums the two residuals and tangents; every norm Newton takes (the force scale of
its relative tolerance) is the gel's, so a fiber 1e6 times stiffer does not loosen it.
"""

from __future__ import annotations

import numpy as np

from gelkit.mesh import Mesh
from gelkit_builtins.fe.assembly import Assembler
from gelkit_builtins.fe.fiber_material import identity_plus, jacobian_minus_one
from gelkit_builtins.fe.material import det3, inv3


def cells_of(mesh: Mesh, index) -> Mesh:
    """The mesh restricted to some cells, on all of the mesh's points (one global numbering)."""
    return Mesh(mesh.points, mesh.cells[np.asarray(index, dtype=np.int64)], mesh.point_sets,
                info=mesh.info)


class SolidAssembler(Assembler):
    """Residual and tangent of a solid material on the cells of ``mesh`` (full integration).

    ``material`` is a :class:`gelkit.interfaces.SolidMaterial`; ``mu_ref`` the gel's shear
    modulus, the unit of the material's moduli. ``stretch`` (3,) makes the solid stress-free in
    the homogeneously prestretched state diag(stretch) instead of the reference (a fiber bonded to
    a prestretched gel): with u_p = (stretch - 1) X its displacement, the solid sees
    H_p = grad(u - u_p) diag(stretch)^-1 and its energy per reference volume is J_p W(H_p),
    J_p = prod(stretch), so P = J_p P(H_p) diag(stretch)^-1 (the tangent likewise on both sides).
    """

    def __init__(self, mesh, material, mu_ref: float, chunk: int | None = None, stretch=None):
        self.mu_ref = float(mu_ref)
        super().__init__(mesh, material, "full", chunk=chunk)
        self.prestretch(np.ones(3) if stretch is None else stretch)

    def prestretch(self, stretch):
        """Make the solid stress-free at the homogeneous stretch diag(stretch) (default: 1)."""
        self.stretch = np.asarray(stretch, dtype=float).reshape(3)
        self._u_p = (self.mesh.points * (self.stretch - 1.0)).ravel()
        self._J_p = float(np.prod(self.stretch))

    def __repr__(self):
        return f"SolidAssembler({self.material!r}, {self.mesh.n_cells} cells, mu_ref={self.mu_ref:g})"

    def _gradient(self, u, sl):
        """(dN/dX, H_p): the displacement gradient from the solid's stress-free state."""
        u_aic = (u - self._u_p).reshape(-1, 3)[self.mesh.cells[sl]].transpose(1, 2, 0)
        dNdX_aJqc = self.dNdX_aJqc[..., sl]
        dNdx_aJqc = dNdX_aJqc / self.stretch[None, :, None, None]
        return dNdx_aJqc, np.einsum("aic,aJqc->iJqc", u_aic, dNdx_aJqc)

    def _cell_arrays(self, u, s, sl, tangent):
        dNdX_aJqc, H_iJqc = self._gradient(u, sl)     # gradients in the stress-free state
        dV_qc = self.dV_qc[:, sl] * self._J_p
        P_iJqc = self.material.first_piola(H_iJqc, self.mu_ref)
        f_aic = np.einsum("iJqc,aJqc,qc->aic", P_iJqc, dNdX_aJqc, dV_qc, optimize=True)
        if not tangent:
            return f_aic, None
        A_iJkLqc = self.material.tangent(H_iJqc, self.mu_ref)
        # K_aibk = sum_q dV dN_aJ A_iJkL dN_bL as two batched matrix products over (cell, point)
        n_a, n_q, n_c = dNdX_aJqc.shape[0], dNdX_aJqc.shape[2], dNdX_aJqc.shape[3]
        dN_cqaJ = np.ascontiguousarray(dNdX_aJqc.transpose(3, 2, 0, 1))
        A_cqJX = np.ascontiguousarray(A_iJkLqc.transpose(5, 4, 1, 0, 2, 3)).reshape(n_c, n_q, 3, 27)
        G_cqaikL = np.matmul(dN_cqaJ, A_cqJX).reshape(n_c, n_q, n_a, 3, 3, 3)
        G_ckAX = G_cqaikL.transpose(0, 4, 2, 3, 1, 5).reshape(n_c, 3, 3 * n_a, 3 * n_q)
        W_cXb = (dN_cqaJ * dV_qc.T[:, :, None, None]).transpose(0, 1, 3, 2).reshape(n_c, 1, 3 * n_q, n_a)
        K_ckaib = np.matmul(G_ckAX, W_cXb).reshape(n_c, 3, n_a, 3, n_a)
        return f_aic, K_ckaib.transpose(0, 2, 3, 4, 1)

    def min_volume_ratio(self, u):
        """Smallest J = det F at the Gauss points (twice: the gel's (theta, J) shape)."""
        jmin = self._J_p * min(float((1 + jacobian_minus_one(self._gradient(u, sl)[1])).min())
                               for sl in self._slices)
        return jmin, jmin

    def admissible(self, u, margin: float = 0.0) -> bool:
        """True if every Gauss point keeps J > 0 (no inverted fiber element)."""
        jmin, _ = self.min_volume_ratio(u)
        return bool(np.isfinite(jmin) and jmin > margin)

    def max_step(self, u, du, fraction: float = 0.95, margin: float = 0.0, cap: float = 1.0) -> float:
        """Largest alpha in (0, cap] with J_q(a) >= (1 - fraction) J_q(0) at every Gauss point for
        all 0 <= a <= alpha (fraction-to-boundary rule; ``margin`` is the gel's and unused here).

        J_q(a) = det(F + a G) = J (1 + a tr M + a^2 (tr^2 M - tr M^2)/2 + a^3 det M), M = F^-1 G
        (gradients from the stress-free state); its first root in (0, cap] comes from the roots
        t = 1/a of the reversed cubic, the eigenvalues of one companion matrix per point.
        """
        alpha = float(cap)
        for sl in self._slices:
            dNdx_aJqc, H_iJqc = self._gradient(u, sl)
            du_aic = du.reshape(-1, 3)[self.mesh.cells[sl]].transpose(1, 2, 0)
            G_iJqc = np.einsum("aic,aJqc->iJqc", du_aic, dNdx_aJqc)
            Fi = inv3(identity_plus(H_iJqc))[0]
            M = np.einsum("iKqc,Kjqc->ijqc", Fi, G_iJqc)
            tr, tr2 = np.einsum("iiqc->qc", M), np.einsum("ijqc,jiqc->qc", M, M)
            # J(a) - (1 - fraction) J(0) = J (fraction + a tr M + ...): reversed, monic in t = 1/a
            c1, c2, c3 = (x.ravel() / fraction for x in (tr, 0.5 * (tr * tr - tr2), det3(M)))
            comp = np.zeros((c1.size, 3, 3))
            comp[:, 0, :] = -np.stack([c1, c2, c3], -1)
            comp[:, 1, 0] = comp[:, 2, 1] = 1.0
            t = np.linalg.eigvals(comp)
            real = np.abs(t.imag) <= 1e-10 * np.maximum(np.abs(t), 1e-300)
            t_max = np.where(real, t.real, -np.inf).max(initial=-np.inf)
            if t_max > 1.0 / alpha:
                alpha = 1.0 / t_max
        return alpha

    def energy(self, u, s=None, margin: float | None = None) -> float:
        """Strain energy of the solid, sum_q W dV (kT/v times the volume unit); with ``margin``,
        inf where u is not :meth:`admissible`."""
        if margin is not None and not self.admissible(u, margin):
            return np.inf
        return self._J_p * float(sum((self.material.energy(self._gradient(u, sl)[1], self.mu_ref)
                                      * self.dV_qc[:, sl]).sum() for sl in self._slices))

    def cell_fields(self, u, s=None):
        """Cell averages: J (from the reference), Cauchy stress (n_c, 3, 3), strain energy W per
        reference volume."""
        n_c = self.mesh.n_cells
        J_c, W_c, sig_cij = np.empty(n_c), np.empty(n_c), np.empty((n_c, 3, 3))
        for sl in self._slices:
            _, H = self._gradient(u, sl)
            dV_qc, V_c = self.dV_qc[:, sl], self.V_c[sl]
            Jp_qc = 1 + jacobian_minus_one(H)               # from the stress-free state
            P = self.material.first_piola(H, self.mu_ref)
            sig = np.einsum("iKqc,jKqc->ijqc", P, identity_plus(H)) / Jp_qc
            sig_cij[sl] = np.einsum("ijqc,qc->cij", sig, dV_qc) / V_c[:, None, None]
            J_c[sl] = self._J_p * (Jp_qc * dV_qc).sum(axis=0) / V_c
            W_c[sl] = self._J_p * (self.material.energy(H, self.mu_ref) * dV_qc).sum(axis=0) / V_c
        return {"J": J_c, "cauchy_stress": sig_cij, "strain_energy": W_c}


class BondedAssembler:
    """The gel's :class:`Assembler` on the gel cells plus a :class:`SolidAssembler` on the cell
    set ``fiber_body``, summed: the assembler Newton drives for an elastic fiber.

    ``volume`` and ``V_c`` are the gel's (``V_c`` over the whole mesh, 0 in fiber cells), and
    ``material`` is the gel's, so the polymer fraction and the force scale mean what they mean
    for a rigid fiber.
    """

    def __init__(self, mesh: Mesh, gel_material, solid, formulation: str = "full",
                 chunk: int | None = None):
        body = np.asarray(mesh.cell_sets.get("fiber_body", []), dtype=np.int64)
        if body.size == 0:
            raise ValueError("an elastic fiber needs a mesh with the fiber's cells (cell set "
                             "'fiber_body'); build it with the geometry's fiber = {kind = ...}")
        self.mesh, self.body = mesh, body
        self.gel_cells = np.setdiff1d(np.arange(mesh.n_cells), body)
        self.gel = Assembler(cells_of(mesh, self.gel_cells), gel_material, formulation, chunk=chunk)
        self.fiber = SolidAssembler(cells_of(mesh, body), solid, gel_material.shear_modulus, chunk=chunk)
        self.material, self.formulation, self.element = gel_material, formulation, self.gel.element
        self.n_dof = self.gel.n_dof
        self.volume = self.gel.volume
        self.V_c = np.zeros(mesh.n_cells)
        self.V_c[self.gel_cells] = self.gel.V_c
        self.nnz = self.gel.nnz + self.fiber.nnz
        self.setup_time = self.gel.setup_time + self.fiber.setup_time

    def __repr__(self):
        return (f"BondedAssembler(gel: {len(self.gel_cells)} cells, {self.formulation}; "
                f"fiber: {self.fiber.material!r}, {len(self.body)} cells)")

    @property
    def timings(self) -> dict:
        return {k: self.gel.timings[k] + self.fiber.timings[k] for k in self.gel.timings}

    def residual(self, u, s, tangent: bool = True):
        """Internal force (and tangent) of gel plus fiber."""
        if not tangent:
            return self.gel.residual(u, s, tangent=False) + self.fiber.residual(u, s, tangent=False)
        f_g, K_g = self.gel.residual(u, s)
        f_f, K_f = self.fiber.residual(u, s)
        return f_g + f_f, (K_g + K_f).tocsr()

    def min_volume_ratio(self, u):
        return self.gel.min_volume_ratio(u)

    def admissible(self, u, margin: float = 0.0) -> bool:
        return self.gel.admissible(u, margin) and self.fiber.admissible(u, margin)

    def force_scale(self):
        """The gel's force scale: Newton's tolerance stays relative to the gel's forces."""
        return self.gel.force_scale()

    def max_step(self, u, du, fraction: float = 0.95, margin: float = 0.0, cap: float = 1.0) -> float:
        """The smaller of the gel's and the fiber's fraction-to-boundary step (``Assembler.max_step``
        of the gel's assembler; :meth:`SolidAssembler.max_step`)."""
        return min(self.gel.max_step(u, du, fraction, margin, cap),
                   self.fiber.max_step(u, du, fraction, margin, cap))

    def energy(self, u, s, margin: float | None = None) -> float:
        """Total energy: the gel's (``Assembler.energy``) plus the fiber's strain energy; with
        ``margin``, inf where u is not :meth:`admissible`."""
        E_gel = float(self.gel.energy(u, s, margin))
        return E_gel if not np.isfinite(E_gel) else E_gel + self.fiber.energy(u, s, margin)

    def cell_fields(self, u, s):
        """Cell averages over the whole mesh: the gel's J, polymer_fraction (0 in the fiber) and
        cauchy_stress with the fiber's J and stress in its cells; fiber_strain_energy (the
        fiber's W per reference volume, 0 in the gel)."""
        g, f = self.gel.cell_fields(u, s), self.fiber.cell_fields(u, s)
        n = self.mesh.n_cells
        out = {"J": np.empty(n), "polymer_fraction": np.zeros(n), "cauchy_stress": np.empty((n, 3, 3)),
               "fiber_strain_energy": np.zeros(n)}
        for key in ("J", "cauchy_stress"):
            out[key][self.gel_cells], out[key][self.body] = g[key], f[key]
        out["polymer_fraction"][self.gel_cells] = g["polymer_fraction"]
        out["fiber_strain_energy"][self.body] = f["strain_energy"]
        return out
