"""The closure equations of the knee and Newton's method on them, from the element model.

Pose of the tibia in the femur frame: ``x_femur = p + R x_tibia`` with
``R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma)``; coordinates ``x = (beta, gamma, px, py, pz)``.
"""

from __future__ import annotations

import math

import numpy as np

from anatomy import AclplanError, KneeGeometry

from . import elements as el
from .screws import force_wrench

#: closure residual accepted at a returned pose [m] (1e-12 m = 1e-9 mm)
CLOSURE_TOL = 1e-12


class KinematicsError(AclplanError):
    """The geometry does not assemble, or a flexion angle lies outside the reachable range."""


def rotation(theta: float, beta: float, gamma: float, theta_ref: float = 0.0) -> np.ndarray:
    """R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma)."""
    return el.rotation(el.NUMPY, theta, beta, gamma, theta_ref)


def _angular_rates(theta, beta, theta_ref):
    """(3, 3): rows are the tibia's angular velocity per unit rate of theta, beta, gamma."""
    a = -(theta - theta_ref)
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(beta), math.sin(beta)
    return np.array([[0.0, 0.0, -1.0],  # R = Rz(-theta) ...
                     [ca, sa, 0.0],  # Rz e_x
                     [-sa * cb, ca * cb, sb]])  # Rz Rx e_y


def coordinate_twists(theta, beta, gamma, p, theta_ref=0.0) -> np.ndarray:
    """(6, 6): column j is the tibia's twist (angular; velocity of the origin point) per unit
    rate of coordinate j of (theta, beta, gamma, px, py, pz)."""
    w = _angular_rates(theta, beta, theta_ref)
    out = np.zeros((6, 6))
    out[:3, :3] = w.T
    out[3:, :3] = -el.NUMPY.cross(w, p).T  # v0 = dp - w x p
    out[3:, 3:] = np.eye(3)
    return out


def rotation_and_derivatives(theta, beta, gamma, theta_ref=0.0):
    """R and its partial derivatives with respect to (theta, beta, gamma): dR = [w]x R."""
    r = rotation(theta, beta, gamma, theta_ref)
    w = _angular_rates(theta, beta, theta_ref)
    skew = [np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]]) for v in w]
    return r, tuple(sk @ r for sk in skew)


def angles_from_rotation(r: np.ndarray, theta_ref: float = 0.0) -> tuple[float, float, float]:
    """Inverse of :func:`rotation` (|beta| < 90 deg): (theta, beta, gamma)."""
    beta = math.asin(max(-1.0, min(1.0, r[2, 1])))
    gamma = math.atan2(-r[2, 0], r[2, 2])
    theta = -math.atan2(-r[0, 1], r[1, 1]) + theta_ref
    return theta, beta, gamma


class ElementModel:
    """The stacked element model of a list of elements (numpy), with the knee's theta_ref."""

    def __init__(self, elements, theta_ref: float = 0.0):
        self.elements = tuple(elements)
        self.n = len(self.elements)
        self.groups = el.groups_numpy(self.elements)
        self.work_sign = el.work_signs(self.groups, self.n)
        self.theta_ref = theta_ref

    def rotation(self, theta, beta, gamma):
        return rotation(theta, beta, gamma, self.theta_ref)

    def residual(self, r, p):
        return el.closure(self.groups, r, p, self.n)

    def wrenches(self, r, p) -> np.ndarray:
        """(n, 6) unit wrenches of each element's positive force on the tibia (femur frame)."""
        return force_wrench(*el.lines(self.groups, r, p, self.n))

    def closure(self, theta, x, jacobian=True):
        """Residuals (n,) [m] and their Jacobian (n, 6) wrt (theta, beta, gamma, p).

        The Jacobian is the reciprocal product of each element's unit wrench with the tibia's
        twist per coordinate, dh = -sign ($ . T): for a rotation rate w (with v0 = -w x p) that is
        w . ((x - p) x u), for a translation rate u itself."""
        r = self.rotation(theta, x[0], x[1])
        p = np.asarray(x[2:5], dtype=float)
        res, u, pts = el.evaluate(self.groups, r, p, self.n)
        if not jacobian:
            return res, None
        jac = np.empty((self.n, 6))
        jac[:, :3] = el.NUMPY.cross(pts - p, u) @ _angular_rates(theta, x[0], self.theta_ref).T
        jac[:, 3:] = u
        jac *= -self.work_sign[:, None]
        return res, jac


def element_model(knee: KneeGeometry) -> ElementModel:
    """The knee's stacked element model, built once per knee object."""
    cached = knee.__dict__.get("_element_model")
    if cached is None:
        cached = ElementModel(knee.elements, knee.reference_flexion)
        object.__setattr__(knee, "_element_model", cached)
    return cached


def closure(knee: KneeGeometry, theta: float, x: np.ndarray, jacobian: bool = True):
    """Closure residuals (5,) [m] and, if asked, their Jacobian (5, 6) wrt (theta, x)."""
    return element_model(knee).closure(theta, x, jacobian)


def _newton(knee, theta, x0, tol=CLOSURE_TOL, max_iter=30):
    """Newton's method on the closure at fixed flexion: (x, residual, converged, Jacobian at x)."""
    x = np.array(x0, dtype=float)
    res, jac = closure(knee, theta, x)
    err = float(np.max(np.abs(res)))
    for _ in range(max_iter):
        if err < 1e-3 * tol:
            break
        try:
            step = np.linalg.solve(jac[:, 1:], -res)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(step)):
            break
        x_new = x + step
        res_new, jac_new = closure(knee, theta, x_new)
        err_new = float(np.max(np.abs(res_new)))
        if err < tol and err_new >= err:  # round-off floor reached
            break
        x, res, jac, err = x_new, res_new, jac_new, err_new
    return x, err, err < tol, jac


def newton_fixed_flexion(knee, theta, x0, tol=CLOSURE_TOL, max_iter=30):
    """Newton's method on the closure at fixed flexion.  Returns (x, residual, converged).

    Iterates down to round-off (a thousandth of ``tol``) and accepts below ``tol``.
    """
    return _newton(knee, theta, x0, tol, max_iter)[:3]


