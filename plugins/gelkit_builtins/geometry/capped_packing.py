"""Body-fitted column of a capped fiber for the packed cells (``packed-cell`` with l < L).

A *column* is the box [0, a] x [0, c] x [0, H] with the octant of a rigid capped fiber (diameter
d = 2 r, tip-to-tip length l, cylinder part l - d, hemispherical caps) centred at the origin along
z: the cylinder 0 <= z <= z_c = (l - d)/2, the cap above it. The packed cells are a column or two
(the second the image of the first under a reflection), so the column's node lines are shared:

* in plane, an *inner box* [0, w]^2 around the fiber (w = min(a, c) when that is at most 2.5 r,
  else 2 r, as fiber-cell), an O-grid of two blocks from the quarter circle to the box's faces
  x = w and y = w along the cylinder, and in the cap fiber-cell's three cubed-sphere blocks
  (central projections of the box's faces x = w, y = w and z = z_c + h) joined by graded rays;
  outside the box one Cartesian grid on [0, a] x [0, c] x [0, H] with the box's elements removed;
* every block takes its nodes from three 1-D lines, x on [0, a], y on [0, c], z on [0, H]: the
  arc parameters of the O-grid and cap blocks are x / w and y / w of the lines' nodes inside the
  box (equiangular in that parameter), and the cap's side blocks take the z nodes of the line
  between z_c and z_c + h. So the blocks conform to each other and to the Cartesian grid for any
  lines, and a second column meets the first node to node wherever their lines coincide: the
  x line is symmetric under x -> a - x (the hexagonal quarter's two halves meet on y = c, the
  point reflection of one another), and the z line of a staggered cell holds both fibers' ends
  and is symmetric under z -> H - z.

The lines are made of intervals between break points: uniform with the level-0 arc spacing inside
the box (w / n_arc) and the cap zones (h / n_arc), graded away from a refined break point by at
most 1.5 per element elsewhere (from both ends when both are refined). ``refine = m`` splits every
level-0 element into m equal ones (the coarser meshes' nodes stay nodes); the radial rays are
graded geometrically as fiber-cell's (ratio to the m-th root). Every fiber-face node, hex27
mid-nodes included, lies on the exact cylinder or sphere: each block is a map of its parametric
grid and the mid-nodes are the map at parametric midpoints.
"""

from __future__ import annotations

import math

import numpy as np

from gelkit.mesh import Mesh

from . import blocks as bk
from .fiber_cell import INNER_BOX, MAX_RATIO, _blend, _extrude, face_sets

#: a break point this close (in level-0 element sizes) to another is a sliver; the adjustable
#: ones (the inner box's top) are moved onto their neighbour instead
SLIVER = 0.35


def graded(length: float, first_lo: float | None, first_hi: float | None) -> np.ndarray:
    """Level-0 element boundaries on [0, length]: graded from the ends given a first size (both:
    symmetric about the middle), growth at most MAX_RATIO; uniform ``first`` if it fills it."""
    if first_lo is None and first_hi is None:
        return np.array([0.0, length])
    if first_lo is not None and first_hi is not None:
        half = graded(length / 2, min(first_lo, first_hi), None)
        return np.concatenate([half, length - half[::-1][1:]])
    if first_lo is None:
        return length - graded(length, first_hi, None)[::-1]
    n, q = bk.fit_grading(length, first_lo, MAX_RATIO)
    return bk.geometric_nodes(length, n, q)


def line(breaks: list[float], uniform: list[tuple[float, float]], refined: set, h0: float,
         tol: float, h_max: float | None = None) -> np.ndarray:
    """Level-0 element boundaries through the sorted ``breaks``: intervals inside one of the
    ``uniform`` zones get about (length / h0) equal elements, the others are graded from the
    break points in ``refined`` (first element h0). An interval with no refined end is one
    element, or, with ``h_max``, the fewest equal elements no longer than ``h_max``."""
    b = uniq(breaks, tol)
    out = [b[:1]]
    for lo, hi in zip(b[:-1], b[1:]):
        mid = 0.5 * (lo + hi)
        near = lambda v: any(abs(v - r) <= tol for r in refined)  # noqa: E731
        if any(z0 - tol <= mid <= z1 + tol for z0, z1 in uniform):
            n = max(1, round((hi - lo) / h0))
            seg = np.linspace(lo, hi, n + 1)
        elif h_max is not None and not (near(lo) or near(hi)):
            seg = np.linspace(lo, hi, max(1, math.ceil((hi - lo) / h_max * (1 - 1e-9))) + 1)
        else:
            seg = lo + graded(hi - lo, h0 if near(lo) else None, h0 if near(hi) else None)
        out.append(seg[1:])
    return np.concatenate(out)


