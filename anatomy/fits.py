"""Least-squares shapes through picked surface points: spheres (condyles, concave plateaus),
planes (flat plateaus), ellipses (footprint outlines).  Each returns its RMS residual [m]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AclplanError


class FitError(AclplanError):
    """Points that do not determine the shape (too few, collinear, coplanar for a sphere)."""


@dataclass(frozen=True)
class SphereFit:
    centre: np.ndarray
    radius: float
    rms: float
    n: int


@dataclass(frozen=True)
class PlaneFit:
    point: np.ndarray  # the centroid
    normal: np.ndarray  # unit, sign unspecified
    rms: float
    n: int


@dataclass(frozen=True)
class EllipseFit:
    centre: np.ndarray
    normal: np.ndarray
    axis_long: np.ndarray
    semi_axes: tuple
    rms: float  # of the plane fit [m]


def fit_plane(points, what="plane") -> PlaneFit:
    p = np.asarray(points, float)
    if len(p) < 3:
        raise FitError(f"{what}: {len(p)} points; a plane needs at least 3")
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c)
    if s[1] <= 1e-6 * max(s[0], 1e-300):
        raise FitError(f"{what}: the points are collinear; a plane needs points that span it")
    n = vt[2]
    return PlaneFit(c, n, float(np.sqrt(np.mean(((p - c) @ n) ** 2))), len(p))


def fit_sphere(points, what="sphere") -> SphereFit:
    """Geometric least squares (scipy), started from the algebraic fit |x|^2 = 2 c.x + (r^2 - |c|^2)."""
    from scipy.optimize import least_squares

    p = np.asarray(points, float)
    if len(p) < 4:
        raise FitError(f"{what}: {len(p)} points; a sphere needs at least 4")
    scale = float(np.max(np.linalg.norm(p - p.mean(axis=0), axis=1)))
    if scale <= 0:
        raise FitError(f"{what}: the points coincide")
    _, s, _ = np.linalg.svd(p - p.mean(axis=0))
    if s[2] <= 1e-6 * s[0]:
        raise FitError(f"{what}: the points are coplanar; a sphere needs points off one plane")
    a = np.hstack([2 * p, np.ones((len(p), 1))])
    sol = np.linalg.lstsq(a, np.sum(p * p, axis=1), rcond=None)[0]
    c0 = sol[:3]
    r0 = float(np.sqrt(max(sol[3] + c0 @ c0, 1e-300)))
    res = least_squares(lambda z: np.linalg.norm(p - z[:3], axis=1) - z[3], np.append(c0, r0), x_scale=scale,
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    c, r = res.x[:3], float(abs(res.x[3]))
    return SphereFit(c, r, float(np.sqrt(np.mean((np.linalg.norm(p - c, axis=1) - r) ** 2))), len(p))


def fit_outline(points, what="outline") -> EllipseFit:
    """An ellipse through an outline's points (in their plane): centre = centroid, axes from the second
    moments -- exact for points spread evenly in angle on an ellipse (variance a^2 / 2 along the axis)."""
    p = np.asarray(points, float)
    if len(p) < 5:
        raise FitError(f"{what}: {len(p)} points; an outline needs at least 5")
    plane = fit_plane(p, what)
    d = p - plane.point
    w, v = np.linalg.eigh(np.cov(d.T, bias=True))
    a, b = np.sqrt(2 * max(w[2], 0.0)), np.sqrt(2 * max(w[1], 0.0))
    if b <= 0:
        raise FitError(f"{what}: the outline is degenerate (a line)")
    return EllipseFit(plane.point, plane.normal, v[:, 2], (float(a), float(b)), plane.rms)
