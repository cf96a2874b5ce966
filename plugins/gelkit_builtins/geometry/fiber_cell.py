"""Body-fitted hexahedral mesh of the periodic fiber cell (Liu, Stupp & Olvera de la Cruz 2018, §4.1).

The unit cell is |a| = |b| = D across and |c| = L along the fiber; the fiber of diameter d and
tip-to-tip length l is centred at the origin along z. A rigid fiber (``fiber = "rigid"``, the
default) is not meshed; an elastic one (``fiber`` a solid-material table) is, see below. ``L = l`` gives a
plain cylinder running through the cell (paper Fig. 5); ``L > l`` a cylinder with hemispherical
end caps of radius r = d/2 (cylinder part l - d; Figs. 4, 6, 7).

Block layout of the symmetric eighth (0 <= x, y <= D/2, 0 <= z <= L/2), with w the half-width of
an *inner box* around the fiber (w = D/2 for D <= 5r, else w = 2r = d) and z_c = (l - d)/2:

* Cylinder region 0 <= z <= z_c (the whole height L/2 for a through fiber): an O-grid of two
  blocks between the quarter circle and the inner box's faces x = w (angle 0..45 degrees) and
  y = w (45..90 degrees), rays graded geometrically towards the fiber (conformal spacing by
  default, near-square elements at the fiber). Layers along z are graded towards the fiber end.
* Cap region z_c <= z <= z_c + h, h = min(w, L/2 - z_c): the sphere octant is split cubed-sphere
  fashion into three quads, the central projections of the inner box's faces x = w, y = w and
  z = z_c + h (equiangular in each parameter; the classic cubed sphere when h = w); each is
  joined by graded rays to its face of the inner box.
  The x and y blocks continue the two O-grid blocks; all blocks share one radial distribution.
* Outside the inner box: one tensor-product (Cartesian) grid on [0, D/2]^2 x [0, L/2] with the
  inner box's elements removed; its spacing starts at the inner box's and grows by at most 1.5
  per element towards the outer faces. Its elements are boxes (scaled Jacobian 1).

End gap (capped fiber): the axis from the cap's pole z = l/2 to the end plane z = L/2 crosses the
top cap block's n_gap graded rays up to the inner box's top z_c + h, then the top layer's n_top
elements (none when h = L/2 - z_c <= w). A finer end gap does not remove the loss of
stability the thin end gap of cases/fig6_near_through.toml (L/l = 1.02) shows on its path: it
persists with more rays (n_gap) and comes earlier on meshes finer across the gap's width
(n_arc, refine): README, "Case files" (the thin end gap in the stability item), and
bench/bench_unstable_fig6.py.

Every block is a map of its parametric grid; hex27 mid-nodes are the same map at parametric
midpoints, so every node of an element face on the fiber lies on the exact cylinder or sphere.
Blocks are merged by a KD-tree on their boundary nodes; the whole cell is the eighth mirrored
eight times (exact reflections, so periodic partners coincide bit for bit).

Meshed fiber (elastic): a square core [0, c]^2, c = r/2, and two O-grid blocks from its faces to
the fiber's arcs along the cylinder; in the cap a box core (the inner box scaled about the cap
centre) and three blocks from its faces to the gel's sphere patches. The fiber's surface nodes
are the gel's (one node per point of the exact surface, hex27 mid-nodes included), so the two
materials are bonded at shared nodes; ``n_core`` radial elements from core to surface.

Each ``level`` halves every element: counts are level-0 counts times 2**level and geometric
ratios their 2**level-th roots, so the nodes of coarser levels nest in the finer ones. ``refine = m``
instead splits every level-0 element m ways along each axis (level k is m = 2**k); m = 1, 2, 3, 4
gives a convergence study four systematically refined meshes (h = h0/m) at the cost of level 2.

Point sets: ``fiber``; eighth ``sym_x`` (x = 0), ``sym_y``, ``sym_z`` (z = 0), ``face_x``
(x = D/2), ``face_y``, ``face_z`` (z = L/2); whole cell ``face_x-``, ``face_x+``, ... ``face_z+``.
Face sets in ``cell_sets`` under the same names: (n, 2) int arrays of (cell, local VTK face 0..5,
faces ordered -x, +x, -y, +y, -z, +z in the element's parametric axes); the ``fiber`` face set
holds the gel's faces only. A meshed fiber adds the cell set ``fiber_body`` (its cells' indices)
and ``info`` keys ``fiber_volume`` and ``fiber_volume_exact``; ``info["fiber_material"]`` is
"rigid" or the validated material table.
"""

