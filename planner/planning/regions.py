"""Insertion regions: planar areas in a bone frame where drilling is allowed.

A region lies in a plane (origin and two orthonormal in-plane axes, in the bone's frame) and
is a base shape -- an ellipse or a convex polygon, in plane coordinates (u, v) -- minus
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
from anatomy import AclplanError


class RegionError(AclplanError):
    pass


@dataclass(frozen=True)
class Ellipse:
    centre: np.ndarray  # (2,)
    axis: np.ndarray  # (2,) unit direction of the first semi-axis
    semi_axes: tuple[float, float]

    kind = "ellipse"

    def __post_init__(self):
        a = np.asarray(self.axis, dtype=float)
        if np.linalg.norm(a) < 1e-12:
            raise RegionError("ellipse axis is the zero vector")
        object.__setattr__(self, "axis", a / np.linalg.norm(a))
        object.__setattr__(self, "centre", np.asarray(self.centre, dtype=float))
        if min(self.semi_axes) <= 0 or not all(math.isfinite(s) for s in self.semi_axes):
            raise RegionError("ellipse semi-axes must be positive")

    @property
    def frame(self) -> np.ndarray:
        """Rows: the two principal directions."""
        a = self.axis
        return np.array([a, [-a[1], a[0]]])

    def local(self, uv):
        return (np.asarray(uv, dtype=float) - self.centre) @ self.frame.T

    def level(self, uv):
        """(x/a)^2 + (y/b)^2 - 1: negative inside, zero on the boundary."""
        q = self.local(uv)
        return (q[..., 0] / self.semi_axes[0]) ** 2 + (q[..., 1] / self.semi_axes[1]) ** 2 - 1.0

    def contains(self, uv, tol=1e-12):
        return self.level(uv) <= tol

    def boundary(self, phi):
        phi = np.asarray(phi, dtype=float)
        q = np.stack([self.semi_axes[0] * np.cos(phi), self.semi_axes[1] * np.sin(phi)], axis=-1)
        return self.centre + q @ self.frame

    def bounding_box(self):
        pts = self.boundary(np.linspace(0, 2 * math.pi, 721))
        return pts.min(axis=0), pts.max(axis=0)

    @property
    def area(self) -> float:
        return math.pi * self.semi_axes[0] * self.semi_axes[1]

    def critical_points(self, x) -> np.ndarray:
        """Every local minimum of the distance from x along the boundary."""
        x = np.asarray(x, dtype=float)
        a, b = self.semi_axes
        p = self.local(x)
        n = 64
        # an irrational phase keeps the symmetric critical points (phi = 0, pi/2, ...) off the nodes
        phis = 0.1234567 + np.linspace(0, 2 * math.pi, n + 1)

        def g(phi):  # derivative of half the squared distance along the boundary
            return (a * np.cos(phi) - p[0]) * (-a * np.sin(phi)) + (b * np.sin(phi) - p[1]) * (b * np.cos(phi))

        from scipy.optimize import brentq  # imported where needed: it costs a third of a second

        vals = g(phis)
        out = []
        for i in range(n):
            glo, ghi = vals[i], vals[i + 1]
            if glo == 0.0:
                out.append(self.boundary(phis[i]))
            elif glo < 0.0 < ghi:  # derivative from - to +: a local minimum of the distance
                out.append(self.boundary(brentq(g, phis[i], phis[i + 1], xtol=1e-15)))
        if not out:  # degenerate (x at the centre of a circle): every boundary point is critical
            out.append(self.boundary(phis[:n]))
        return np.vstack(out).reshape(-1, 2)

    def crossings_with_curve(self, curve_points_fn, span, n=512):
        """Parameters in span where a parametrised curve crosses this ellipse."""
        from scipy.optimize import brentq

        ts = np.linspace(span[0], span[1], n + 1)
        vals = self.level(curve_points_fn(ts))
        out = []
        for i in range(n):
            if vals[i] == 0:
                out.append(ts[i])
            elif vals[i] * vals[i + 1] < 0:
                out.append(brentq(lambda s: float(self.level(curve_points_fn(np.array([s])))[0]), ts[i], ts[i + 1],
                                  xtol=1e-15))
        return out

    def circumscribed(self, k: int) -> "Polygon":
        """The k-gon whose sides touch the ellipse at equally spaced parameter angles."""
        a, b = self.semi_axes
        phis = 2 * math.pi * (np.arange(k) + 0.5) / k
        halfplanes = []
        for phi in phis:  # tangent at (a cos, b sin): x cos/a + y sin/b = 1
            n_loc = np.array([math.cos(phi) / a, math.sin(phi) / b])
            n = n_loc @ self.frame
            halfplanes.append((n, 1.0 + n @ self.centre))
        verts = []
        for i in range(k):
            (n1, c1), (n2, c2) = halfplanes[i], halfplanes[(i + 1) % k]
            verts.append(np.linalg.solve(np.array([n1, n2]), [c1, c2]))
        return Polygon(np.array(verts))


@dataclass(frozen=True)
class Polygon:
    vertices: np.ndarray  # (k, 2), counter-clockwise after construction

    kind = "polygon"

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise RegionError("a polygon needs at least 3 finite vertices [u, v]")
        area2 = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(area2) < 1e-18:
            raise RegionError("polygon has no area")
        if area2 < 0:
            v = v[::-1]
        e = np.roll(v, -1, axis=0) - v
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if np.any(cross < -1e-15):
            raise RegionError("polygon is not convex (split it into convex polygons)")
        object.__setattr__(self, "vertices", v)

    @property
    def halfplanes(self):
        """(normals (k, 2), offsets (k,)): inside is normals @ x <= offsets."""
        v = self.vertices
        e = np.roll(v, -1, axis=0) - v
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        return n, np.einsum("ij,ij->i", n, v)

    def level(self, uv):
        n, c = self.halfplanes
        return np.max(np.asarray(uv, dtype=float) @ n.T - c, axis=-1)

    def contains(self, uv, tol=1e-12):
        return self.level(uv) <= tol

    def bounding_box(self):
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def area(self) -> float:
        v = self.vertices
        return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))

    @property
    def edges(self):
        v = self.vertices
        return list(zip(v, np.roll(v, -1, axis=0)))

    def critical_points(self, x) -> np.ndarray:
        out = []
        for a, b in self.edges:
            d = b - a
            s = float(np.clip((x - a) @ d / (d @ d), 0.0, 1.0))
            out.append(a + s * d)
        return np.array(out + list(self.vertices))


Shape = Ellipse | Polygon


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

    def contains(self, uv, tol=1e-12):
        uv = np.asarray(uv, dtype=float)
        inside = self.base.contains(uv, tol)
        for e in self.exclusions:
            inside = inside & (e.level(uv) >= -tol)
        return inside

    def contains_point(self, x_bone, tol=1e-9) -> bool:
        """A bone-frame point: in the plane (within tol) and inside the region."""
        return abs(float(self.plane.offset(x_bone))) <= tol and bool(self.contains(self.plane.to_plane(x_bone), 1e-12))

    @property
    def area(self) -> float:
        """Base area minus exclusions (exact when exclusions lie inside the base and do not overlap)."""
        return self.base.area - sum(e.area for e in self.exclusions)

    # -- distance --------------------------------------------------------------------------
    def corners(self) -> np.ndarray:
        """Points where two boundary curves of different shapes meet, and polygon vertices."""
        pts = []
        shapes = (self.base,) + tuple(self.exclusions)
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
        for shape in (self.base,) + tuple(self.exclusions):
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

    @cached_property
    def _convex_pieces(self) -> list[Piece]:
        pieces = [Piece(self.base, np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool))]
        for ex in self.exclusions:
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
