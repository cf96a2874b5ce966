"""Geometry plugin ``packed-cell``: fibers on a square or hexagonal (triangular) lattice.

Rigid fibers of diameter d run along z and sit on a lattice of nearest-neighbour spacing D. With
``l`` unset they run through the cell (L = l, the paper's Fig. 5 fiber; described below). With
l < L they are capped (cylinder l - d and two hemispherical caps, the paper's Figs. 6-7 fiber)
and their ends may be staggered: the fibers of neighbouring columns (square: x = D, 3 D, ...;
hexagonal: alternate rows) shifted along z by ``stagger`` s L. The cells used (recorded in
``info["symmetry"]``, and in run.json as ``cell_symmetry``):

* s = 0 or 1/2: every mirror plane survives (z = 0 and z = L/2 too), so the cell between mirror
  planes: square aligned [0, D/2]^2 x [0, L/2] (fiber-cell's eighth); square staggered
  [0, D] x [0, D/2] x [0, L/2] (x = D/2 is no mirror plane when the columns differ), the second
  half fiber at x = D centred at z = L/2; hexagonal [0, D/2] x [0, sqrt(3) D/2] x [0, L/2], the
  second quarter fiber at the corner (D/2, sqrt(3) D/2), centred at z = 0 or L/2. The second
  fiber rides the faces it touches (``fiber_free``).
* any other s: the mirror planes across the fibers survive, those along z do not; the cell is
  periodic along z, [0, D] x [0, D/2] x [0, L] (square) or [0, D/2] x [0, sqrt(3) D/2] x [0, L]
  (hexagonal), with a free H_zz and a free translation of the second fiber along z
  (``part = "z-periodic"``; the window along z is chosen so that no fiber crosses z = 0, L).
  Where the two fibers' ends come too close along z for one window (s above
  1 - (l + 0.375 d) / L at n_arc = 2: 0.32 at L/l = 1.5, l/d = 20), each fiber's column takes its
  own window of length L, starting in its own gel gap (``info["stepped"]``): the cell is then one
  period long over every (x, y) but its periodic faces are stepped. Only L - l below
  0.1 d + 0.55 d / n_arc (a fiber's end within 1.1 radii of its own image) is refused.
* ``part = "whole"``: the reduced cell mirrored into the periodic one, with no mirror plane
  (periodic along x, y and z, a free displacement gradient and a free rigid translation of the
  second fiber): at s = 0 or 1/2 the mirror cell mirrored across its six planes, at other s the
  z-periodic cell across its four.

The meshes of capped fibers are :mod:`gelkit_builtins.geometry.capped_packing`'s columns. Through
fibers:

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
from .capped_packing import Column, build_cell
from .fiber_cell import Params as FiberParams
from .fiber_cell import check_level_or_refine, face_sets, mirror_whole
from .quality import quality

SQRT3 = math.sqrt(3.0)
#: smallest D/d of the hexagonal quarter's mesh: the fiber must stay clear of the cut y = b/2
#: (r < sqrt(3) D / 4 means D/d > 1.155); below 1.2 its rays there are shorter than 4 % of b/2
MIN_D_OVER_D_HEX = 1.2


def fiber_section(d: float, l: float | None = None, L: float | None = None) -> float:
    """Fiber volume per cell length: pi d^2 / 4 for a through fiber (l None or l = L), else the
    capped fiber's pi d^2 / 4 (l - d) + pi d^3 / 6 over L."""
    if l is None or L is None or math.isclose(l, L, rel_tol=1e-12):
        return math.pi * d * d / 4
    return (math.pi * d * d / 4 * (l - d) + math.pi * d ** 3 / 6) / L


def fiber_fraction(packing: str, D: float, d: float, l: float | None = None,
                   L: float | None = None) -> float:
    """Fiber volume fraction: the fiber's volume per cell length (:func:`fiber_section`) over
    the area per fiber (D^2 square, sqrt(3) D^2 / 2 hexagonal)."""
    area = D * D if packing == "square" else SQRT3 * D * D / 2
    return fiber_section(d, l, L) / area