from __future__ import annotations

import math
from itertools import product
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from gelkit.mesh import Mesh
from gelkit.schema import StrictModel

from . import blocks as bk
from .quality import cell_volumes, quality

MAX_RATIO = 1.5        # largest growth of successive elements outside the O-grid (level 0)
INNER_BOX = 2.0        # inner-box half-width in fiber radii (used when D/2 > 2.5 r)
#: largest radial grading accepted: at 300 the thinnest elements of a capped cell with
#: L/l = 1.0001 already have det J = 0 in floating point (hex27, 30 radial elements)
MAX_GRADING = 100.0
#: thinnest gel layer between neighbouring fibers, (D - d)/d: hex27 elements collapse below 1e-8
MIN_GAP = 1e-6
CORE = 0.5             # half-width of the square core of a meshed fiber, in fiber radii


def check_level_or_refine(params) -> None:
    """A mesh is refined by ``level`` or by ``refine``, not both (shared by the cell geometries)."""
    if params.refine is not None and params.level != 0:
        raise ValueError(f"give level or refine, not both (got level = {params.level}, "
                         f"refine = {params.refine}); level k is refine = 2**k")


class Params(StrictModel):
    """Fiber cell geometry and mesh density. Give each length either in nm or as a ratio."""

    d: float = Field(10.0, gt=0, le=1e6)
    """fiber diameter d (nm)"""
    l: float | None = Field(None, gt=0, le=1e9)
    """fiber length l (nm), tip to tip including the hemispherical caps"""
    l_over_d: float | None = Field(None, gt=0, le=1e4)
    """fiber aspect ratio l/d (instead of l)"""
    D: float | None = Field(None, gt=0, le=1e9)
    """transverse fiber-fiber distance D = |a| = |b| (nm)"""
    D_over_d: float | None = Field(None, gt=0, le=1e4)
    """reduced transverse distance D/d (instead of D)"""
    fiber_fraction: float | None = Field(None, gt=0, lt=1)
    """fiber volume fraction of the cell (instead of D): the fiber's volume over D^2 L"""
    L: float | None = Field(None, gt=0, le=1e9)
    """longitudinal fiber-fiber distance L = |c| (nm); L = l: through fiber, L > l: capped"""
    L_over_l: float | None = Field(None, gt=0, le=1e4)
    """L/l (instead of L); 1 gives a fiber running through the cell"""
    part: Literal["auto", "eighth", "whole"] = "auto"
    """mesh the symmetric eighth (x, y, z >= 0) or the whole periodic cell; auto = eighth"""
    element: Literal["hex8", "hex27"] = "hex27"
    """trilinear (8-node) or triquadratic (27-node) hexahedra, VTK node order"""
    level: int = Field(0, ge=0, le=8)
    """refinement level; each level halves every element"""
    refine: int | None = Field(None, ge=1, le=64)
    """split every level-0 element this many ways along each axis, instead of ``level``
    (level k is refine = 2**k); h = h0 / refine"""
    n_arc: int | None = Field(None, ge=1, le=100_000)
    """elements per 45 degrees of the fiber section at level 0 (default 2)"""
    n_gap: int | None = Field(None, ge=1, le=100_000)
    """radial elements from the fiber to the inner box at level 0 (default: conformal)"""
    n_out: int | None = Field(None, ge=1, le=100_000)
    """elements from the inner box to the faces x, y = D/2 at level 0 (default: the fewest that
    grow by at most 1.5 per element). Fixed, A(D) has no jumps where that count would change;
    there is no such layer when D <= 2.5 d"""
    n_fiber: int | None = Field(None, ge=1, le=100_000)
    """elements along the half cylinder 0 <= z <= (l - d)/2 at level 0; through fiber: layers
    along z at every level (default 1)"""
    grading: float | None = Field(None, ge=1, le=MAX_GRADING)
    """radial grading: outermost over innermost radial element size of the O-grid at level 0
    (larger gradings make elements so thin that rounding inverts them)"""
    fiber: Literal["rigid"] | dict = "rigid"
    """the fiber's material: "rigid" (the paper's fiber; its interior is not meshed) or a table
    naming a solid-material plugin (group gelkit.materials), e.g. {kind = "neo-hookean",
    contrast = 1e3, nu = 0.3}: the fiber interior is then meshed (an O-grid around a square
    core, continued through the cap) and bonded to the gel at shared nodes"""
    n_core: int | None = Field(None, ge=1, le=100_000)
    """elastic fiber: radial elements from the square core to the fiber surface at level 0
    (default: near-square elements)"""

    @field_validator("fiber", mode="before")
    @classmethod
    def _fiber_material(cls, value):
        if value == "rigid":
            return value
        if not isinstance(value, dict):
            raise ValueError('must be "rigid" or a table naming a solid-material plugin, e.g. '
                             f'{{kind = "neo-hookean", contrast = 1e3}} (got {value!r})')
        from gelkit.case import plugin_table

        return plugin_table("material", value)

    @model_validator(mode="after")
    def _check_geometry(self):
        self.lengths()
        check_level_or_refine(self)
        return self

    def factor(self) -> int:
        """Subdivision factor m of every level-0 element: ``refine``, else 2**level."""
        return self.refine if self.refine is not None else 2 ** self.level

    def lengths(self) -> tuple[float, float, float, float]:
        """(D, L, d, l) in nm, checked: D > d, L >= l >= d."""
        d = self.d
        l = _one_of("l", self.l, "l_over_d", self.l_over_d, d)
        L = _one_of("L", self.L, "L_over_l", self.L_over_l, l)
        if self.fiber_fraction is None:
            D = _one_of("D", self.D, "D_over_d", self.D_over_d, d)
        elif self.D is not None or self.D_over_d is not None:
            raise ValueError("give exactly one of D (nm), D_over_d or fiber_fraction (got fiber_fraction "
                             "and " + ("D" if self.D is not None else "D_over_d") + ")")
        else:   # the fiber's volume is minus the gel volume of a cell of zero width
            D = math.sqrt(-gel_volume_exact(0.0, max(L, l), d, max(l, d)) / (self.fiber_fraction * max(L, l)))
        if not D > d:
            raise ValueError(f"D must be larger than d (got D = {D:g}, d = {d:g})")
        if D - d < MIN_GAP * d:
            raise ValueError(f"D must exceed d by at least {MIN_GAP:g} d, a gel layer thinner than that "
                             f"gives elements that rounding inverts (got D = {D:.17g}, d = {d:g})")
        if l < d * (1 - 1e-12):
            raise ValueError(f"l must be at least d (got l = {l:g}, d = {d:g})")
        if L < l * (1 - 1e-12):
            raise ValueError(f"L must be at least l (got L = {L:g}, l = {l:g})")
        return D, max(L, l), d, max(l, d)


