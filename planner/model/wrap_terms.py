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
class Wrapped:
    """The fibres that wrap over a cylinder fixed in the femur (nw): insertions, law, the cylinder (femur frame)."""

    femur: np.ndarray  # (nw, 3)
    tibia: np.ndarray  # (nw, 3)
    slack: np.ndarray  # (nw,)
    k: np.ndarray  # (nw,)
    centre: np.ndarray  # (nw, 3)
    axes: np.ndarray  # (nw, 3, 3): rows, the cylinder's x, y, z (its axis) in the femur frame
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
        eps = length / wr.slack[j] - 1.0
        f = law.force(eps, wr.k[j])
        fs = law.stiffness(eps, wr.k[j]) / wr.slack[j]
        grad += f[:, None] * gq
        hess += fs[:, None, None] * gq[:, :, None] * gq[:, None, :] + f[:, None, None] * hq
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
