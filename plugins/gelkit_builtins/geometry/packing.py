"""Geometry plugin ``packed-cell``: through fibers on a square or hexagonal (triangular) lattice.

Rigid fibers of diameter d run through the cell along z (L = l, the paper's Fig. 5 fiber) and sit
on a lattice of nearest-neighbour spacing D:

* ``square``: fibers at (i D, j D); periodic cell D x D, one fiber; fiber fraction
  phi_fib = pi d^2 / (4 D^2).
* ``hexagonal``: fibers at (i D + j D/2, j sqrt(3) D/2); the periodic rectangle D x sqrt(3) D
  holds two fibers; fiber fraction phi_fib = pi d^2 / (2 sqrt(3) D^2) (close packing at D = d:
  0.9069).

The mirror planes x = 0, D/2 and y = 0, sqrt(3) D/2 (hexagonal; y = D/2 square) of either lattice
cut the periodic cell into four *quarters* [0, a] x [0, b] (a = D/2, b = sqrt(3) D/2 or D/2), with
z in [0, L/2] (mirror plane z = 0) -- the smallest cell. The quarter of the square lattice holds a
quarter fiber at (0, 0); the hexagonal quarter a second one at (a, b), which is not a periodic
image of the first: it is a rigid body on the faces x = a and y = b and translates with them
(point set ``fiber_free``, see :mod:`gelkit_builtins.fe.constraints`).

Mesh of the quarter (hexagonal): the cut y = b/2 splits it into two rectangles a x b/2, the
second the point reflection of the first through (a/2, b/2). Each rectangle ``[0, a] x [0, c]``
with a quarter fiber at its corner (0, 0) is two blocks of straight rays from the fiber to the
rectangle's far edges: angles 0 .. atan(c/a) to the edge x = a, atan(c/a) .. 90 degrees to the
edge y = c. Angles and edge points are uniform in the block parameter, rays graded geometrically
towards the fiber (conformal spacing at level 0: first element ~ r dtheta). The edge y = c has
uniform nodes, symmetric under x -> a - x, so the reflected rectangle conforms along the cut.
The square quarter is one such rectangle with c = a. Every node (hex27 mid-nodes included) of a
fiber face lies on the exact cylinder: the blocks are maps of their parametric grids.

``part = "whole"`` mirrors the quarter into the periodic cell [-a, a] x [-b, b] x [-L/2, L/2]
(exact reflections), with periodic node pairs.

Point sets as fiber-cell's (``fiber``, ``sym_x``, ``face_x``, ...; whole cell ``face_x-``, ...)
plus ``fiber_free`` (hexagonal). ``info`` carries ``packing``, ``fiber_fraction`` and
``cell_area`` (the periodic cell's cross-section); its ``part`` is ``eighth`` for the quarter (the
constraints' name for a cell between mirror planes) or ``whole``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from gelkit.mesh import Mesh
from gelkit.schema import StrictModel

from . import blocks as bk
from .fiber_cell import Params as FiberParams
from .fiber_cell import check_level_or_refine, face_sets, mirror_whole
from .quality import quality

SQRT3 = math.sqrt(3.0)
#: smallest D/d of the hexagonal quarter's mesh: the fiber must stay clear of the cut y = b/2
#: (r < sqrt(3) D / 4 means D/d > 1.155); below 1.2 its rays there are shorter than 4 % of b/2
MIN_D_OVER_D_HEX = 1.2


def fiber_fraction(packing: str, D: float, d: float) -> float:
    """Fiber volume fraction of through fibers: pi d^2/4 over the area per fiber (D^2 square,
    sqrt(3) D^2 / 2 hexagonal)."""
    area = D * D if packing == "square" else SQRT3 * D * D / 2
    return math.pi * d * d / 4 / area


def spacing_for_fraction(packing: str, phi_fib: float, d: float) -> float:
    """The spacing D at which through fibers of diameter d fill the fraction ``phi_fib``."""
    area = math.pi * d * d / 4 / phi_fib
    return math.sqrt(area) if packing == "square" else math.sqrt(2 * area / SQRT3)


class Params(StrictModel):
    """Packed through-fiber cell: lattice, fiber spacing (or fraction) and mesh density."""

    packing: Literal["square", "hexagonal"] = "hexagonal"
    """fiber lattice: square (spacing D along x and y) or hexagonal (triangular, spacing D)"""
    d: float = Field(10.0, gt=0, le=1e6)
    """fiber diameter d (nm)"""
    D: float | None = Field(None, gt=0, le=1e9)
    """nearest-neighbour fiber spacing D (nm)"""
    D_over_d: float | None = Field(None, gt=0, le=1e4)
    """reduced spacing D/d (instead of D)"""
    fiber_fraction: float | None = Field(None, gt=0, lt=1)
    """fiber volume fraction (instead of D)"""
    L: float = Field(30.0, gt=0, le=1e9)
    """cell length along the fiber (nm); the through-fiber cell is invariant along z"""
    part: Literal["auto", "quarter", "whole"] = "auto"
    """the quarter between the four mirror planes (x 0 <= z <= L/2), or the whole periodic
    cell; auto = quarter"""
    element: Literal["hex8", "hex27"] = "hex27"
    """trilinear (8-node) or triquadratic (27-node) hexahedra, VTK node order"""
    level: int = Field(0, ge=0, le=6)
    """refinement level; each level halves every element in x and y"""
    refine: int | None = Field(None, ge=1, le=64)
    """split every level-0 element this many ways in x and y instead of ``level`` (level k is
    refine = 2**k; h = h0 / refine)"""
    n_arc: int = Field(2, ge=1, le=100_000)
    """elements along the fiber section of each ray block at refine 1"""
    n_layers: int = Field(1, ge=1, le=100_000)
    """element layers along z (at every refinement)"""

    @model_validator(mode="after")
    def _check_geometry(self):
        self.spacing()
        check_level_or_refine(self)
        return self

    factor = FiberParams.factor     # m = refine, else 2**level, as fiber-cell

    def spacing(self) -> float:
        """D in nm, from exactly one of D, D_over_d, fiber_fraction; checked against the lattice."""
        given = [k for k in ("D", "D_over_d", "fiber_fraction") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of D (nm), D_over_d or fiber_fraction (got "
                             f"{', '.join(given) if given else 'none'})")
        if self.D is not None:
            D = float(self.D)
        elif self.D_over_d is not None:
            D = float(self.D_over_d) * self.d
        else:
            D = spacing_for_fraction(self.packing, self.fiber_fraction, self.d)
        low = MIN_D_OVER_D_HEX if self.packing == "hexagonal" else 1.0
        if not D > low * self.d:
            top = fiber_fraction(self.packing, low * self.d, self.d)
            raise ValueError(f"the {self.packing} packing needs D/d > {low:g} (D_over_d > {low:g}, "
                             f"D > {low * self.d:g} nm or fiber_fraction < {top:.4g}); got D/d = "
                             f"{D / self.d:.6g} (fiber_fraction {fiber_fraction(self.packing, D, self.d):.6g})")
        return D


class PackedCell:
    """Geometry plugin ``packed-cell``: body-fitted hex mesh of a square or hexagonal array of
    through fibers (module docstring)."""

    Params = Params

    def __init__(self, params: Params):
        self.params = params

    def __repr__(self) -> str:
        p = self.params
        return (f"PackedCell({p.packing}, D = {p.spacing():.6g} nm, d = {p.d:g} nm, part = "
                f"{self.part}, {p.element}, refine {p.factor()})")

    @property
    def part(self) -> str:
        return "whole" if self.params.part == "whole" else "quarter"

    def _sides(self) -> tuple[float, float]:
        """Half-widths (a, b) of the cell: the quarter is [0, a] x [0, b]."""
        D = self.params.spacing()
        return D / 2, (SQRT3 * D / 2 if self.params.packing == "hexagonal" else D / 2)

    def estimate(self) -> dict:
        """Cells and nodes of the mesh from its layout alone, nothing built (the size check
        before a run). Nodes are counted block by block, shared faces twice: an upper bound."""
        p = self.params
        a, b = self._sides()
        n_gap, _q = radial_layout(p, a, b / 2 if p.packing == "hexagonal" else b)
        o, n_arc = bk.ORDER[p.element], p.n_arc * p.factor()
        blocks = 4 if p.packing == "hexagonal" else 2
        copies = 8 if p.part == "whole" else 1
        return {"cells": copies * blocks * n_arc * p.n_layers * n_gap,
                "points": copies * blocks * (o * n_arc + 1) * (o * p.n_layers + 1) * (o * n_gap + 1),
                "nodes_per_cell": (o + 1) ** 3,
                "hint": "lower geometry.level or geometry.refine (or n_arc, n_layers)"}

    def build(self) -> Mesh:
        p = self.params
        D = p.spacing()
        a, b = self._sides()
        mesh = build_quarter(p, a, b)
        if p.part == "whole":
            mesh = mirror_whole(mesh)
            if p.packing == "hexagonal":
                x, y = np.abs(mesh.points[:, 0]), np.abs(mesh.points[:, 1])
                on = np.abs(np.hypot(x - a, y - b) - p.d / 2) <= 1e-9 * D
                mesh.point_sets["fiber_free"] = np.flatnonzero(on)
                mesh.cell_sets.update(face_sets(mesh.cells, {"fiber_free": np.flatnonzero(on)},
                                                mesh.n_points))
        q = quality(mesh.points, mesh.cells)
        area = 4 * a * b
        n_fibers = 2 if p.packing == "hexagonal" else 1
        gel_exact = (area - n_fibers * math.pi * p.d ** 2 / 4) * p.L / (1 if p.part == "whole" else 8)
        mesh.info.update(
            D=D, L=p.L, d=p.d, l=p.L, part="whole" if p.part == "whole" else "eighth",
            cell="quarter" if p.part != "whole" else "whole", fiber="through",
            packing=p.packing, fiber_fraction=fiber_fraction(p.packing, D, p.d), cell_area=area,
            element=p.element, level=p.level, refine=p.factor(),
            min_scaled_jacobian=q["min_scaled_jacobian"], min_jacobian=q["min_jacobian"],
            max_aspect_ratio=q["max_aspect_ratio"], gel_volume=q["volume"],
            gel_volume_exact=gel_exact, params=p.model_dump())
        if q["min_jacobian"] <= 0:
            raise RuntimeError(f"packed-cell mesh has an inverted element (min det J = "
                               f"{q['min_jacobian']:.3g}); parameters {p.model_dump()}")
        return mesh


def ray_blocks(a: float, c: float, r: float, n_arc: int, n_gap: int, q_gap: float,
               z: np.ndarray, order: int) -> list[np.ndarray]:
    """The two ray blocks of the rectangle [0, a] x [0, c] around a quarter fiber of radius r at
    (0, 0): arrays (arc, z, radial, 3), radial index 0 on the fiber."""
    u = bk.with_midpoints(np.linspace(0.0, 1.0, n_arc + 1), order)
    rho = bk.with_midpoints(bk.geometric_nodes(1.0, n_gap, q_gap), order)
    theta_c = math.atan2(c, a)
    out = []
    for theta, edge in ((u * theta_c, np.stack([np.full_like(u, a), c * u], -1)),
                        (theta_c + u * (np.pi / 2 - theta_c),
                         np.stack([a * (1 - u), np.full_like(u, c)], -1))):
        arc = r * np.stack([np.cos(theta), np.sin(theta)], -1)                    # (arc, 2)
        xy = arc[:, None, :] + rho[None, :, None] * (edge - arc)[:, None, :]      # (arc, rad, 2)
        xyz = np.empty((len(u), len(z), len(rho), 3))
        xyz[..., :2] = xy[:, None]
        xyz[..., 2] = z[None, :, None]
        out.append(xyz)
    return out


def radial_layout(p: Params, a: float, c: float) -> tuple[int, float]:
    """Radial elements and their geometric ratio from the fiber of radius d/2 to the far edges
    of the rectangle [0, a] x [0, c]: conformal at refine 1 (first element ~ r dtheta, the mean
    ray reaching the mean distance of the far edges), then subdivided by the refine factor."""
    r = p.d / 2
    dtheta = math.pi / 4 / p.n_arc
    reach = 0.5 * (math.hypot(a, c) + min(a, c))
    n_gap0 = max(1, round(math.log(reach / r) / math.log1p(dtheta)))
    return bk.subdivide(n_gap0, (reach / r) ** (1 / n_gap0), p.factor())


def build_quarter(p: Params, a: float, b: float) -> Mesh:
    """The quarter [0, a] x [0, b] x [0, L/2] (module docstring), with fiber-cell's point sets."""
    order = bk.ORDER[p.element]
    r, m = p.d / 2, p.factor()
    hexagonal = p.packing == "hexagonal"
    c = b / 2 if hexagonal else b
    n_gap, q_gap = radial_layout(p, a, c)
    z = bk.with_midpoints(np.linspace(0.0, p.L / 2, p.n_layers + 1), order)
    blocks = ray_blocks(a, c, r, p.n_arc * m, n_gap, q_gap, z, order)
    bs = bk.BlockSet(order)
    first = np.zeros(blocks[0].shape[:3], dtype=bool)
    first[:, :, 0] = True
    for blk in blocks:
        bs.add(blk, flags={"fiber": first})
    if hexagonal:
        for blk in blocks:          # point reflection through (a/2, c): x -> a - x, y -> 2c - y
            image = blk.copy()
            image[..., 0], image[..., 1] = a - blk[..., 0], 2 * c - blk[..., 1]
            bs.add(image, flags={"fiber_free": first})
    tol = 1e-9 * max(a, b, p.L)
    points, cells, flags = bs.merge(tol)
    point_sets = {**flags, **bk.plane_sets(points, (a, b, p.L / 2), tol)}
    cells = bk.orient_positive(points, cells)
    return Mesh(points, cells, point_sets, face_sets(cells, point_sets, len(points)))