def _one_of(name, value, ratio_name, ratio, unit):
    if (value is None) == (ratio is None):
        given = "both" if value is not None else "neither"
        raise ValueError(f"give exactly one of {name} (nm) or {ratio_name} (got {given})")
    return float(value) if value is not None else float(ratio) * unit


class FiberCell:
    """Geometry plugin ``fiber-cell``: body-fitted hex mesh of the periodic fiber cell."""

    Params = Params

    def __init__(self, params: Params):
        self.params = params

    def estimate(self) -> dict:
        """Cells and nodes of the mesh from its layout alone, nothing built (the size check
        before a run). Nodes are counted block by block, shared faces twice: an upper bound."""
        lay, o = Layout(self.params), bk.ORDER[self.params.element]
        nz_in = lay.n_cyl + (lay.n_arc if lay.fiber == "capped" else 0)
        nx, nz = lay.n_arc + lay.n_out, nz_in + lay.n_top
        blocks = [(lay.n_arc, lay.n_cyl, lay.n_gap)] * (2 if lay.n_cyl else 0)
        blocks += [(lay.n_arc, lay.n_arc, lay.n_gap)] * (3 if lay.fiber == "capped" else 0)
        if lay.meshed:  # the fiber interior (fiber_blocks): cores and their O-grid blocks
            a, nc = lay.n_arc, lay.n_core
            blocks += [(a, a, lay.n_cyl)] + [(a, lay.n_cyl, nc)] * 2 if lay.n_cyl else []
            blocks += [(a, a, a)] + [(a, a, nc)] * 3 if lay.fiber == "capped" else []
        cells = sum(a * b * c for a, b, c in blocks) + nx * nx * nz - lay.n_arc ** 2 * nz_in
        points = sum((o * a + 1) * (o * b + 1) * (o * c + 1) for a, b, c in blocks) \
            + (o * nx + 1) ** 2 * (o * nz + 1)
        copies = 8 if self.params.part == "whole" else 1
        return {"cells": copies * cells, "points": copies * points, "nodes_per_cell": (o + 1) ** 3,
                "hint": "lower geometry.level or geometry.refine (or n_arc, n_gap, n_out, n_fiber)"}

    def build(self) -> Mesh:
        p = self.params
        lay = Layout(p)
        mesh = build_eighth(lay)
        if p.part == "whole":
            mesh = mirror_whole(mesh)
        q = quality(mesh.points, mesh.cells)
        body = mesh.cell_sets.get("fiber_body", np.zeros(0, dtype=np.int64))
        gel = np.setdiff1d(np.arange(mesh.n_cells), body)
        volumes = cell_volumes(mesh.points, mesh.cells)
        parts = 1 if p.part == "whole" else 8
        mesh.info.update(
            D=lay.D, L=lay.L, d=lay.d, l=lay.l, part="whole" if p.part == "whole" else "eighth",
            fiber=lay.fiber, element=p.element, level=p.level, refine=p.factor(),
            min_scaled_jacobian=q["min_scaled_jacobian"], min_jacobian=q["min_jacobian"],
            max_aspect_ratio=q["max_aspect_ratio"], gel_volume=float(volumes[gel].sum()),
            gel_volume_exact=gel_volume_exact(lay.D, lay.L, lay.d, lay.l) / parts,
            counts=lay.counts, params=p.model_dump(),
            fiber_material=p.fiber,
        )
        if lay.meshed:
            mesh.info.update(fiber_volume=float(volumes[body].sum()),
                             fiber_volume_exact=lay.D * lay.D * lay.L / parts - mesh.info["gel_volume_exact"])
        if q["min_jacobian"] <= 0:
            raise RuntimeError(f"fiber-cell mesh has an inverted element (min det J = "
                               f"{q['min_jacobian']:.3g}); parameters {p.model_dump()}")
        return mesh


