"""Insertion regions: planar areas in a bone frame where drilling is allowed.

A region lies in a plane (origin and two orthonormal in-plane axes, in the bone's frame) and
is a base shape -- an ellipse or a simple polygon (convex or not: :mod:`.polygons`), in plane
coordinates (u, v) -- cut by optional clipping half-planes (the bone's own limits where its
landmarks give them: the notch's back wall and roof, the plateau's rim; :class:`Clip`), minus
optional excluded shapes (typically the native footprint that cannot be used).  Lengths are
metres here; case files give millimetres.

Exact operations:

* membership: inside the base (boundary included) and outside every exclusion (its boundary
  belongs to the region);
* distance from a point of the plane to the region: the nearest point lies on the region's
  boundary, either at a critical point of the distance along one boundary curve or at a
  corner where two boundary curves meet; all such candidates are found (segments in closed
  form, ellipses by Newton from a dense start set, intersections by root bracketing) and the
  nearest one that belongs to the region wins;
* sampling: a regular grid (for screening) and seeded uniform rejection sampling;
* convex pieces: the region cut into convex pieces -- exact for polygon exclusions; for an
  ellipse exclusion the cuts are the sides of a circumscribed polygon, so the pieces lie in
  the region and miss only thin slivers along the ellipse (the optimiser then works with
  the exact constraints, starting from every piece).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .shapes import Ellipse, Polygon, RegionError


Shape = Ellipse | Polygon


@dataclass(frozen=True)
class Clip:
    """A limit of the bone in the region's plane: inside is normal . uv <= offset (normal a unit vector);
    a tunnel must lie wholly inside it.  ``label`` names it (e.g. "the notch's back wall")."""

    normal: np.ndarray
    offset: float
    label: str

    def __post_init__(self):
        n = np.asarray(self.normal, dtype=float)
        if not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12 or not math.isfinite(self.offset):
            raise RegionError(f"clip '{self.label}': a finite non-zero normal and a finite offset are needed")
        object.__setattr__(self, "normal", n / np.linalg.norm(n))
        object.__setattr__(self, "offset", float(self.offset) / float(np.linalg.norm(n)))


@dataclass(frozen=True)
class Plane:
    """x_bone = origin + u e_u + v e_v."""

    origin: np.ndarray
    e_u: np.ndarray
    e_v: np.ndarray

    def __post_init__(self):
        u = np.asarray(self.e_u, dtype=float)
        v = np.asarray(self.e_v, dtype=float)
        if np.linalg.norm(u) < 1e-12 or np.linalg.norm(v) < 1e-12:
            raise RegionError("plane axes must be non-zero")
        u = u / np.linalg.norm(u)
        v = v - (v @ u) * u
        if np.linalg.norm(v) < 1e-9:
            raise RegionError("plane axes are parallel")
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=float))
        object.__setattr__(self, "e_u", u)
        object.__setattr__(self, "e_v", v / np.linalg.norm(v))

    @property
    def normal(self):
        return np.cross(self.e_u, self.e_v)

    def to_bone(self, uv):
        uv = np.asarray(uv, dtype=float)
        return self.origin + uv[..., :1] * self.e_u + uv[..., 1:2] * self.e_v

    def to_plane(self, x):
        d = np.asarray(x, dtype=float) - self.origin
        return np.stack([d @ self.e_u, d @ self.e_v], axis=-1)

    def offset(self, x):
        return (np.asarray(x, dtype=float) - self.origin) @ self.normal


@dataclass(frozen=True)
class Piece:
    """A convex piece: the base shape intersected with half-planes n.x <= c."""

    base: Shape
    normals: np.ndarray  # (m, 2)
    offsets: np.ndarray  # (m,)
    exact: np.ndarray = None  # (m,) bool: the cut is "outside a side of a polygon exclusion" (an exact, sufficient constraint)

    def contains(self, uv, tol=1e-12):
        inside = self.base.contains(uv, tol)
        if len(self.offsets):
            inside = inside & np.all(np.asarray(uv) @ self.normals.T - self.offsets <= tol, axis=-1)
        return inside


@dataclass(frozen=True)
class Region:
    name: str
    frame: str  # "tibia" or "femur"
    plane: Plane
    base: Shape
    exclusions: tuple = ()
    pieces_per_ellipse: int = 6
    clips: tuple = ()  # Clip: the bone's limits, where its landmarks give them

    def clip_level(self, uv):
        """max over the clips of normal . uv - offset (<= 0 inside every clip; -inf without clips)."""
        uv = np.asarray(uv, dtype=float)
        if not self.clips:
            return np.full(uv.shape[:-1], -np.inf)
        n = np.array([c.normal for c in self.clips])
        return np.max(uv @ n.T - np.array([c.offset for c in self.clips]), axis=-1)

    def contains(self, uv, tol=1e-12):
        uv = np.asarray(uv, dtype=float)
        inside = self.base.contains(uv, tol) & (self.clip_level(uv) <= tol)
        for e in self.exclusions:
            inside = inside & (e.level(uv) >= -tol)
        return inside

    @cached_property
    def clip_polygon(self) -> Polygon | None:
        """The clips as a convex polygon (cut from a box around the base), for the boundary searches."""
        if not self.clips:
            return None
        lo, hi = self.base.bounding_box()
        pad = 0.5 * float(np.max(hi - lo)) + 1e-3
        v = np.array([[lo[0] - pad, lo[1] - pad], [hi[0] + pad, lo[1] - pad], [hi[0] + pad, hi[1] + pad],
                      [lo[0] - pad, hi[1] + pad]])
        for c in self.clips:  # Sutherland-Hodgman against each half-plane
            d = v @ c.normal - c.offset
            out = []
            for k in range(len(v)):
                a, b, da, db = v[k], v[(k + 1) % len(v)], d[k], d[(k + 1) % len(v)]
                if da <= 0:
                    out.append(a)
                if (da < 0 < db) or (db < 0 < da):
                    out.append(a + da / (da - db) * (b - a))
            if len(out) < 3:
                raise RegionError(f"region '{self.name}' is empty: {c.label} cuts it away")
            v = np.array(out)
        return Polygon(v)

    @property
    def shapes(self) -> tuple:
        """Every boundary curve's shape: base, clips (as one polygon), exclusions."""
        return (self.base,) + ((self.clip_polygon,) if self.clips else ()) + tuple(self.exclusions)

    def contains_point(self, x_bone, tol=1e-9) -> bool:
        """A bone-frame point: in the plane (within tol) and inside the region."""
        return abs(float(self.plane.offset(x_bone))) <= tol and bool(self.contains(self.plane.to_plane(x_bone), 1e-12))

    @property
    def area(self) -> float:
        """Base area minus exclusions (exact when exclusions lie inside the base and do not overlap and there
        are no clips; with clips an upper bound)."""
        return self.base.area - sum(e.area for e in self.exclusions)

    # -- distance --------------------------------------------------------------------------
    def corners(self) -> np.ndarray:
        """Points where two boundary curves of different shapes meet, and polygon vertices."""
        pts = []
        shapes = self.shapes
        for shape in shapes:
            if isinstance(shape, Polygon):
                pts += list(shape.vertices)
        for i, s1 in enumerate(shapes):
            for s2 in shapes[i + 1:]:
                pts += self._intersections(s1, s2)
        return np.array(pts).reshape(-1, 2)

    @staticmethod
    def _intersections(s1, s2):
        pts = []
        if isinstance(s1, Ellipse):
            if isinstance(s2, Ellipse):
                ts = s2.crossings_with_curve(s1.boundary, (0.0, 2 * math.pi), 2048)
                pts += [s1.boundary(t) for t in ts]
            else:
                for a, b in s2.edges:
                    seg = lambda s, a=a, b=b: a + np.asarray(s)[..., None] * (b - a)
                    pts += [seg(t) for t in s1.crossings_with_curve(seg, (0.0, 1.0), 64)]
        elif isinstance(s2, Ellipse):
            pts += Region._intersections(s2, s1)
        else:
            for a, b in s1.edges:
                for c, d in s2.edges:
                    m = np.array([b - a, c - d]).T
                    if abs(np.linalg.det(m)) < 1e-18:
                        continue
                    s, t = np.linalg.solve(m, c - a)
                    if 0 <= s <= 1 and 0 <= t <= 1:
                        pts.append(a + s * (b - a))
        return pts

    def nearest(self, uv) -> np.ndarray:
        """The region's nearest point to uv (uv itself when inside)."""
        uv = np.asarray(uv, dtype=float)
        if self.contains(uv):
            return uv.copy()
        cands = [self.corners()]
        for shape in self.shapes:
            cands.append(shape.critical_points(uv))
        cands = np.vstack([c for c in cands if len(c)])
        ok = self.contains(cands, tol=1e-9)
        if not np.any(ok):
            raise RegionError(f"region '{self.name}' is empty")
        cands = cands[ok]
        return cands[np.argmin(np.linalg.norm(cands - uv, axis=1))]

    def distance(self, uv) -> float:
        return float(np.linalg.norm(self.nearest(uv) - np.asarray(uv, dtype=float)))

    # -- sampling --------------------------------------------------------------------------
    def grid(self, n_target: int) -> np.ndarray:
        """A regular square grid of about n_target points inside the region (deterministic).

        Empty when the region is (numerically) empty: at most 1000 grid lines per side are tried."""
        lo, hi = self.base.bounding_box()
        span = hi - lo
        h = math.sqrt(max(self.area, 0.05 * span[0] * span[1]) / n_target)
        g = np.zeros((0, 2))
        while True:
            us = np.arange(lo[0] + h / 2, hi[0], h)
            vs = np.arange(lo[1] + h / 2, hi[1], h)
            g = np.stack(np.meshgrid(us, vs, indexing="ij"), axis=-1).reshape(-1, 2)
            g = g[self.contains(g)]
            if len(g) >= 0.8 * n_target or max(span) / h > 1000:
                return g
            h *= 0.9

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points uniformly distributed in the region (rejection from the bounding box)."""
        lo, hi = self.base.bounding_box()
        out = []
        count = 0
        while count < n:
            cand = lo + (hi - lo) * rng.random((max(64, 2 * n), 2))
            cand = cand[self.contains(cand)]
            out.append(cand)
            count += len(cand)
        return np.vstack(out)[:n]

    # -- convex pieces ---------------------------------------------------------------------
    def pieces(self) -> list[Piece]:
        return self._convex_pieces

    def piece_containing(self, uv) -> Piece:
        """A convex piece that holds uv (the nearest one when none does: uv on a cut)."""
        pieces = self.pieces()
        inside = [p for p in pieces if p.contains(uv, tol=1e-9)]
        if inside:
            return inside[0]
        return min(pieces, key=lambda p: float(np.max(np.asarray(uv) @ p.normals.T - p.offsets, initial=0.0)))

    @cached_property
    def _convex_pieces(self) -> list[Piece]:
        cn = np.array([c.normal for c in self.clips]).reshape(-1, 2)
        co = np.array([c.offset for c in self.clips])
        parts = self.base.parts if isinstance(self.base, Polygon) else (self.base,)
        pieces = [Piece(part, cn, co, np.zeros(len(co), dtype=bool)) for part in parts]
        pieces = [p for p in pieces if _nonempty(p)]
        convex_exclusions = [part for ex in self.exclusions for part in (ex.parts if isinstance(ex, Polygon) else (ex,))]
        for ex in convex_exclusions:
            exact = isinstance(ex, Polygon)
            poly = ex if exact else ex.circumscribed(self.pieces_per_ellipse)
            n, c = poly.halfplanes
            new = []
            for piece in pieces:
                for i in range(len(c)):
                    # outside side i, inside sides j < i: a disjoint exact split of piece minus poly
                    normals = np.vstack([piece.normals, -n[i:i + 1], n[:i]])
                    offsets = np.concatenate([piece.offsets, -c[i:i + 1], c[:i]])
                    flags = np.concatenate([piece.exact, [exact], np.zeros(i, dtype=bool)])
                    cand = Piece(piece.base, normals, offsets, flags)
                    if _nonempty(cand):
                        new.append(cand)
            pieces = new
        return pieces


def _nonempty(piece: Piece) -> bool:
    lo, hi = piece.base.bounding_box()
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 64), np.linspace(lo[1], hi[1], 64)), -1).reshape(-1, 2)
    return bool(np.any(piece.contains(g, tol=-1e-12)))
