"""The shapes of a region's outline in its plane: ellipses, and simple polygons (convex or not) with
their convex parts.

A region drawn by hand -- a closed curve in 3D Slicer, a list of vertices -- is any simple polygon:
its outline must not cross itself (such an outline is refused, naming the two edges that cross),
but it need not be convex.  What needs convexity (the half-planes of a piece, the IPOPT constraints)
works on the polygon's convex parts: an ear-clipping triangulation whose diagonals are then removed
wherever the two polygons they separate merge into a convex one (Hertel and Mehlhorn, 1983: at most
four times the fewest convex parts).  The parts tile the polygon exactly.

Membership and distance are exact for any simple polygon: the even-odd rule, and the distance to
the nearest edge.  An ellipse's critical points of the distance and its crossings with other curves
are bracketed on a dense set of angles and refined by bisection to machine precision (numpy only:
scipy.optimize costs a third of a second to import).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from anatomy import AclplanError


class RegionError(AclplanError):
    pass


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _crossing_edges(v) -> tuple[int, int, np.ndarray] | None:
    """The first pair of non-adjacent edges (i, j) of the closed outline v that meet, and where."""
    k = len(v)
    a, b = v, np.roll(v, -1, axis=0)
    for i in range(k):
        j = np.arange(i + 2, k)
        if i == 0:
            j = j[j != k - 1]  # edge k-1 shares vertex 0 with edge 0
        if not len(j):
            continue
        p, r = a[i], b[i] - a[i]
        q, s = a[j], b[j] - a[j]
        den = _cross2(r, s)
        qp = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t, u = _cross2(qp, s) / den, _cross2(qp, r) / den
        hit = (np.abs(den) > 1e-30) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        # collinear overlapping edges also cross
        scale = max(float(np.linalg.norm(r)), 1e-30)
        coll = (np.abs(den) <= 1e-30) & (np.abs(_cross2(qp, r)) / scale < 1e-12 * scale)
        if np.any(coll):
            proj = lambda x: (x - p) @ r / (r @ r)  # noqa: E731
            lo, hi = np.minimum(proj(q), proj(q + s)), np.maximum(proj(q), proj(q + s))
            coll &= (hi >= 0) & (lo <= 1)
        bad = np.flatnonzero(hit | coll)
        if len(bad):
            jj = int(j[bad[0]])
            where = p + (t[bad[0]] if hit[bad[0]] else 0.0) * r
            return i, jj, where
    return None


def _is_convex_chain(v, tol) -> bool:
    e = np.roll(v, -1, axis=0) - v
    return bool(np.all(_cross2(e, np.roll(e, -1, axis=0)) >= -tol))


def _inside_triangle(pts, a, b, c) -> np.ndarray:
    """Points strictly inside, or on the edges of, the counter-clockwise triangle abc."""
    d1, d2, d3 = _cross2(b - a, pts - a), _cross2(c - b, pts - b), _cross2(a - c, pts - c)
    return (d1 >= 0) & (d2 >= 0) & (d3 >= 0)


def triangulate(v) -> list[tuple[int, int, int]]:
    """Ear clipping of a simple counter-clockwise polygon (vertex indices of each triangle)."""
    idx = list(range(len(v)))
    tris = []
    guard = 0
    while len(idx) > 3 and guard < 10 * len(v) ** 2:
        guard += 1
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = v[i0], v[i1], v[i2]
            if _cross2(b - a, c - b) <= 0:
                continue  # reflex or flat: not an ear
            others = [i for i in idx if i not in (i0, i1, i2)]
            if others and np.any(_inside_triangle(v[others], a, b, c)):
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
        else:  # only flat corners left: drop one and go on
            flat = [k for k in range(len(idx)) if abs(_cross2(v[idx[k]] - v[idx[k - 1]], v[idx[(k + 1) % len(idx)]] - v[idx[k]])) < 1e-30]
            if not flat:
                raise RegionError("the outline could not be cut into convex parts (is it simple?)")
            idx.pop(flat[0])
    tris.append(tuple(idx))
    return tris


def _merge(p1, p2):
    """The union of two index cycles that share one edge, or None."""
    n1 = len(p1)
    for k in range(n1):
        a, b = p1[k], p1[(k + 1) % n1]
        if a in p2 and b in p2:
            j = p2.index(b)
            if p2[(j + 1) % len(p2)] == a:
                rest1 = [p1[(k + 1 + m) % n1] for m in range(n1)]  # starts at b, ends at a
                rest2 = [p2[(j + 1 + m) % len(p2)] for m in range(len(p2))]  # starts at a, ends at b
                return rest1[:-1] + rest2[:-1]
    return None


def convex_parts(v, tol) -> list[np.ndarray]:
    """Hertel-Mehlhorn: triangles merged across their diagonals while the union stays convex."""
    parts = [list(t) for t in triangulate(v)]
    merged = True
    while merged:
        merged = False
        for i in range(len(parts)):
            for j in range(i + 1, len(parts)):
                m = _merge(parts[i], parts[j])
                if m is not None and _is_convex_chain(v[m], tol):
                    parts[i] = m
                    parts.pop(j)
                    merged = True
                    break
            if merged:
                break
    return [v[p] for p in parts]


def point_in_polygon(v, uv) -> np.ndarray:
    """Even-odd rule for points (..., 2)."""
    uv = np.asarray(uv, dtype=float)
    x, y = uv[..., 0][..., None], uv[..., 1][..., None]
    a, b = v, np.roll(v, -1, axis=0)
    straddle = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.sum(straddle & (x < xc), axis=-1) % 2 == 1


def edge_distance(v, uv) -> np.ndarray:
    """Distance from points (..., 2) to the nearest edge of the closed outline v."""
    uv = np.asarray(uv, dtype=float)
    a, ab = v, np.roll(v, -1, axis=0) - v
    d = uv[..., None, :] - a
    s = np.clip(np.einsum("...ki,ki->...k", d, ab) / np.einsum("ki,ki->k", ab, ab), 0.0, 1.0)
    return np.min(np.linalg.norm(d - s[..., None] * ab, axis=-1), axis=-1)


@dataclass(frozen=True)
class Polygon:
    """A simple polygon, counter-clockwise after construction; ``convex`` says which kind."""

    vertices: np.ndarray  # (k, 2)

    kind = "polygon"

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
            raise RegionError("a polygon needs at least 3 finite vertices [u, v]")
        keep = np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > 1e-12  # repeated vertices (a closed list)
        v = v[keep] if np.sum(keep) >= 3 else v
        hit = _crossing_edges(v)
        if hit is not None:
            i, j, where = hit
            k = len(v)
            raise RegionError(f"the outline crosses itself: edge {i + 1}-{(i + 1) % k + 1} meets edge {j + 1}-{(j + 1) % k + 1} "
                              f"near (u, v) = ({where[0] * 1e3:.2f}, {where[1] * 1e3:.2f}) mm; a region's outline must not cross "
                              "itself (redraw it without the loop)")
        area2 = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(area2) < 1e-18:
            raise RegionError("polygon has no area")
        if area2 < 0:
            v = v[::-1]
        object.__setattr__(self, "vertices", v)

    @cached_property
    def _tol(self) -> float:
        span = float(np.max(np.ptp(self.vertices, axis=0)))
        return 1e-12 * span * span

    @cached_property
    def convex(self) -> bool:
        return _is_convex_chain(self.vertices, self._tol)

    @cached_property
    def parts(self) -> tuple["Polygon", ...]:
        """Convex polygons that tile this one (itself when convex)."""
        if self.convex:
            return (self,)
        return tuple(Polygon(p) for p in convex_parts(self.vertices, self._tol))

    @property
    def halfplanes(self):
        """(normals (k, 2), offsets (k,)): inside is normals @ x <= offsets (convex polygons only)."""
        if not self.convex:
            raise RegionError("a non-convex polygon has no half-plane form (use its convex parts)")
        v = self.vertices
        e = np.roll(v, -1, axis=0) - v
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        return n, np.einsum("ij,ij->i", n, v)

    def signed_distance(self, uv) -> np.ndarray:
        """Distance to the outline, negative inside (exact for any simple polygon)."""
        d = edge_distance(self.vertices, uv)
        return np.where(point_in_polygon(self.vertices, uv), -d, d)

    def level(self, uv):
        """Negative inside, zero on the outline: the half-planes' maximum when convex, else the signed distance."""
        if self.convex:
            n, c = self.halfplanes
            return np.max(np.asarray(uv, dtype=float) @ n.T - c, axis=-1)
        return self.signed_distance(uv)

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