def gel_volume_exact(D: float, L: float, d: float, l: float) -> float:
    """Gel volume of the whole cell: D²L minus the fiber (capped if L > l)."""
    if math.isclose(L, l, rel_tol=1e-12):
        return D * D * L - math.pi * d * d * L / 4
    return D * D * L - math.pi * d * d / 4 * (l - d) - math.pi * d ** 3 / 6


class Layout:
    """Block sizes and 1-D node distributions of the eighth cell for one parameter set."""

    def __init__(self, p: Params):
        self.D, self.L, self.d, self.l = p.lengths()
        self.order = bk.ORDER[p.element]
        self.fiber = "through" if math.isclose(self.L, self.l, rel_tol=1e-12) else "capped"
        r = self.r = self.d / 2
        self.w = self.D / 2 if self.D / 2 <= 2.5 * r else INNER_BOX * r
        m = p.factor()
        n_arc0 = p.n_arc or 2
        self.n_arc = n_arc0 * m
        # radial O-grid distribution (level 0: conformal spacing, first element ~ r * dtheta)
        dtheta = math.pi / 4 / n_arc0
        n_gap0 = p.n_gap or max(1, round(math.log(self.w / r) / math.log1p(dtheta)))
        if p.grading is not None and n_gap0 > 1:
            q0 = p.grading ** (1 / (n_gap0 - 1))
        else:
            q0 = (self.w / r) ** (1 / n_gap0) if p.grading is None else 1.0
        self.n_gap, self.q_gap = bk.subdivide(n_gap0, q0, m)
        h_arc0 = self.w / n_arc0               # level-0 spacing on the inner box's faces
        # outside the inner box in x and y
        gap_x = self.D / 2 - self.w
        self.n_out, self.q_out = (0, 1.0) if gap_x <= 1e-9 * self.D else bk.subdivide(
            *bk.fit_grading(gap_x, h_arc0, MAX_RATIO, p.n_out), m)
        # along z
        if self.fiber == "through":
            self.z_c, self.h = self.L / 2, 0.0
            self.n_cyl, self.q_cyl = p.n_fiber or 1, 1.0
            self.n_top, self.q_top = 0, 1.0
        else:
            self.z_c = (self.l - self.d) / 2
            self.h = min(self.w, self.L / 2 - self.z_c)
            hz0 = self.h / n_arc0
            self.n_cyl, self.q_cyl = (0, 1.0) if self.z_c <= 1e-9 * self.L else bk.subdivide(
                *bk.fit_grading(self.z_c, hz0, MAX_RATIO, p.n_fiber), m)
            gap_z = self.L / 2 - self.z_c - self.h
            self.n_top, self.q_top = (0, 1.0) if gap_z <= 1e-9 * self.L else bk.subdivide(
                *bk.fit_grading(gap_z, hz0, MAX_RATIO), m)
        # the fiber interior (elastic fiber): square core of half-width CORE r, a ring of n_core
        # radial elements to the surface (level 0: about as thick as the arc spacing there)
        self.meshed = p.fiber != "rigid"
        self.core = CORE * r
        n_core0 = p.n_core or max(1, round((1 - CORE) / dtheta))
        self.n_core = n_core0 * m if self.meshed else 0
        self.counts = dict(n_arc=self.n_arc, n_gap=self.n_gap, n_out=self.n_out,
                           n_cyl=self.n_cyl, n_top=self.n_top, grading_ratio=self.q_gap,
                           n_core=self.n_core)

    def nodes(self, which: str) -> np.ndarray:
        """1-D node distributions (with hex27 midpoints) of the layout."""
        o = self.order
        if which == "arc":            # parameter 0..1 along 45 degrees / along an inner-box face
            x = np.linspace(0.0, 1.0, self.n_arc + 1)
        elif which == "gap":          # radial parameter 0 (fiber) .. 1 (inner box)
            x = bk.geometric_nodes(1.0, self.n_gap, self.q_gap)
        elif which == "core":         # radial parameter 0 (square core) .. 1 (fiber surface)
            x = np.linspace(0.0, 1.0, self.n_core + 1)
        elif which == "cyl":          # z along the cylinder, small elements at the fiber end
            x = self.z_c - bk.geometric_nodes(self.z_c, self.n_cyl, self.q_cyl)[::-1]
            x[0] = 0.0
        elif which == "xy":           # full x (or y) line of the Cartesian grid
            out = self.w + bk.geometric_nodes(self.D / 2 - self.w, self.n_out, self.q_out)
            return np.concatenate([self.w * self.nodes("arc"), bk.with_midpoints(out, o)[1:]])
        elif which == "z":            # full z line of the Cartesian grid
            top = self.z_c + self.h + bk.geometric_nodes(
                self.L / 2 - self.z_c - self.h, self.n_top, self.q_top)
            parts = [self.nodes("cyl")]
            if self.fiber == "capped":
                parts.append(self.z_c + self.h * self.nodes("arc")[1:])
                parts.append(bk.with_midpoints(top, o)[1:])
            return np.concatenate(parts)
        return bk.with_midpoints(x, o)