def spacing_for_fraction(packing: str, phi_fib: float, d: float, l: float | None = None,
                         L: float | None = None) -> float:
    """The spacing D at which fibers of diameter d (length l in cells of length L) fill the
    fraction ``phi_fib``."""
    area = fiber_section(d, l, L) / phi_fib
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
    L: float | None = Field(None, gt=0, le=1e9)
    """cell length along the fiber (nm), the fibers' period; default 30 nm for through fibers
    (their cell is invariant along z)"""
    l: float | None = Field(None, gt=0, le=1e9)
    """fiber length tip to tip (nm, hemispherical caps) when l < L; default: through fibers
    (l = L)"""
    L_over_l: float | None = Field(None, ge=1, le=1e4)
    """L / l (instead of L, with l); 1 gives through fibers"""
    stagger: float | bool = False
    """capped fibers: shift of the fibers of neighbouring columns (square: x = D, 2 D, ...;
    hexagonal: alternate rows) along their axis, as a fraction of L in [0, 1] (s and 1 - s are
    the same packing); true means 1/2"""
    part: Literal["auto", "quarter", "z-periodic", "whole"] = "auto"
    """the smallest cell between mirror planes (the quarter; a staggered square array needs
    x in [0, D]; only stagger 0 or 1/2), the cell periodic along z with mirror planes across
    (any stagger; needs L - l >= 0.1 d + 0.55 d / n_arc), or the whole periodic cell (any
    stagger: one of the two mirrored, no mirror plane); auto = the quarter for stagger 0 and
    1/2, else z-periodic"""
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
        self.lengths()
        self.spacing()
        self.offset()
        check_level_or_refine(self)
        if self.z_periodic_based():
            _zperiodic_layout(self)         # L long enough for its z line (a clear refusal)
        return self

    def lengths(self) -> tuple[float, float]:
        """(L, l) in nm; l = L for through fibers."""
        if self.l is None:
            if self.L_over_l is not None and self.L_over_l != 1:
                raise ValueError(f"L_over_l = {self.L_over_l:g} needs the fiber length l (nm)")
            L = 30.0 if self.L is None else float(self.L)
            return L, L
        l = float(self.l)
        if (self.L is None) == (self.L_over_l is None):
            raise ValueError("with l give exactly one of L (nm) or L_over_l (got "
                             f"{'both' if self.L is not None else 'neither'})")
        L = float(self.L) if self.L is not None else float(self.L_over_l) * l
        if l < self.d * (1 - 1e-12):
            raise ValueError(f"l must be at least d (got l = {l:g}, d = {self.d:g})")
        if L < l * (1 - 1e-12):
            raise ValueError(f"L must be at least l (got L = {L:g}, l = {l:g}); L = l gives "
                             "through fibers")
        return L, max(l, self.d)

    @property
    def capped(self) -> bool:
        L, l = self.lengths()
        return not math.isclose(L, l, rel_tol=1e-9)

    def offset(self) -> float:
        """The stagger s as a fraction of L (0 or 1/2; s and 1 - s are the same packing)."""
        s = 0.5 if self.stagger is True else float(self.stagger)
        if not 0 <= s <= 1:
            raise ValueError(f"stagger must lie in [0, 1] (a fraction of L) or be true (1/2); got {s:g}")
        s = min(s, 1 - s)
        if s not in (0.0, 0.5) and self.part == "quarter":
            raise ValueError(f"stagger = {s:g} keeps no mirror plane across the fibers: part = "
                             f"{self.part!r} needs stagger 0 or 1/2; use part = \"z-periodic\" (or auto), "
                             f"or \"whole\"")
        return s

    def cell_kind(self) -> str:
        """quarter, z-periodic or whole (``part`` resolved against the stagger)."""
        if self.part == "auto":
            return "quarter" if self.offset() in (0.0, 0.5) or not self.capped else "z-periodic"
        return self.part

    def z_periodic_based(self) -> bool:
        """Capped fibers on the z-periodic cell: ``z-periodic``, or ``whole`` at a stagger other
        than 0 and 1/2 (the z-periodic cell mirrored across its four mirror planes)."""
        kind = self.cell_kind()
        return self.capped and (kind == "z-periodic" or (kind == "whole" and self.offset() not in (0.0, 0.5)))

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
            D = spacing_for_fraction(self.packing, self.fiber_fraction, self.d, *self.lengths()[::-1])
        low = MIN_D_OVER_D_HEX if self.packing == "hexagonal" else 1.0
        if not D > low * self.d:
            top = fiber_fraction(self.packing, low * self.d, self.d, *self.lengths()[::-1])
            raise ValueError(f"the {self.packing} packing needs D/d > {low:g} (D_over_d > {low:g}, "
                             f"D > {low * self.d:g} nm or fiber_fraction < {top:.4g}); got D/d = "
                             f"{D / self.d:.6g} (fiber_fraction "
                             f"{fiber_fraction(self.packing, D, self.d, *self.lengths()[::-1]):.6g})")
        return D


