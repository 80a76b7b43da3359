"""The batch's terms of fibres that wrap over a cylinder fixed in the femur (:mod:`planner.model.compliant_kkt`):
the path's length and its first and second derivatives written out by hand, chained through the tibial
insertion x(q) = p + R t.  The tests check them against CasADi's automatic derivatives of the element
model (:func:`planner.model.elements.cylinder_path`) and against differences."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import fibres as law
from .backend import NUMPY
from .elements import cylinder_path


def angle_block(hess, w, rv):
    """Add the second derivatives of w . x (w (M, 3)) to the (beta, gamma) block of hess."""
    hess[:, 0, 0] += np.einsum("mi,mi->m", w, rv[3])
    hess[:, 1, 1] += np.einsum("mi,mi->m", w, rv[5])
    cross = np.einsum("mi,mi->m", w, rv[4])
    hess[:, 0, 1] += cross
    hess[:, 1, 0] += cross


@dataclass(frozen=True)
class _OverObjects:
    """Fibres (nw) that wrap over one kind of object: insertions, law, each object's centre and axes (rows, its
    x, y, z in the frame of the bone it is fixed to)."""

    femur: np.ndarray  # (nw, 3)
    tibia: np.ndarray  # (nw, 3)
    slack: np.ndarray  # (nw,)
    k: np.ndarray  # (nw,)
    centre: np.ndarray  # (nw, 3)
    axes: np.ndarray  # (nw, 3, 3)


@dataclass(frozen=True)
class Wrapped(_OverObjects):
    """The fibres that wrap over a cylinder fixed in the femur (femur frame; the axes' z is the cylinder's axis)."""

    radius: np.ndarray  # (nw,)


def cylinder_path_terms(y, z, radius):
    """Length (M,), gradient (M, 3) and Hessian (M, 3, 3) in y of the shortest path from y to z (M, 3, the
    cylinder's frame) around a cylinder of the given radius (M,), written out by hand (the element model's
    :func:`planner.model.elements.cylinder_path` gives the length; the tests check these against CasADi).

    Wrapped: with s the unrolled horizontal length, t = ds/dy_xy = (a/rho) e_rho + sigma (R/rho) e_psi and
    d2s/dy_xy2 = R^2/(a rho^2) e_rho e_rho' - sigma R/rho^2 (e_rho e_psi' + e_psi e_rho') + a/rho^2 e_psi e_psi',
    v = (s t, dz): grad = v / L, Hessian = (blockdiag(t t' + s d2s, 1) - grad grad') / L.
    Straight: grad = u, Hessian = (I - u u') / L."""
    length, grad = cylinder_path(NUMPY, y, z, radius)
    d = y - z
    straight = np.linalg.norm(d, axis=1)
    rho, rho_z = np.hypot(y[:, 0], y[:, 1]), np.hypot(z[:, 0], z[:, 1])
    a = np.sqrt(np.maximum(rho * rho - radius * radius, 0.0))
    dpsi = np.arctan2(z[:, 0] * y[:, 1] - z[:, 1] * y[:, 0], z[:, 0] * y[:, 0] + z[:, 1] * y[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = (np.abs(dpsi) - np.arccos(np.minimum(radius / rho, 1.0)) - np.arccos(np.minimum(radius / rho_z, 1.0)))
    wrapped = (phi > 0.0) & (rho > radius) & (rho_z > radius)
    u = d / straight[:, None]
    hess = (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / straight[:, None, None]
    if np.any(wrapped):
        w = wrapped
        yw, rw, aw, big_r = y[w], rho[w], a[w], radius[w]
        er = np.column_stack([yw[:, 0] / rw, yw[:, 1] / rw])
        ep = np.column_stack([-er[:, 1], er[:, 0]])
        sigma = np.where(dpsi[w] >= 0.0, 1.0, -1.0)
        t = (aw / rw)[:, None] * er + (sigma * big_r / rw)[:, None] * ep
        lw = length[w]
        s_len = np.sqrt(np.maximum(lw * lw - (yw[:, 2] - z[w, 2]) ** 2, 0.0))
        outer = lambda p, q: p[:, :, None] * q[:, None, :]  # noqa: E731
        d2s = ((big_r ** 2 / (aw * rw * rw))[:, None, None] * outer(er, er)
               - (sigma * big_r / (rw * rw))[:, None, None] * (outer(er, ep) + outer(ep, er))
               + (aw / (rw * rw))[:, None, None] * outer(ep, ep))
        blk = np.zeros((int(w.sum()), 3, 3))
        blk[:, :2, :2] = outer(t, t) + s_len[:, None, None] * d2s
        blk[:, 2, 2] = 1.0
        g = grad[w]
        hess[w] = (blk - outer(g, g)) / lw[:, None, None]
    return length, grad, hess


def _add_fibre(grad, hess, length, gq, hq, slack, k):
    """Add one fibre's energy gradient f dL/dq and Hessian (dF/dL) dL/dq dL/dq' + f d2L/dq2 (Blankevoort's law)."""
    eps = length / slack - 1.0
    f = law.force(eps, k)
    fs = law.stiffness(eps, k) / slack
    grad += f[:, None] * gq
    hess += fs[:, None, None] * gq[:, :, None] * gq[:, None, :] + f[:, None, None] * hq


def wrapped_terms(wr: Wrapped, rot, p, grad, hess):
    """Add the energy's gradient and Hessian of the fibres over femoral cylinders; return their lengths (M, nw)."""
    m, nw = len(p), len(wr.slack)
    lengths = np.empty((m, nw))
    for j in range(nw):
        rv = rot.apply(wr.tibia[j])
        x = p + rv[0]
        ax = wr.axes[j]
        y = (x - wr.centre[j]) @ ax.T
        z = np.broadcast_to(ax @ (wr.femur[j] - wr.centre[j]), (m, 3))
        length, gy, hy = cylinder_path_terms(y, z, np.full(m, wr.radius[j]))
        gx = gy @ ax  # d/dx = A' d/dy
        hx = np.einsum("ki,mkl,lj->mij", ax, hy, ax)
        dx = np.stack([rv[1], rv[2], np.broadcast_to(np.eye(3)[0], (m, 3)), np.broadcast_to(np.eye(3)[1], (m, 3)),
                       np.broadcast_to(np.eye(3)[2], (m, 3))], axis=2)  # (M, 3, 5)
        gq = np.einsum("mi,mik->mk", gx, dx)
        hq = np.einsum("mik,mij,mjl->mkl", dx, hx, dx)
        angle_block(hq, gx, rv)
        _add_fibre(grad, hess, length, gq, hq, wr.slack[j], wr.k[j])
        lengths[:, j] = length
    return lengths


def wrapped_lengths(wr: Wrapped, r, p) -> np.ndarray:
    """The path lengths (M, nw) alone (no derivatives); r (M, 3, 3) the states' rotations."""
    m, nw = len(p), len(wr.slack)
    x = p[:, None, :] + np.swapaxes(r @ wr.tibia.T, 1, 2)  # (M, nw, 3)
    y = np.einsum("wij,mwj->mwi", wr.axes, x - wr.centre[None])
    z = np.broadcast_to(np.einsum("wij,wj->wi", wr.axes, wr.femur - wr.centre)[None], (m, nw, 3))
    length, _ = cylinder_path(NUMPY, y.reshape(-1, 3), z.reshape(-1, 3), np.tile(wr.radius, m))
    return length.reshape(m, nw)


@dataclass(frozen=True)
class Ellipsoids(_OverObjects):
    """The fibres that wrap over an ellipsoid fixed in the tibia (tibia frame)."""

    semi: np.ndarray  # (nw, 3)


def _object_coordinates(el: Ellipsoids, j, rot, p):
    """The femoral insertion in ellipsoid j's frame, y_i = (R a_i) . (f - p) - a_i . c, and R a_i with its
    derivatives (a_i the ellipsoid's axis rows, tibia frame)."""
    w = el.femur[j][None] - p
    ra = [rot.apply(el.axes[j][i]) for i in range(3)]
    y = np.column_stack([np.einsum("mi,mi->m", ra[i][0], w) - el.axes[j][i] @ el.centre[j] for i in range(3)])
    return y, ra, w


def ellipsoid_terms(el: Ellipsoids, rot, p, grad, hess):
    """Add the energy's gradient and Hessian of the fibres over tibial ellipsoids; return their lengths (M, nw).
    The path's derivatives in the femoral insertion's ellipsoid coordinates y come from
    :func:`planner.model.ellipsoid_wrap.path_terms`; y's own derivatives in q = (beta, gamma, p) by hand."""
    from .ellipsoid_wrap import path_terms

    m, nw = len(p), len(el.slack)
    coords = [_object_coordinates(el, j, rot, p) for j in range(nw)]
    a = np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)
    # every strand at every state in one evaluation (rows strand-major)
    length, gy, hy = path_terms(np.repeat(a, m, axis=0), np.concatenate([c[0] for c in coords]),
                                np.repeat(el.semi, m, axis=0), hessian=True)
    lengths = length.reshape(nw, m).T
    for j, (_, ra, w) in enumerate(coords):
        rows = slice(j * m, (j + 1) * m)
        g, h = gy[rows], hy[rows]
        jac = np.zeros((m, 3, 5))
        for i in range(3):
            jac[:, i, 0] = np.einsum("mi,mi->m", ra[i][1], w)
            jac[:, i, 1] = np.einsum("mi,mi->m", ra[i][2], w)
            jac[:, i, 2:5] = -ra[i][0]
        gq = np.einsum("mi,mik->mk", g, jac)
        hq = np.einsum("mik,mij,mjl->mkl", jac, h, jac)
        for i in range(3):
            gi = g[:, i:i + 1]
            angle_block(hq, gi * w, ra[i])
            hq[:, 0, 2:5] -= gi * ra[i][1]
            hq[:, 2:5, 0] -= gi * ra[i][1]
            hq[:, 1, 2:5] -= gi * ra[i][2]
            hq[:, 2:5, 1] -= gi * ra[i][2]
        _add_fibre(grad, hess, lengths[:, j], gq, hq, el.slack[j], el.k[j])
    return lengths


def ellipsoid_lengths(el: Ellipsoids, r, p) -> np.ndarray:
    """The path lengths (M, nw) alone; r (M, 3, 3) the states' rotations."""
    from .ellipsoid_wrap import path_lengths

    m, nw = len(p), len(el.slack)
    xt = np.einsum("mji,mwj->mwi", r, el.femur[None] - p[:, None, :])  # the femoral insertions, tibia frame
    y = np.einsum("wij,mwj->mwi", el.axes, xt - el.centre[None])
    a = np.broadcast_to(np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)[None], (m, nw, 3))
    return path_lengths(a.reshape(-1, 3), y.reshape(-1, 3), np.tile(el.semi, (m, 1))).reshape(m, nw)


def groups_of(fixed) -> list:
    """The batch's wrapped groups (cylinders, then ellipsoids), those present."""
    return [g for g in (fixed.wrapped, getattr(fixed, "ellipsoids", None)) if g is not None]


def all_terms(fixed, rot, p, grad, hess) -> np.ndarray:
    """Every wrapped fibre's energy terms added; their lengths (M, nw) in (cylinders, ellipsoids) order."""
    parts = [np.zeros((len(p), 0))]
    if fixed.wrapped is not None:
        parts.append(wrapped_terms(fixed.wrapped, rot, p, grad, hess))
    if fixed.ellipsoids is not None:
        parts.append(ellipsoid_terms(fixed.ellipsoids, rot, p, grad, hess))
    return np.hstack(parts)


def all_lengths(fixed, r, p) -> np.ndarray:
    parts = [np.zeros((len(p), 0))]
    if fixed.wrapped is not None:
        parts.append(wrapped_lengths(fixed.wrapped, r, p))
    if fixed.ellipsoids is not None:
        parts.append(ellipsoid_lengths(fixed.ellipsoids, r, p))
    return np.hstack(parts)
