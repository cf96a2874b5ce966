"""Hexahedral finite-element solver for the fiber-reinforced hydrogel unit cell (paper section 4).

Layers import only downward:
``elements`` (shape functions, quadrature: the hex basis of :mod:`gelkit_builtins.lagrange`,
shared with the geometry) -> ``material`` (Eq. 22: energy, stress, tangent)
-> ``assembly`` (vectorised residual and tangent) -> ``constraints`` (u = T q + g: symmetry
planes, plane faces, periodicity) -> ``linsolve`` (the :class:`LinearSolver` interface; its
solvers ``direct`` (SuperLU) and ``amg`` (AMG-CG with a GMRES fallback, aggregation from
``geometric_aggregation``, ``p_multigrid`` for hex27)) -> ``newton``
(adaptive stepping, line search, hooks) -> ``solver`` (:class:`HexFESolver`, the plugin).
``fiber_material`` (solid materials of an elastic fiber, plugin group ``gelkit.materials``) ->
``bonded`` (their assembler on the fiber's cells, summed with the gel's). ``output`` writes
CSV / VTU / PVD files through the core's output layer; ``box`` builds the structured no-fiber
boxes used in tests and benchmarks.
"""