class PackedCell:
    """Geometry plugin ``packed-cell``: body-fitted hex mesh of a square or hexagonal array of
    through fibers (module docstring)."""

    Params = Params

    def __init__(self, params: Params):
        self.params = params

    def __repr__(self) -> str:
        p = self.params
        L, l = p.lengths()
        fiber = (f", l = {l:g} nm, L = {L:g} nm" + (f", stagger {p.offset():g}" if p.offset() else "")
                 if p.capped else "")
        return (f"PackedCell({p.packing}, D = {p.spacing():.6g} nm, d = {p.d:g} nm{fiber}, part = "
                f"{self.part}, {p.element}, refine {p.factor()})")

    @property
    def part(self) -> str:
        return self.params.cell_kind() if self.params.capped else (
            "whole" if self.params.part == "whole" else "quarter")

    def _sides(self) -> tuple[float, float]:
        """Half-widths (a, b) of the cell: the quarter is [0, a] x [0, b]."""
        D = self.params.spacing()
        return D / 2, (SQRT3 * D / 2 if self.params.packing == "hexagonal" else D / 2)

    def estimate(self) -> dict:
        """Cells and nodes of the mesh from its layout alone, nothing built (the size check
        before a run). Nodes are counted block by block, shared faces twice: an upper bound."""
        p = self.params
        if p.capped:
            return capped_estimate(p)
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
        if self.params.capped:
            return build_capped(self.params)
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
        area = 4 * a * b
        n_fibers = 2 if p.packing == "hexagonal" else 1
        L = p.lengths()[0]
        gel_exact = (area - n_fibers * math.pi * p.d ** 2 / 4) * L / (1 if p.part == "whole" else 8)
        mesh.info.update(
            D=D, L=L, d=p.d, l=L, stagger=0.0, part="whole" if p.part == "whole" else "eighth",
            cell="quarter" if p.part != "whole" else "whole", fiber="through",
            packing=p.packing, fiber_fraction=fiber_fraction(p.packing, D, p.d), cell_area=area,
            element=p.element, level=p.level, refine=p.factor(),
            gel_volume_exact=gel_exact)
        return _checked(mesh, p)



def _checked(mesh: Mesh, p: Params) -> Mesh:
    """Record ``mesh``'s element quality and gel volume in ``mesh.info`` (beside what the builder
    put there: ``gel_volume_exact``) and refuse an inverted element."""
    q = quality(mesh.points, mesh.cells)
    mesh.info.update(min_scaled_jacobian=q["min_scaled_jacobian"], min_jacobian=q["min_jacobian"],
                     max_aspect_ratio=q["max_aspect_ratio"], gel_volume=q["volume"],
                     params=p.model_dump())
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
    L = p.lengths()[0]
    z = bk.with_midpoints(np.linspace(0.0, L / 2, p.n_layers + 1), order)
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
    tol = 1e-9 * max(a, b, L)
    points, cells, flags = bs.merge(tol)
    point_sets = {**flags, **bk.plane_sets(points, (a, b, L / 2), tol)}
    cells = bk.orient_positive(points, cells)
    return Mesh(points, cells, point_sets, face_sets(cells, point_sets, len(points)))


# ---------------------------------------------------------------- capped fibers