def uniq(values, tol: float) -> np.ndarray:
    """Sorted values with those within ``tol`` of a kept one dropped (exact values kept)."""
    v = np.sort(np.asarray(values, float))
    keep = np.concatenate([[True], np.diff(v) > tol])
    return v[keep]


def split(nodes0: np.ndarray, m: int) -> np.ndarray:
    """Every level-0 element split into m equal ones."""
    if m == 1:
        return nodes0
    t = np.arange(m) / m
    inner = (nodes0[:-1, None] + t[None, :] * np.diff(nodes0)[:, None]).ravel()
    return np.concatenate([inner, nodes0[-1:]])


def min_gap(breaks) -> float:
    b = np.unique(np.asarray(breaks, float))
    return float(np.diff(b).min()) if len(b) > 1 else math.inf


class Column:
    """Node lines and sizes of one column: rectangle [0, a] x [0, c], height H, fiber of radius
    r with cylinder part up to z_c; ``mirror_z`` adds the ends of the z-reflected second fiber
    (centred at z = H) to the z line."""

    def __init__(self, a: float, c: float, H: float, d: float, l: float, n_arc: int, m: int,
                 order: int, mirror_z: bool, zline0: np.ndarray | None = None,
                 h: float | None = None):
        self.a, self.c, self.H, self.r, self.order, self.m = a, c, H, d / 2, order, m
        r = self.r
        self.z_c = (l - d) / 2
        self.n_arc0 = n_arc
        tol = self.tol = 1e-9 * max(a, c, H)
        # inner box: fiber-cell's rule on the narrower side; moved to a/2 off a sliver in x
        side = min(a, c)
        w = side if side <= 2.5 * r else INNER_BOX * r
        hx = w / n_arc
        if 0 < abs(a - 2 * w) < SLIVER * hx and r < a / 2 * (1 - 1e-6) and a / 2 <= side:
            w = a / 2
        self.w = w
        hx = w / n_arc
        # x: uniform in [0, w] and [a - w, a], graded in between (symmetric about a / 2)
        xb = [0.0, w, a - w, a] if a - w > tol else [0.0, a]
        x0 = line(sorted(xb), [(0, w), (a - w, a)], {w, a - w}, hx, tol)
        y0 = line([0.0, w, c], [(0, w)], {w}, hx, tol)
        # z: the cap zone [z_c, z_c + h] (and its mirror image); h = min(w, H - z_c) as
        # fiber-cell, or moved onto a neighbouring break point off a sliver
        h_max = H - self.z_c
        if zline0 is not None:     # a given z line (a half of a z-periodic column)
            self._given(zline0, h, x0, y0, m, n_arc)
            return
        cands = [min(w, h_max)]
        ess = [0.0, self.z_c, H] + ([H - self.z_c, H / 2] if mirror_z else [])
        cands += [e - self.z_c for e in ess if 1.1 * r <= e - self.z_c <= min(w, h_max) * (1 + 1e-12)]
        best = None
        for h in cands:
            br = self._zbreaks(h, mirror_z)
            score = min_gap(br) / (h / n_arc)
            if best is None or score > best[0] + 1e-12:
                best = (score, h)
            if score >= SLIVER and h == cands[0]:
                break
        self.h = h = best[1]
        hz = h / n_arc
        zones = [(self.z_c, self.z_c + h)] + ([(H - self.z_c - h, H - self.z_c)] if mirror_z else [])
        refined = {self.z_c, self.z_c + h} | ({H - self.z_c, H - self.z_c - h} if mirror_z else set())
        if self.z_c <= tol:
            refined.discard(0.0)
        z0 = line(self._zbreaks(h, mirror_z), zones, refined, hz, tol)
        if mirror_z:       # exactly symmetric under z -> H - z (both fibers' ends)
            z0 = uniq(np.concatenate([z0, H - z0]), tol)
        self.lines = {k: split(v, m) for k, v in (("x", x0), ("y", y0), ("z", z0))}
        # radial rays: fiber-cell's conformal level-0 distribution, geometric subdivision
        dtheta = math.pi / 4 / n_arc
        n_gap0 = max(1, round(math.log(w / r) / math.log1p(dtheta)))
        self.n_gap, self.q_gap = bk.subdivide(n_gap0, (w / r) ** (1 / n_gap0), m)
        self.min_break_gap = min_gap(self._zbreaks(h, mirror_z)) / hz

    def _given(self, z0, h, x0, y0, m, n_arc):
        self.h = h
        self.lines = {k: split(v, m) for k, v in (("x", x0), ("y", y0), ("z", z0))}
        dtheta = math.pi / 4 / n_arc
        w, r = self.w, self.r
        n_gap0 = max(1, round(math.log(w / r) / math.log1p(dtheta)))
        self.n_gap, self.q_gap = bk.subdivide(n_gap0, (w / r) ** (1 / n_gap0), m)
        self.min_break_gap = float(np.diff(z0).min()) / (h / n_arc)

    def _zbreaks(self, h, mirror_z):
        H, zc = self.H, self.z_c
        b = [0.0, zc, zc + h, H]
        if mirror_z:
            b += [H - zc, H - zc - h]
        b = [v for v in b if v >= -self.tol]
        return list(uniq(b, self.tol))

    def nodes(self, which: str) -> np.ndarray:
        return bk.with_midpoints(self.lines[which], self.order)

    def inside(self, which: str, lo: float, hi: float) -> np.ndarray:
        """Nodes (with midpoints) of a line between lo and hi."""
        v = self.nodes(which)
        return v[(v >= lo - self.tol) & (v <= hi + self.tol)]

    def blocks(self):
        """(block arrays, fiber flags) of the O-grid and cap blocks, then the Cartesian grid."""
        w, r, zc, h = self.w, self.r, self.z_c, self.h
        ux = self.inside("x", 0, w) / w             # 0 .. 1 along x in the box
        uy = self.inside("y", 0, w) / w
        ux[-1] = uy[-1] = 1.0
        rho = bk.with_midpoints(bk.geometric_nodes(1.0, self.n_gap, self.q_gap), self.order)
        out = []
        if zc > self.tol:
            z = self.inside("z", 0, zc)
            # x-block: arc 0..45 degrees (parameter y / w), y-block 45..90 (parameter 1 - x / w)
            uyb = 1 - ux[::-1]
            arcs = [r * np.stack([np.cos(uy * np.pi / 4), np.sin(uy * np.pi / 4)], -1),
                    r * np.stack([np.cos((1 + uyb) * np.pi / 4), np.sin((1 + uyb) * np.pi / 4)], -1)]
            edges = [np.stack([np.full_like(uy, w), w * uy], -1),
                     np.stack([w * (1 - uyb), np.full_like(uyb, w)], -1)]
            out += [_blend(_extrude(a_, z), _extrude(e_, z), rho) for a_, e_ in zip(arcs, edges)]
        t = (self.inside("z", zc, zc + h) - zc) / h
        t[0], t[-1] = 0.0, 1.0
        centre = np.array([0.0, 0.0, zc])
        el = math.atan2(h, w)
        patches = []
        # side x = w: S along y, T along z
        S, T = np.meshgrid(uy, t, indexing="ij")
        one = np.ones_like(S)
        patches.append((np.stack([w * one, w * np.tan(S * np.pi / 4), w * np.tan(T * el)], -1),
                        np.stack([w * one, w * S, zc + h * T], -1)))
        # side y = w: S along -x (x = w (1 - S)), T along z
        sb = 1 - ux[::-1]
        S, T = np.meshgrid(sb, t, indexing="ij")
        one = np.ones_like(S)
        patches.append((np.stack([w * np.tan((1 - S) * np.pi / 4), w * one, w * np.tan(T * el)], -1),
                        np.stack([w * (1 - S), w * one, zc + h * T], -1)))
        # top z = z_c + h: S along x, T along y
        S, T = np.meshgrid(ux, uy, indexing="ij")
        one = np.ones_like(S)
        patches.append((np.stack([w * np.tan(S * np.pi / 4), w * np.tan(T * np.pi / 4), h * one], -1),
                        np.stack([w * S, w * T, (zc + h) * one], -1)))
        for direction, face in patches:
            sphere = centre + r * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
            out.append(_blend(sphere, face, rho))
        return out

    def cartesian(self):
        """The Cartesian grid outside the inner box: nodes, element mask, merge candidates."""
        o, w, top = self.order, self.w, self.z_c + self.h
        x, y, z = self.nodes("x"), self.nodes("y"), self.nodes("z")
        xyz = np.stack(np.meshgrid(x, y, z, indexing="ij"), -1)
        ix = int(np.argmin(np.abs(x - w))) // o
        iy = int(np.argmin(np.abs(y - w))) // o
        iz = int(np.argmin(np.abs(z - top))) // o
        e = [np.arange((len(v) - 1) // o) for v in (x, y, z)]
        ei, ej, ek = np.meshgrid(*e, indexing="ij")
        keep = ~((ei < ix) & (ej < iy) & (ek < iz))
        ni, nj, nk = np.meshgrid(*(np.arange(len(v)) for v in (x, y, z)), indexing="ij")
        cand = ((ni <= o * ix) & (nj <= o * iy) & (nk <= o * iz)) | bk.boundary_mask(xyz.shape[:3])
        return xyz, keep, cand

    def counts(self) -> tuple[int, int]:
        """(cells, nodes) of :meth:`arrays` from the lines alone, nothing built: the cells
        exactly, the nodes block by block (the shared faces of blocks counted in each)."""
        o, tol = self.order, self.tol
        zl = self.lines["z"]
        n = {k: len(v) - 1 for k, v in self.lines.items()}
        inner = {k: int(np.sum(self.lines[k] < lim - tol)) for k, lim in
                 (("x", self.w), ("y", self.w), ("z", self.z_c + self.h))}
        n_cap = int(np.sum((zl > self.z_c + tol) & (zl < self.z_c + self.h + tol)))
        n_cyl = inner["z"] - n_cap if self.z_c > tol else 0
        blocks = [(inner["y"], n_cyl), (inner["x"], n_cyl)] if n_cyl else []
        blocks += [(inner["y"], n_cap), (inner["x"], n_cap), (inner["x"], inner["y"])]
        cells = sum(u * v * self.n_gap for u, v in blocks)
        points = sum((o * u + 1) * (o * v + 1) * (o * self.n_gap + 1) for u, v in blocks)
        grid = n["x"] * n["y"] * n["z"] - inner["x"] * inner["y"] * inner["z"]
        if grid:
            cells += grid
            points += (o * n["x"] + 1) * (o * n["y"] + 1) * (o * n["z"] + 1)
        return cells, points

    def arrays(self):
        """Every block of the column: (xyz, mask, candidates, fiber flag) tuples."""
        out = []
        for b in self.blocks():
            flag = np.zeros(b.shape[:3], dtype=bool)
            flag[:, :, 0] = True
            out.append((b, None, None, flag))
        xyz, keep, cand = self.cartesian()
        if keep.any():
            out.append((xyz, keep, cand, None))
        return out


def build_cell(col: Column, images: list, box: tuple[float, float, float]) -> Mesh:
    """The column and its images (callables mapping (..., 3) points, one per extra fiber, whose
    fiber nodes form ``fiber_free``) merged into the cell [0, box]; fiber-cell's point sets."""
    bs = bk.BlockSet(col.order)
    arrays = col.arrays()
    for name, f in [("fiber", None)] + [("fiber_free", f) for f in images]:
        for xyz, mask, cand, flag in arrays:
            pts = xyz if f is None else f(xyz)
            bs.add(pts, mask=mask, candidates=cand,
                   flags=None if flag is None else {name: flag})
    tol = 1e-9 * max(box)
    points, cells, flags = bs.merge(tol)
    point_sets = {"fiber": flags["fiber"], **({"fiber_free": flags["fiber_free"]} if images else {}),
                  **bk.plane_sets(points, box, tol)}
    cells = bk.orient_positive(points, cells)
    return Mesh(points, cells, point_sets, face_sets(cells, point_sets, len(points)))


def periodic_z_lines(L: float, s: float, z_c: float, h: float, n_arc: int, tol: float,
                     stepped: bool) -> list[tuple[np.ndarray, float]]:
    """Level-0 z lines of the z-periodic cell of two fibers centred at z = 0 and z = s L, one
    window [lo, lo + L] per fiber: (line, lo) for the first fiber, then the second. Cap zones
    uniform (h / n_arc), graded elsewhere.

    * ``stepped`` False (the *box*): one window for both, [m - L, m] with m the middle of the gel
      gap between the second fiber's inner box and the first fiber's next image.
    * ``stepped`` True (the two inner boxes leave no common gap along z): each fiber's window
      starts in its own gel gap, where it is farthest from every break point of both fibers
      (their centres, cylinder ends z_c and inner-box tops z_c + h) and of the other window's
      start. Both windows take their nodes from one line of period L that holds every break
      point, so the columns meet node to node where they overlap, and each part of the face
      between them that only one column covers has its periodic image on the other's."""
    e = z_c + h
    # no element longer than the longest a single column grades to along its own cylinder
    # (from the cap zone's h / n_arc down to its centre): the breaks of the other fiber can leave
    # intervals between two unrefined breaks (a fiber's centre, the window's ends)
    h_max = float(np.diff(graded(z_c, None, h / n_arc)).max()) if z_c > tol else h / n_arc
    if not stepped:
        m = 0.5 * ((s * L + e) + (L - e))
        lo, hi = m - L, m
        zones = [(c + z_c, c + e) for c in (0.0, s * L)] + [(c - e, c - z_c) for c in (0.0, s * L)]
        breaks = [lo, hi, 0.0, s * L] + [v for z in zones for v in z]
        refined = {v for z in zones for v in z}
        G = line(sorted(breaks), zones, refined, h / n_arc, tol, h_max)
        return [(G, lo), (G, lo)]
    centres = (0.0, s * L)
    marks = [c + v for c in centres for v in (-e, -z_c, 0.0, z_c, e)]
    lows = []
    for c in centres:
        lows.append(_cut(c + e - L, c - e, marks + lows, L, c - L / 2))
    lo = lows[0]
    wrap = lambda v: lo + (v - lo) % L        # noqa: E731  (into [lo, lo + L))
    zones = [(wrap(c + z0), wrap(c + z0) + (z1 - z0)) for c in centres for z0, z1 in ((z_c, e), (-e, -z_c))]
    breaks = [lo, lo + L, *(wrap(v) for v in marks + lows[1:])]
    refined = {v for z in zones for v in z}
    G = line(sorted(uniq(breaks, tol)), zones, refined, h / n_arc, tol, h_max)
    ext = uniq(np.concatenate([G - L, G, G + L]), tol)
    return [(ext[(ext >= w - tol) & (ext <= w + L + tol)], w) for w in lows]


def _cut(lo: float, hi: float, marks: list[float], L: float, prefer: float) -> float:
    """The point of [lo, hi] farthest from every mark and its images k L (ties: nearest
    ``prefer``)."""
    t = np.linspace(lo, hi, 401)
    b = (np.asarray(marks)[None, :] + L * np.arange(-2, 3)[:, None]).ravel()
    score = np.abs(t[:, None] - b[None, :]).min(axis=1) - 1e-9 * np.abs(t - prefer)
    return float(t[int(np.argmax(score))])


def periodic_halves(a: float, c: float, d: float, l: float, n_arc: int, m: int, order: int,
                    zline: np.ndarray, centre: float, h: float) -> list[tuple[Column, float]]:
    """The two half columns of a fiber centred at z = ``centre`` inside the window of the level-0
    ``zline``: (Column over [0, top - centre], +1) for its upper half and (Column over
    [0, centre - bottom], -1) for its lower half, which is mirrored."""
    out = []
    for sign in (1.0, -1.0):
        part = zline[zline >= centre - 1e-12 * abs(zline).max()] if sign > 0 else \
            zline[zline <= centre + 1e-12 * abs(zline).max()]
        local = np.sort(sign * (part - centre))
        local[0] = 0.0
        out.append((Column(a, c, float(local[-1]), d, l, n_arc, m, order, False, zline0=local, h=h),
                    sign))
    return out