def bisect(fun, lo, hi, iterations=64) -> np.ndarray:
    """Roots of fun in the brackets [lo, hi] (arrays; fun changes sign in each), all at once."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    flo = fun(lo)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        fm = fun(mid)
        left = np.sign(fm) == np.sign(flo)
        lo, flo = np.where(left, mid, lo), np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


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

        vals = g(phis)
        out = [self.boundary(phis[:n][vals[:n] == 0.0])]
        up = np.flatnonzero((vals[:n] < 0.0) & (vals[1:] > 0.0))  # derivative from - to +: a local minimum
        if len(up):
            out.append(self.boundary(bisect(g, phis[up], phis[up + 1])))
        out = [o for o in out if len(o)]
        if not out:  # degenerate (x at the centre of a circle): every boundary point is critical
            out.append(self.boundary(phis[:n]))
        return np.vstack(out).reshape(-1, 2)

    def crossings_with_curve(self, curve_points_fn, span, n=512):
        """Parameters in span where a parametrised curve crosses this ellipse."""
        ts = np.linspace(span[0], span[1], n + 1)
        vals = self.level(curve_points_fn(ts))
        out = list(ts[:n][vals[:n] == 0])
        cross = np.flatnonzero(vals[:n] * vals[1:] < 0)
        if len(cross):
            out += list(bisect(lambda s: self.level(curve_points_fn(s)), ts[cross], ts[cross + 1]))
        return sorted(out)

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