def _column(p: Params) -> tuple[Column, list, tuple, dict]:
    """The column of the first fiber, the maps of the others' images, the reduced cell's box and
    its symmetry (cell, mirror planes, periodic directions) for capped fibers."""
    D = p.spacing()
    L, l = p.lengths()
    s = p.offset()
    a, H = D / 2, L / 2
    order, m = bk.ORDER[p.element], p.factor()
    flip = np.array([-1.0, 1.0, -1.0])
    if p.packing == "square":
        col = Column(a, a, H, p.d, l, p.n_arc, m, order, mirror_z=bool(s))
        if not s:
            images, box, cell = [], (a, a, H), "[0, D/2] x [0, D/2] x [0, L/2]"
            planes = ["x = 0", "x = D/2", "y = 0", "y = D/2", "z = 0", "z = L/2"]
        else:   # second fiber at x = D, shifted by L/2: (x, y, z) -> (D - x, y, L/2 - z)
            images = [lambda q: q * flip + [D, 0.0, H]]
            box, cell = (D, a, H), "[0, D] x [0, D/2] x [0, L/2]"
            planes = ["x = 0", "x = D", "y = 0", "y = D/2", "z = 0", "z = L/2"]
    else:
        b = SQRT3 * D / 2
        c = b / 2
        col = Column(a, c, H, p.d, l, p.n_arc, m, order, mirror_z=bool(s))
        sign = np.array([-1.0, -1.0, -1.0 if s else 1.0])
        images = [lambda q: q * sign + [a, 2 * c, H if s else 0.0]]
        box, cell = (a, b, H), "[0, D/2] x [0, sqrt(3) D/2] x [0, L/2]"
        planes = ["x = 0", "x = D/2", "y = 0", "y = sqrt(3) D/2", "z = 0", "z = L/2"]
    sym = {"cell": cell, "mirror_planes": planes, "periodic": []}
    return col, images, box, sym


def symmetry_text(sym: dict) -> str:
    """One line for run.json and the sweep table: the cell, its mirror planes, periodic axes."""
    return (f"cell {sym['cell']}; mirror planes: {', '.join(sym['mirror_planes']) or 'none'}; "
            f"periodic: {', '.join(sym['periodic']) or 'none'}")


def capped_estimate(p: Params) -> dict:
    """Cells (exactly) and nodes (block by block, an upper bound) of the capped cell from the
    node lines of its columns, nothing built: the mirror cells' column and its images, the
    z-periodic cell's four half columns (two fibers, each split at its centre)."""
    o = bk.ORDER[p.element]
    if p.z_periodic_based():
        cols = [col for col, _sign in _zperiodic_halves(p)]
    else:
        col, images, _box, _sym = _column(p)
        cols = [col] * (1 + len(images))
    counts = [col.counts() for col in cols]
    copies = (4 if p.z_periodic_based() else 8) if p.cell_kind() == "whole" else 1
    return {"cells": copies * sum(c for c, _ in counts), "points": copies * sum(n for _, n in counts),
            "nodes_per_cell": (o + 1) ** 3,
            "hint": "lower geometry.level or geometry.refine (or n_arc)"}


def build_capped(p: Params) -> Mesh:
    """Capped fibers: the reduced cell between mirror planes (module docstring of
    :mod:`gelkit_builtins.geometry.capped_packing`), the z-periodic cell, or the whole periodic
    cell the reduced one mirrors into (at a stagger other than 0 and 1/2 the z-periodic one)."""
    if p.z_periodic_based():
        mesh = build_zperiodic(p)
        return _checked(_mirror_xy(mesh), p) if p.cell_kind() == "whole" else mesh
    D = p.spacing()
    L, l = p.lengths()
    col, images, box, sym = _column(p)
    mesh = build_cell(col, images, box)
    n_octants = 1 + len(images)
    if p.part == "whole":
        mesh = _mirror_two_fibers(mesh, p.d / 2, D)
        sym = {"cell": " x ".join(f"[-{hi}, {hi}]" for hi in _box_names(p, len(images))),
               "mirror_planes": [], "periodic": ["x", "y", "z"]}
    parts = 1 if p.part == "whole" else 8
    v_fiber = math.pi * p.d ** 2 / 4 * (l - p.d) + math.pi * p.d ** 3 / 6
    gel_exact = 8 * (box[0] * box[1] * box[2] - n_octants * v_fiber / 8) / parts
    mesh.info.update(
        D=D, L=L, d=p.d, l=l, part="whole" if p.part == "whole" else "eighth",
        cell="whole" if p.part == "whole" else "quarter", fiber="capped",
        packing=p.packing, stagger=p.offset(),
        fiber_fraction=fiber_fraction(p.packing, D, p.d, l, L),
        cell_area=4 * box[0] * box[1],
        symmetry=sym, symmetry_text=symmetry_text(sym),
        element=p.element, level=p.level, refine=p.factor(),
        counts={"w": col.w, "h": col.h, "n_gap": col.n_gap,
                **{f"n_{k}": len(v) - 1 for k, v in col.lines.items()},
                "min_break_gap": col.min_break_gap},
        gel_volume_exact=gel_exact)
    return _checked(mesh, p)


