"""Tunnels as apertures: a tunnel of radius r centred at c lies in the allowed region and clear of
every excluded area exactly when c is at least r inside the region's outline and its clips and at
least r outside each exclusion.  For ellipses that is the signed distance to the boundary, for
convex polygons and clips the half-planes moved in by r; inside a non-convex outline, c in the
piece's convex part and at least r from every edge; outside a polygon: a side's half-plane (a
convex piece of the region) and at least r from every edge.

Distance to an ellipse (semi-axes e0 >= e1; the point folded into the first quadrant, y): the
nearest boundary point is x_i = e_i^2 y_i / (t + e_i^2), t the largest root of
F(t) = sum (e_i y_i / (t + e_i^2))^2 - 1, which is convex and decreasing on t > -e1^2; Newton from
t0 = -e1^2 + e1 y1 (where F >= 0, Eberly's lower bracket) climbs to it monotonically: on a convex
decreasing function each tangent step from the left stops short of the root.  t < 0 inside, t > 0 outside.  The same iteration runs in numpy (batches) and as a CasADi
rootfinder (IPOPT, derivatives by the implicit function theorem).
"""

from __future__ import annotations

import numpy as np

from .shapes import Ellipse, Polygon

#: points on the major axis are moved this far off it [m] (the distance is even in y1: no bias)
EPS = 1e-9


def _folded(e: Ellipse, q0, q1, sqrt, fabs):
    a, b = e.semi_axes
    if a >= b:
        return a, b, fabs(q0), sqrt(q1 * q1 + EPS * EPS)
    return b, a, fabs(q1), sqrt(q0 * q0 + EPS * EPS)


def ellipse_signed_distance(e: Ellipse, uv, iterations=200) -> np.ndarray:
    """Signed distance [m] from uv (..., 2) to the ellipse's boundary: negative inside."""
    q = e.local(np.atleast_2d(uv))
    e0, e1, y0, y1 = _folded(e, q[:, 0], q[:, 1], np.sqrt, np.abs)
    t = -e1 * e1 + e1 * y1
    for _ in range(iterations):
        r0, r1 = e0 * y0 / (t + e0 * e0), e1 * y1 / (t + e1 * e1)
        f = r0 * r0 + r1 * r1 - 1.0
        df = -2.0 * (r0 * r0 / (t + e0 * e0) + r1 * r1 / (t + e1 * e1))
        step = f / df
        t = t - step
        if np.all(np.abs(step) <= 1e-15 * (1.0 + np.abs(t))):
            break
    x0, x1 = e0 * e0 * y0 / (t + e0 * e0), e1 * e1 * y1 / (t + e1 * e1)
    return np.sign(t) * np.hypot(y0 - x0, y1 - x1)


def signed_distance(shape, uv) -> np.ndarray:
    """Signed distance [m] to the shape's outline: negative inside (any simple polygon, or an ellipse)."""
    uv = np.atleast_2d(uv)
    return ellipse_signed_distance(shape, uv) if isinstance(shape, Ellipse) else shape.signed_distance(uv)


def fits(region, uv, radius, tol=0.0) -> np.ndarray:
    """Whether a tunnel of ``radius`` centred at each uv lies in the region (inside its outline and its
    clips), clear of its exclusions."""
    uv = np.atleast_2d(uv)
    ok = (signed_distance(region.base, uv) <= -radius + tol) & (region.clip_level(uv) <= -radius + tol)
    for ex in region.exclusions:
        ok &= signed_distance(ex, uv) >= radius - tol
    return ok


def _edge_distances(ca, outline: Polygon, uv, radius) -> list:
    """r^2 - (squared distance to each edge) <= 0: at least r from every edge of the outline (C1)."""
    g = []
    for a, b in outline.edges:
        ab = b - a
        s = ca.fmin(ca.fmax(ca.dot(ca.DM(ab), uv - ca.DM(a)) / float(ab @ ab), 0.0), 1.0)
        g.append(radius * radius - ca.sumsqr(uv - ca.DM(a) - s * ca.DM(ab)))
    return g


def _ellipse_expr(ca, e: Ellipse, uv):
    """CasADi signed distance of the symbolic point uv (2 x 1) to the ellipse's boundary."""
    q = ca.mtimes(ca.DM(e.frame), uv - ca.DM(e.centre))
    e0, e1, y0, y1 = _folded(e, q[0], q[1], ca.sqrt, ca.fabs)
    t, y = ca.MX.sym("t"), ca.MX.sym("y", 2)
    resid = (e0 * y[0] / (t + e0 * e0)) ** 2 + (e1 * y[1] / (t + e1 * e1)) ** 2 - 1.0
    rf = ca.rootfinder("ellipse_distance_t", "newton", ca.Function("F", [t, y], [resid]),
                       {"abstol": 1e-14, "max_iter": 200, "error_on_fail": False})
    t0 = -e1 * e1 + e1 * y1
    ts = rf(t0, ca.vertcat(y0, y1))
    x0, x1 = e0 * e0 * y0 / (ts + e0 * e0), e1 * e1 * y1 / (ts + e1 * e1)
    d = ca.sqrt((y0 - x0) ** 2 + (y1 - x1) ** 2)
    return ca.if_else(ts < 0, -d, d)


def constraints(ca, region, uv, radius, piece=None) -> list:
    """g(uv) <= 0 expressions: a tunnel of ``radius`` at uv lies in the region, clear of its exclusions
    (exact; a polygon exclusion through the piece's cut and the distances to its edges)."""
    g = []
    base = region.base
    if isinstance(base, Ellipse):
        g.append(_ellipse_expr(ca, base, uv) + radius)
    elif base.convex:
        n, c = base.halfplanes
        g += [ca.dot(ca.DM(n[i]), uv) - (c[i] - radius) for i in range(len(c))]
    else:  # a non-convex outline: the centre in the piece's convex part, at least r from every edge
        n, c = piece.base.halfplanes
        g += [ca.dot(ca.DM(n[i]), uv) - c[i] for i in range(len(c))] + _edge_distances(ca, base, uv, radius)
    g += [ca.dot(ca.DM(clip.normal), uv) - (clip.offset - radius) for clip in region.clips]
    for ex in region.exclusions:
        if isinstance(ex, Ellipse):
            g.append(radius - _ellipse_expr(ca, ex, uv))
        else:  # at least r from every edge (the piece's cut below keeps uv outside): C1 squared distances
            g += _edge_distances(ca, ex, uv, radius)
    if piece is not None:
        for n_i, c_i, exact in zip(piece.normals, piece.offsets, piece.exact):
            if exact:  # outside a side of a polygon exclusion (n.x <= c, the side's outward normal -n)
                g.append(ca.dot(ca.DM(n_i), uv) - c_i)
    return g
