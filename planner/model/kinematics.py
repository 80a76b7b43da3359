"""Kinematics of the one-degree-of-freedom knee mechanism.

Pose of the tibia in the femur frame: ``x_femur = p + R x_tibia`` with
``R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma)`` (Grood-Suntay, ZXY mobile): theta flexion
(positive = flexed) about the femoral Z axis, beta ab/adduction about the floating axis,
gamma internal/external rotation about the tibial Y axis.  ``theta_ref`` is the data set's
reference flexion, at which the tibia frame was laid on the femur frame (0 for the bundled
knees).

For each imposed flexion the five closure equations (one per ligament or contact) fix the
five other coordinates ``x = (beta, gamma, px, py, pz)``.  The motion is traced once by
pseudo-arclength continuation, which finds the mechanism's limits (turning points, where
the closure Jacobian with respect to x is singular); poses at requested angles are then
corrected by Newton from the traced branch, so they never jump to another branch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anatomy import KneeGeometry

from .closure import (CLOSURE_TOL, ElementModel, KinematicsError, _newton, angles_from_rotation, closure,  # noqa: F401
                      coordinate_twists, element_model, newton_fixed_flexion, rotation, rotation_and_derivatives)

__all__ = ["CLOSURE_TOL", "ElementModel", "KinematicsError", "KneeMotion", "MotionBranch", "Pose", "angles_from_rotation",
           "assemble_reference", "closure", "coordinate_twists", "element_model", "newton_fixed_flexion", "rotation",
           "rotation_and_derivatives"]


def _interpolate(thetas, xs, th):
    """Quadratic interpolation of the traced samples at th (a Newton guess)."""
    k = int(np.clip(np.searchsorted(thetas, th), 1, len(thetas) - 1))
    idx = [k - 1, k, k + 1] if k + 1 < len(thetas) else [k - 2, k - 1, k]
    if idx[0] < 0:
        return xs[0] + (xs[1] - xs[0]) * (th - thetas[0]) / (thetas[1] - thetas[0]) if len(thetas) > 1 else xs[0]
    t0, t1, t2 = thetas[idx]
    w0 = (th - t1) * (th - t2) / ((t0 - t1) * (t0 - t2))
    w1 = (th - t0) * (th - t2) / ((t1 - t0) * (t1 - t2))
    w2 = (th - t0) * (th - t1) / ((t2 - t0) * (t2 - t1))
    return w0 * xs[idx[0]] + w1 * xs[idx[1]] + w2 * xs[idx[2]]


@dataclass(frozen=True)
class Pose:
    """Pose of the tibia in the femur frame at one flexion angle."""

    flexion: float  # theta [rad]
    beta: float
    gamma: float
    p: np.ndarray  # [m]
    R: np.ndarray
    closure_residual: float  # max |closure| [m]

    @property
    def coordinates(self) -> np.ndarray:
        return np.array([self.beta, self.gamma, *self.p])

    def tibia2femur(self, x_tibia) -> np.ndarray:
        return self.p + np.asarray(x_tibia) @ self.R.T


@dataclass
class MotionBranch:
    """The traced motion: flexion-monotone samples and the reachable range [rad]."""

    theta: np.ndarray
    x: np.ndarray  # (n, 5)
    det_sign: float  # sign of det(dH/dx) along the branch
    lower: float
    upper: float
    lower_kind: str  # "turning point" | "search bound" | "continuation failure"
    upper_kind: str
    reference_x: np.ndarray = field(default=None)

    def range_text(self) -> str:
        def end(v, kind):
            return f"{math.degrees(v):.2f} deg ({kind})"
        return f"[{end(self.lower, self.lower_kind)}, {end(self.upper, self.upper_kind)}]"


def assemble_reference(knee: KneeGeometry) -> np.ndarray:
    """Pose coordinates x at the reference flexion (the listed pose if it assembles)."""
    theta = knee.reference_flexion
    x, err, ok = newton_fixed_flexion(knee, theta, np.zeros(5))
    if ok and abs(x[0]) < 1.0 and abs(x[1]) < 1.0:
        return x
    from scipy.optimize import least_squares

    sol = least_squares(lambda z: closure(knee, theta, z, False)[0], np.zeros(5),
                        jac=lambda z: closure(knee, theta, z)[1][:, 1:], xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, max_nfev=200)
    x, err, ok = newton_fixed_flexion(knee, theta, sol.x)
    if not ok:
        res = closure(knee, theta, sol.x, False)[0]
        worst = int(np.argmax(np.abs(res)))
        raise KinematicsError(
            f"knee '{knee.name}' does not assemble at the reference flexion "
            f"{math.degrees(theta):g} deg: closure of '{knee.elements[worst].name}' is off by "
            f"{res[worst] * 1e3:.3g} mm at the best pose")
    return x


class KneeMotion:
    """Passive motion of a knee: traced once, then poses on demand."""

    def __init__(self, knee: KneeGeometry, search_deg=(-60.0, 180.0), max_step_deg: float = 4.0,
                 start: tuple[float, np.ndarray] | None = None):
        """``start`` = (theta, x): a known assembled pose to trace from, instead of assembling
        the knee at its reference flexion (e.g. a reconstructed knee at the graft's fixation angle)."""
        self.knee = knee
        self.start = start
        self.search = (math.radians(search_deg[0]), math.radians(search_deg[1]))
        self.max_step = math.radians(max_step_deg)
        self.scale = np.array([1.0, 1.0, 1.0] + [1.0 / knee.characteristic_length] * 3)
        self._branch: MotionBranch | None = None

    # -- tracing ---------------------------------------------------------------------------
    def _h(self, y):
        """Residual and Jacobian in scaled coordinates y = (theta, beta, gamma, p / Lc)."""
        z = y / self.scale
        res, jac = closure(self.knee, z[0], z[1:])
        return res, jac / self.scale

    @staticmethod
    def _tangent(jac, previous=None, direction=1.0):
        _, _, vt = np.linalg.svd(jac)
        t = vt[-1]
        if previous is not None:
            return t if t @ previous > 0 else -t
        return t if t[0] * direction > 0 else -t

    def _correct(self, y_pred, t, max_iter=10):
        y = y_pred.copy()
        for it in range(max_iter):
            res, jac = self._h(y)
            g = np.concatenate([res, [t @ (y - y_pred)]])
            if np.max(np.abs(res)) < CLOSURE_TOL and abs(g[-1]) < 1e-12:
                return y, it
            try:
                y = y - np.linalg.solve(np.vstack([jac, t]), g)
            except np.linalg.LinAlgError:
                return None, it
            if not np.all(np.isfinite(y)):
                return None, it
        res, _ = self._h(y)
        return (y, max_iter) if np.max(np.abs(res)) < CLOSURE_TOL else (None, max_iter)

    def _trace(self, y0, direction):
        """Trace from y0 with flexion increasing (direction=+1) or decreasing (-1)."""
        bound = self.search[1] if direction > 0 else self.search[0]
        res, jac = self._h(y0)
        t = self._tangent(jac, direction=direction)
        ys = [y0]
        h = 0.5 * self.max_step
        h_min = 1e-7
        while True:
            y = ys[-1]
            y_new, its = self._correct(y + h * t, t)
            if y_new is None or (y_new[0] - y[0]) * direction <= 0 and t[0] * direction > 0.2:
                h *= 0.5
                if h < h_min:
                    return ys, y[0], "continuation failure"
                continue
            _, jac_new = self._h(y_new)
            t_new = self._tangent(jac_new, previous=t)
            if t_new[0] * direction <= 0:  # passed a turning point: locate it by bisection
                return ys, self._locate_turn(y, t, h, direction), "turning point"
            if (y_new[0] - bound) * direction >= 0:
                y_end, _ = self._correct_at(bound, y, y_new)
                if y_end is not None:
                    ys.append(y_end)
                return ys, bound, "search bound"
            if abs(y_new[0] - y[0]) > 1.5 * self.max_step:
                h *= 0.5
                continue
            ys.append(y_new)
            t = t_new
            h = min(h * (1.5 if its <= 3 else 1.0), self.max_step)

    def _correct_at(self, theta, y_a, y_b):
        frac = (theta - y_a[0]) / (y_b[0] - y_a[0])
        guess = (y_a + frac * (y_b - y_a)) / self.scale
        x, err, ok = newton_fixed_flexion(self.knee, theta, guess[1:])
        return (np.concatenate([[theta], x]) * self.scale, err) if ok else (None, err)

    def _locate_turn(self, y, t, h, direction):
        lo, hi = 0.0, h
        best = y[0]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            y_mid, _ = self._correct(y + mid * t, t)
            if y_mid is None:
                hi = mid
                continue
            _, jac = self._h(y_mid)
            t_mid = self._tangent(jac, previous=t)
            if t_mid[0] * direction > 0:
                lo = mid
                best = y_mid[0]
            else:
                hi = mid
            if hi - lo < 1e-10:
                break
        return best

    @property
    def branch(self) -> MotionBranch:
        if self._branch is None:
            if self.start is None:
                theta0, x0 = self.knee.reference_flexion, assemble_reference(self.knee)
            else:
                theta0 = float(self.start[0])
                x0, err, ok = newton_fixed_flexion(self.knee, theta0, self.start[1])
                if not ok:
                    raise KinematicsError(f"knee '{self.knee.name}' does not assemble at the given start "
                                          f"pose ({math.degrees(theta0):g} deg): residual {err * 1e3:.3g} mm")
            y0 = np.concatenate([[theta0], x0]) * self.scale
            up, upper, upper_kind = self._trace(y0, +1.0)
            down, lower, lower_kind = self._trace(y0, -1.0)
            ys = np.array(down[::-1] + up[1:]) / self.scale
            _, jac = closure(self.knee, theta0, x0)
            self._branch = MotionBranch(ys[:, 0], ys[:, 1:], float(np.sign(np.linalg.det(jac[:, 1:]))),
                                        lower, upper, lower_kind, upper_kind, x0)
        return self._branch

    @property
    def reachable_range(self) -> tuple[float, float]:
        b = self.branch
        return b.lower, b.upper

    # -- poses -----------------------------------------------------------------------------
    def check_reachable(self, thetas) -> None:
        b = self.branch
        for th in np.atleast_1d(thetas):
            if not np.isfinite(th):
                raise KinematicsError("flexion angle is not a finite number")
            if th < b.lower - 1e-12 or th > b.upper + 1e-12:
                raise KinematicsError(
                    f"flexion {math.degrees(th):g} deg is outside the reachable range of knee "
                    f"'{self.knee.name}': {b.range_text()}")

    def pose(self, theta: float) -> Pose:
        return self.poses([theta])[0]

    def poses(self, thetas) -> list[Pose]:
        """Poses at the given flexion angles [rad], each on the traced branch."""
        self.check_reachable(thetas)
        b = self.branch
        out = []
        for th in np.atleast_1d(np.asarray(thetas, dtype=float)):
            th = float(min(max(th, b.lower), b.upper))
            x, err, ok, jac = _newton(self.knee, th, _interpolate(b.theta, b.x, th))
            if ok:
                ok = np.sign(np.linalg.det(jac[:, 1:])) == b.det_sign or self._near_limit(th)
            if not ok:
                x, err, ok = self._march(th)
            if not ok:
                raise KinematicsError(
                    f"no pose found at flexion {math.degrees(th):g} deg of knee '{self.knee.name}' "
                    f"(closure residual {err * 1e3:.3g} mm); the reachable range is {b.range_text()}")
            r = rotation(th, x[0], x[1], self.knee.reference_flexion)
            out.append(Pose(th, float(x[0]), float(x[1]), x[2:5].copy(), r, err))
        return out

    def _near_limit(self, th):
        b = self.branch
        return min(abs(th - b.lower), abs(th - b.upper)) < 1e-6

    def _march(self, th):
        """Fallback: small natural-parameter steps with a secant predictor from the nearest sample."""
        b = self.branch
        k = int(np.argmin(np.abs(b.theta - th)))
        thetas = np.linspace(b.theta[k], th, 50)
        x_prev, x = None, b.x[k].copy()
        err, ok = 0.0, True
        for a_prev, a in zip(thetas[:-1], thetas[1:]):
            guess = x if x_prev is None else x + (x - x_prev)
            x_new, err, ok = newton_fixed_flexion(self.knee, a, guess)
            if not ok:
                return x, err, False
            x_prev, x = x, x_new
        return x, err, ok