def _box_names(p: Params, n_images: int) -> list[str]:
    if p.packing == "square":
        return ["D" if n_images else "D/2", "D/2", "L/2"]
    return ["D/2", "sqrt(3) D/2", "L/2"]


def _mirror_two_fibers(mesh: Mesh, r: float, D: float) -> Mesh:
    """Mirror the reduced cell into the whole periodic one; the first fiber (on the z axis) keeps
    ``fiber``, the pieces of the others are ``fiber_free``."""
    sets = dict(mesh.point_sets)
    sets["fiber"] = np.union1d(sets["fiber"], sets.pop("fiber_free", np.zeros(0, dtype=np.int64)))
    whole = mirror_whole(Mesh(mesh.points, mesh.cells, sets, {}, info=dict(mesh.info)))
    fib = whole.point_sets["fiber"]
    first = np.hypot(whole.points[fib, 0], whole.points[fib, 1]) <= r * (1 + 1e-9) + 1e-9 * D
    whole.point_sets["fiber"] = fib[first]
    if not first.all():
        whole.point_sets["fiber_free"] = fib[~first]
    whole.cell_sets.update(face_sets(whole.cells, {k: whole.point_sets[k] for k in
                                                   ("fiber", "fiber_free") if k in whole.point_sets},
                                     whole.n_points))
    return whole


def _zperiodic_layout(p: Params):
    """The z-periodic cell's in-plane column (its lines), cap-zone height h, whether its windows
    along z are stepped, and the level-0 z line of each fiber's window with the window's start
    (:func:`capped_packing.periodic_z_lines`)."""
    from .capped_packing import periodic_z_lines

    D = p.spacing()
    L, l = p.lengths()
    s = p.offset()
    a = D / 2
    c = SQRT3 * D / 4 if p.packing == "hexagonal" else a
    r, z_c = p.d / 2, (l - p.d) / 2
    probe = Column(a, c, L / 2, p.d, l, p.n_arc, 1, bk.ORDER[p.element], mirror_z=False)
    grow = 1 + 0.5 / p.n_arc        # an inner box and a gel gap of half a cap element beside it
    # one window for both fibers (the box) while their inner boxes, reaching 1.1 r above the
    # cylinders (or the box's width, if less), leave a gel gap of one cap element before the next
    # image; else stepped windows, each column's inner box clear of its own next image
    need = min(probe.w, 1.1 * r)
    h = min(probe.w, ((L - s * L) / 2 - z_c) / grow)
    stepped = h < need
    if stepped:
        h = min(probe.w, (L / 2 - z_c) / grow)
        if h < need:
            raise ValueError(
                f"L must exceed l by at least {max(2 * need * grow - p.d, 0):.4g} nm for the "
                f"z-periodic cell (got L = {L:g} nm, l = {l:g} nm, d = {p.d:g} nm, n_arc = {p.n_arc}): "
                f"a fiber's end would come within 1.1 fiber radii of its own next image, leaving no "
                f"room for the inner box above its cap; use a longer L (or L_over_l), a larger n_arc, "
                f"or stagger 0 or 1/2 on the mirror cell (part = \"auto\")")
    lines = periodic_z_lines(L, s, z_c, h, p.n_arc, 1e-9 * max(D, L), stepped)
    return probe, h, stepped, lines