# ---------------------------------------------------------------- blocks of the eighth

def _blend(inner: np.ndarray, outer: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Points on the straight rays inner -> outer (..., 3) at radial parameters rho: (..., n, 3)."""
    return inner[..., None, :] + rho[:, None] * (outer - inner)[..., None, :]


def _arcs_and_edges(u: np.ndarray, r: float, half: float):
    """The two 45-degree arcs of the fiber section (radius r, equiangular in u) and the matching
    edges x = half (angle 0..45 degrees) and y = half (45..90 degrees) of a square, (n, 2) each."""
    arcs = [r * np.stack([np.cos(t), np.sin(t)], -1) for t in (u * np.pi / 4, (1 + u) * np.pi / 4)]
    edges = [np.stack([np.full_like(u, half), half * u], -1),
             np.stack([half * (1 - u), np.full_like(u, half)], -1)]
    return arcs, edges


def _extrude(xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 2) section points at heights z: (n, len(z), 3)."""
    n, m = len(xy), len(z)
    return np.concatenate([np.broadcast_to(xy[:, None], (n, m, 2)),
                           np.broadcast_to(z[None, :, None], (n, m, 1))], -1)


def ogrid_blocks(lay: Layout):
    """The two O-grid blocks of the cylinder region, arrays (arc, z, radial, 3)."""
    u, rho, z = lay.nodes("arc"), lay.nodes("gap"), lay.nodes("cyl")
    arcs, edges = _arcs_and_edges(u, lay.r, lay.w)
    return [_blend(_extrude(a, z), _extrude(e, z), rho) for a, e in zip(arcs, edges)]


def _box_faces(S, T, half, height, zc):
    """Faces x = half, y = half and z = zc + height of the box [0, half]^2 x [zc, zc + height],
    linear in the parameters (S, T): the patches the cubed-sphere blocks join."""
    one = np.ones_like(S)
    return [np.stack([half * one, half * S, zc + height * T], -1),
            np.stack([half * (1 - S), half * one, zc + height * T], -1),
            np.stack([half * S, half * T, (zc + height) * one], -1)]


def _cap_patches(lay: Layout):
    """Parameter grids (S, T) and the three sphere patches of the cap octant, (s, t, 3) each.

    The patches are central projections of the inner box's faces x = w, y = w and z = z_c + h,
    equiangular in each parameter: azimuth as in the O-grid (so the patches meet it at the
    equator), elevation up to atan(h / w) (45 degrees for a cubic box).
    """
    s = lay.nodes("arc")
    r, w, h, zc = lay.r, lay.w, lay.h, lay.z_c
    S, T = np.meshgrid(s, s, indexing="ij")
    one = np.ones_like(S)
    ts, tsm, tt = np.tan(S * np.pi / 4), np.tan((1 - S) * np.pi / 4), np.tan(T * np.pi / 4)
    te = np.tan(T * np.arctan2(h, w)) * w          # elevation, equiangular in t
    direction = [np.stack([w * one, w * ts, te], -1), np.stack([w * tsm, w * one, te], -1),
                 np.stack([w * ts, w * tt, h * one], -1)]
    centre = np.array([0.0, 0.0, zc])
    return S, T, [centre + r * c / np.linalg.norm(c, axis=-1, keepdims=True) for c in direction]


def cap_blocks(lay: Layout):
    """Three cubed-sphere blocks around the cap octant, arrays (s, t, radial, 3): each sphere
    patch joined by graded rays to its face of the inner box."""
    S, T, spheres = _cap_patches(lay)
    faces = _box_faces(S, T, lay.w, lay.h, lay.z_c)
    return [_blend(sp, f, lay.nodes("gap")) for sp, f in zip(spheres, faces)]


def fiber_blocks(lay: Layout):
    """The meshed fiber interior (elastic fiber), conforming to the gel's blocks.

    Cylinder: a square core [0, c]^2 (c = CORE r) and two O-grid blocks from its faces x = c and
    y = c to the fiber's arcs, on the gel O-grid's arc and z nodes. Cap: a box core
    [0, c]^2 x [z_c, z_c + c h/w] (the inner box scaled about the cap centre) and three blocks
    from its faces to the gel's sphere patches. Straight rays, uniform in the radial parameter;
    hex27 mid-nodes are the same maps, so the fiber's surface nodes are the gel's.
    """
    out = []
    u, rho, c = lay.nodes("arc"), lay.nodes("core"), lay.core
    if lay.n_cyl > 0:
        z = lay.nodes("cyl")
        out.append(np.stack(np.meshgrid(c * u, c * u, z, indexing="ij"), -1))
        arcs, edges = _arcs_and_edges(u, lay.r, c)
        out += [_blend(_extrude(e, z), _extrude(a, z), rho) for a, e in zip(arcs, edges)]
    if lay.fiber == "capped":
        ch = c * lay.h / lay.w
        out.append(np.stack(np.meshgrid(c * u, c * u, lay.z_c + ch * u, indexing="ij"), -1))
        S, T, spheres = _cap_patches(lay)
        out += [_blend(f, sp, rho) for f, sp in zip(_box_faces(S, T, c, ch, lay.z_c), spheres)]
    return out


def cartesian_block(lay: Layout):
    """The tensor-product grid outside the inner box: nodes, element mask, merge candidates."""
    o = lay.order
    xy, z = lay.nodes("xy"), lay.nodes("z")
    xyz = np.stack(np.meshgrid(xy, xy, z, indexing="ij"), -1)
    nz_in = lay.n_cyl + (lay.n_arc if lay.fiber == "capped" else 0)
    e = [np.arange((len(xy) - 1) // o)] * 2 + [np.arange((len(z) - 1) // o)]
    ei, ej, ek = np.meshgrid(*e, indexing="ij")
    keep = ~((ei < lay.n_arc) & (ej < lay.n_arc) & (ek < nz_in))
    ni, nj, nk = np.meshgrid(np.arange(len(xy)), np.arange(len(xy)), np.arange(len(z)),
                             indexing="ij")
    cand = (ni <= o * lay.n_arc) & (nj <= o * lay.n_arc) & (nk <= o * nz_in)
    return xyz, keep, cand


def build_eighth(lay: Layout) -> Mesh:
    """Merge the blocks of the eighth cell and name its node and face sets."""
    bs = bk.BlockSet(lay.order)
    if lay.n_cyl > 0:
        for b in ogrid_blocks(lay):
            bs.add(b, flags={"fiber": _layer(b.shape[:3], axis=2)})
    if lay.fiber == "capped":
        for b in cap_blocks(lay):
            bs.add(b, flags={"fiber": _layer(b.shape[:3], axis=2)})
    xyz, keep, cand = cartesian_block(lay)
    if keep.any():
        bs.add(xyz, mask=keep, candidates=cand)
    n_gel = sum(len(c) for c in bs.cells)
    if lay.meshed:
        for b in fiber_blocks(lay):
            bs.add(b)
    tol = 1e-9 * max(lay.D, lay.L)
    points, cells, flags = bs.merge(tol)
    planes = {"sym_x": (0, 0.0), "sym_y": (1, 0.0), "sym_z": (2, 0.0),
              "face_x": (0, lay.D / 2), "face_y": (1, lay.D / 2), "face_z": (2, lay.L / 2)}
    point_sets = {"fiber": flags["fiber"]}
    for name, (axis, value) in planes.items():
        on = np.abs(points[:, axis] - value) <= tol
        points[on, axis] = value
        point_sets[name] = np.flatnonzero(on)
    cells = bk.orient_positive(points, cells)
    body = np.arange(n_gel, len(cells)) if lay.meshed else None
    return Mesh(points, cells, point_sets, named_cell_sets(cells, point_sets, body))


def named_cell_sets(cells, point_sets, body=None) -> dict:
    """Face sets of the point sets (the ``fiber`` face set on gel cells only) and, for a meshed
    fiber, the cell set ``fiber_body`` (indices of the fiber's cells)."""
    sets = face_sets(cells, point_sets, int(cells.max()) + 1)
    if body is not None:
        on_gel = ~np.isin(sets["fiber"][:, 0], body)
        sets["fiber"] = sets["fiber"][on_gel]
        sets["fiber_body"] = np.asarray(body, dtype=np.int64)
    return sets


def _layer(shape, axis):
    m = np.zeros(shape, dtype=bool)
    idx = [slice(None)] * 3
    idx[axis] = 0
    m[tuple(idx)] = True
    return m


def face_sets(cells: np.ndarray, point_sets: dict, n_points: int) -> dict:
    """(cell, local face) pairs whose four corners all lie in a point set."""
    out = {}
    for name, idx in point_sets.items():
        mask = np.zeros(n_points, dtype=bool)
        mask[idx] = True
        near = np.flatnonzero(mask[cells[:, :8]].sum(axis=1) >= 4)
        on = mask[cells[near][:, bk.HEX_FACES]].all(axis=-1)          # (n_near, 6)
        cell, face = np.nonzero(on)
        out[name] = np.stack([near[cell], face], -1)
    return out


# ---------------------------------------------------------------- whole cell

def mirror_whole(eighth: Mesh) -> Mesh:
    """Mirror the eighth into the whole cell; periodic pairs from exact reflections."""
    pts, cls, n = [], [], eighth.n_points
    signs = list(product((1.0, -1.0), repeat=3))
    for k, s in enumerate(signs):
        pts.append(eighth.points * np.array(s))
        cls.append(eighth.cells + k * n)
    points, cells = np.concatenate(pts) + 0.0, np.concatenate(cls)
    on_sym = np.zeros(n, dtype=bool)
    for name in ("sym_x", "sym_y", "sym_z"):
        on_sym[eighth.point_sets[name]] = True
    cand = (np.flatnonzero(on_sym)[None, :] + n * np.arange(8)[:, None]).ravel()
    points, cells, new = bk.merge_exact(points, cells, cand)
    cells = bk.orient_positive(points, cells)
    copies = lambda idx, ks: np.unique(new[np.concatenate([idx + k * n for k in ks])])  # noqa: E731
    sets = {"fiber": copies(eighth.point_sets["fiber"], range(8))}
    for axis, a in enumerate("xyz"):
        face = eighth.point_sets[f"face_{a}"]
        sets[f"face_{a}-"] = copies(face, [k for k, s in enumerate(signs) if s[axis] < 0])
        sets[f"face_{a}+"] = copies(face, [k for k, s in enumerate(signs) if s[axis] > 0])
    pairs = {a: periodic_pairs(points, sets[f"face_{a}-"], sets[f"face_{a}+"], axis)
             for axis, a in enumerate("xyz")}
    body = eighth.cell_sets.get("fiber_body")
    if body is not None:
        body = np.concatenate([body + k * eighth.n_cells for k in range(len(signs))])
    return Mesh(points, cells, sets, named_cell_sets(cells, sets, body), pairs, dict(eighth.info))


def periodic_pairs(points, minus, plus, axis) -> np.ndarray:
    """(minus node, plus node) pairs with equal coordinates off ``axis``."""
    other = [i for i in range(3) if i != axis]
    om = np.lexsort(points[minus][:, other[::-1]].T)
    op = np.lexsort(points[plus][:, other[::-1]].T)
    pairs = np.stack([minus[om], plus[op]], -1)
    if len(minus) != len(plus) or not np.array_equal(points[pairs[:, 0]][:, other],
                                                     points[pairs[:, 1]][:, other]):
        raise RuntimeError(f"periodic faces along {'xyz'[axis]} do not match")
    return pairs