def _zperiodic_halves(p: Params) -> list:
    """The z-periodic cell's half columns (:func:`capped_packing.periodic_halves`) of both
    fibers, in their own frames: (Column, sign) for the first fiber's halves, then the second's."""
    from .capped_packing import periodic_halves

    D = p.spacing()
    L, l = p.lengths()
    a = D / 2
    c = SQRT3 * D / 4 if p.packing == "hexagonal" else a
    _probe, h, _stepped, lines = _zperiodic_layout(p)
    order, m = bk.ORDER[p.element], p.factor()
    return [half for centre, (G, _lo) in zip((0.0, p.offset() * L), lines)
            for half in periodic_halves(a, c, p.d, l, p.n_arc, m, order, G, centre, h)]


def build_zperiodic(p: Params) -> Mesh:
    """Two capped fibers, the second shifted by s L, in a cell periodic along z with mirror planes
    across: square [0, D] x [0, D/2] (mirror planes x = 0, D and y = 0, D/2), hexagonal
    [0, D/2] x [0, sqrt(3) D/2], each fiber's column one period L long along z. The window along z
    starts in the middle of the gel gap between the second fiber and the first's next image, so
    no fiber crosses the periodic faces; where the two fibers' inner boxes leave no common gap,
    each column's window starts in its own gap (*stepped*: the periodic faces are the columns'
    ends and the parts of the face between the columns that only one covers)."""
    D = p.spacing()
    L, l = p.lengths()
    s = p.offset()
    m = p.factor()
    a = D / 2
    hexagonal = p.packing == "hexagonal"
    b = SQRT3 * D / 2 if hexagonal else a
    probe, h, stepped, lines = _zperiodic_layout(p)
    z0 = min(lo for _G, lo in lines)
    tol = 1e-9 * max(D, L)
    flip = (lambda q: q * [-1.0, 1.0, 1.0] + [D, 0.0, 0.0]) if not hexagonal else \
        (lambda q: q * [-1.0, -1.0, 1.0] + [a, b, 0.0])
    bs = bk.BlockSet(bk.ORDER[p.element])
    halves = _zperiodic_halves(p)       # the estimate counts these same half columns
    for k, (col, sign) in enumerate(halves):
        name, centre, f = ("fiber", 0.0, None) if k < 2 else ("fiber_free", s * L, flip)
        for xyz, mask, cand, flag in col.arrays():
            pts = xyz.copy()
            pts[..., 2] = centre + sign * xyz[..., 2]
            pts = pts if f is None else f(pts)
            pts = pts - [0.0, 0.0, z0]
            bs.add(pts, mask=mask, candidates=cand, flags=None if flag is None else {name: flag})
    box = (D if not hexagonal else a, b if hexagonal else a, L)
    points, cells, flags = bs.merge(tol)
    planes = bk.plane_sets(points, (box[0], box[1], max(lo for _G, lo in lines) - z0 + L), tol)
    pairs = periodic_z_pairs(points, L, tol)
    point_sets = {"fiber": flags["fiber"], "fiber_free": flags["fiber_free"],
                  **{k: v for k, v in planes.items() if not k.endswith("_z")},
                  "face_z-": np.sort(pairs[:, 0]), "face_z+": np.sort(pairs[:, 1])}
    cells = bk.orient_positive(points, cells)
    mesh = Mesh(points, cells, point_sets, face_sets(cells, point_sets, len(points)), {"z": pairs})
    v_fiber = math.pi * p.d ** 2 / 4 * (l - p.d) + math.pi * p.d ** 3 / 6
    names = ["D" if not hexagonal else "D/2", "sqrt(3) D/2" if hexagonal else "D/2"]
    windows = "each fiber's column over its own period L (stepped)" if stepped else "[0, L]"
    sym = {"cell": f"[0, {names[0]}] x [0, {names[1]}] x {windows}",
           "mirror_planes": ["x = 0", f"x = {names[0]}", "y = 0", f"y = {names[1]}"],
           "periodic": ["z"]}
    mesh.info.update(
        D=D, L=L, d=p.d, l=l, part="z-periodic", cell="z-periodic", fiber="capped",
        packing=p.packing, stagger=s, fiber_centres_z=[-z0, s * L - z0], stepped=stepped,
        window_starts_z=[lo - z0 for _G, lo in lines],
        fiber_fraction=fiber_fraction(p.packing, D, p.d, l, L), cell_area=4 * box[0] * box[1],
        symmetry=sym, symmetry_text=symmetry_text(sym),
        element=p.element, level=p.level, refine=m,
        counts={"w": probe.w, "h": h, "n_gap": col.n_gap, "n_x": len(col.lines["x"]) - 1,
                "n_y": len(col.lines["y"]) - 1, "n_z": len(lines[0][0]) - 1},
        gel_volume_exact=box[0] * box[1] * L - v_fiber / 2)
    return _checked(mesh, p)


def periodic_z_pairs(points: np.ndarray, L: float, tol: float) -> np.ndarray:
    """(node, its image at +L e_z) for every node that has one, the image's x and y snapped onto
    the node's: the periodic faces of a cell one period long in z over every (x, y), stepped or
    not."""
    from scipy.spatial import cKDTree

    dist, image = cKDTree(points).query(points + [0.0, 0.0, L], distance_upper_bound=tol)
    node = np.flatnonzero(np.isfinite(dist))
    pairs = np.stack([node, image[node]], -1)
    points[pairs[:, 1], :2] = points[pairs[:, 0], :2]
    return pairs


def _mirror_xy(cell: Mesh) -> Mesh:
    """The z-periodic cell mirrored across x = 0 and y = 0 into the whole periodic cell (no
    mirror planes): periodic pairs along x and y from exact reflections, along z the cell's own
    pairs in each copy; the first fiber's four quarters are ``fiber``, the second's pieces
    ``fiber_free`` (one rigid body, its pieces linked by the pairs)."""
    n = cell.n_points
    signs = [(1.0, 1.0, 1.0), (-1.0, 1.0, 1.0), (1.0, -1.0, 1.0), (-1.0, -1.0, 1.0)]
    points = np.concatenate([cell.points * s for s in signs]) + 0.0
    cells = np.concatenate([cell.cells + k * n for k in range(4)])
    on_sym = np.union1d(cell.point_sets["sym_x"], cell.point_sets["sym_y"])
    points, cells, new = bk.merge_exact(points, cells, (on_sym[None, :] + n * np.arange(4)[:, None]).ravel())
    cells = bk.orient_positive(points, cells)
    copies = lambda idx, ks: np.unique(new[np.concatenate([idx + k * n for k in ks])])  # noqa: E731
    sets = {name: copies(cell.point_sets[name], range(4)) for name in ("fiber", "fiber_free")}
    from .fiber_cell import periodic_pairs

    pairs = {}
    for axis, c in enumerate("xy"):
        face = cell.point_sets[f"face_{c}"]
        sets[f"face_{c}-"] = copies(face, [k for k, s in enumerate(signs) if s[axis] < 0])
        sets[f"face_{c}+"] = copies(face, [k for k, s in enumerate(signs) if s[axis] > 0])
        pairs[c] = periodic_pairs(points, sets[f"face_{c}-"], sets[f"face_{c}+"], axis)
    z = np.asarray(cell.periodic_pairs["z"], dtype=np.int64)
    pairs["z"] = np.unique(np.concatenate([new[z + k * n] for k in range(4)]), axis=0)
    sets["face_z-"], sets["face_z+"] = np.unique(pairs["z"][:, 0]), np.unique(pairs["z"][:, 1])
    info = dict(cell.info)
    names = info["symmetry"]["cell"].split(" x ")
    sym = {"cell": " x ".join([f"[-{names[0][4:-1]}, {names[0][4:-1]}]",
                               f"[-{names[1][4:-1]}, {names[1][4:-1]}]", *names[2:]]),
           "mirror_planes": [], "periodic": ["x", "y", "z"]}
    info.update(part="whole", cell="whole", symmetry=sym, symmetry_text=symmetry_text(sym),
                cell_area=cell.info["cell_area"], gel_volume_exact=4 * cell.info["gel_volume_exact"])
    return Mesh(points, cells, sets, face_sets(cells, sets, len(points)), pairs, info)
