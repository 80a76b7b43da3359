"""Batch native mode: graft force and length of many insertion pairs by screw reciprocity.

At each intact pose the twist W reciprocal to the four other elements and to Mz is fixed, so
projecting the tibia's equilibrium on W leaves  F_graft ($_graft . W) + Fx ($_Fx . W) = 0.
With d = f - (p + R t) and W = (w; v0),  $_graft . W = d . (v0 + w x (p + R t)) / |d|,  and
both that numerator and |d|^2 are quadratic polynomials in (t, f) with 17 monomials (the
t^T [R^T w]_x t term vanishes): a batch of pairs is two matrix products per angle grid.
"""

from __future__ import annotations

import numpy as np

from anatomy import KneeGeometry

from ..model.kinematics import Pose
from ..model.mechanism import DrawerLoad, element_wrenches, load_wrenches
from ..model.screws import force_part, moment_part
from .exact import REPLACED


N_MONOMIALS = 17


def pair_monomials(t: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(N, 17): 1, f (3), t (3), f_i t_j (9, row-major), |f|^2 + |t|^2."""
    t = np.atleast_2d(t)
    f = np.atleast_2d(f)
    n = t.shape[0]
    out = np.empty((n, N_MONOMIALS))
    out[:, 0] = 1.0
    out[:, 1:4] = f
    out[:, 4:7] = t
    out[:, 7:16] = (f[:, :, None] * t[:, None, :]).reshape(n, 9)
    out[:, 16] = np.einsum("ij,ij->i", f, f) + np.einsum("ij,ij->i", t, t)
    return out


def distance_coefficients(r: np.ndarray, p: np.ndarray) -> np.ndarray:
    """|f - p - R t|^2 in the monomial basis."""
    c = np.zeros(N_MONOMIALS)
    c[0] = p @ p
    c[1:4] = -2.0 * p
    c[4:7] = 2.0 * r.T @ p
    c[7:16] = -2.0 * r.reshape(9)
    c[16] = 1.0
    return c


def numerator_coefficients(r: np.ndarray, p: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(f - p - R t) . (v0 + w x (p + R t)) in the monomial basis."""
    w, v0 = moment_part(twist), force_part(twist)
    a = v0 + np.cross(w, p)
    wx = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    b = wx @ r
    c = np.zeros(N_MONOMIALS)
    c[0] = -p @ a
    c[1:4] = a
    c[4:7] = -b.T @ p - r.T @ a
    c[7:16] = b.reshape(9)
    return c


def reciprocal_twist(knee: KneeGeometry, pose: Pose, load: DrawerLoad, skip: str = REPLACED) -> np.ndarray:
    """Twist reciprocal to every element but ``skip`` and to Mz (the 1-d null space)."""
    w_e = element_wrenches(knee, pose)
    keep = [i for i, n in enumerate(knee.element_names) if n != skip]
    _, w_m = load_wrenches(pose, load)
    a = np.column_stack([w_e[:, keep], w_m]).T  # (5, 6)
    _, s, vt = np.linalg.svd(a)
    return vt[-1]


class NativeBatch:
    """Graft force and length of many insertion pairs on the intact poses, by reciprocity."""

    def __init__(self, knee: KneeGeometry, poses, load: DrawerLoad = DrawerLoad(), fixation_pose: Pose | None = None):
        self.flexion = np.array([p.flexion for p in poses])
        self.load = load
        num, dsq, scale = [], [], []
        for pose in poses:
            w = reciprocal_twist(knee, pose, load)
            w_f, _ = load_wrenches(pose, load)
            num.append(numerator_coefficients(pose.R, pose.p, w))
            dsq.append(distance_coefficients(pose.R, pose.p))
            scale.append(-load.force * (w_f @ w))
        self.num = np.array(num).T  # (17, n)
        self.dsq = np.array(dsq).T
        self.scale = np.array(scale)
        fix = fixation_pose if fixation_pose is not None else poses[0]
        self.dsq_fix = distance_coefficients(fix.R, fix.p)

    CHUNK = 16384  # pairs per block: keeps the temporaries in cache

    def casadi_function(self):
        """The same closed form as a casadi.Function (tibial_insertion_tibia, femoral_insertion_femur)
        -> (graft_force[1xn], graft_length[1xn]): cheap exact derivatives for the optimiser."""
        import casadi as ca

        t = ca.SX.sym("tibial_insertion_tibia", 3)
        f = ca.SX.sym("femoral_insertion_femur", 3)
        ft = ca.mtimes(f, t.T)
        mono = ca.vertcat(1, f, t, ca.reshape(ft.T, 9, 1), ca.dot(f, f) + ca.dot(t, t)).T  # 1 x 17, row-major f_i t_j
        length = ca.sqrt(ca.mtimes(mono, ca.DM(self.dsq)))
        force = ca.DM(self.scale[None, :]) * length / ca.mtimes(mono, ca.DM(self.num))
        return ca.Function("native_graft_force", [t, f], [force, length],
                           ["tibial_insertion_tibia", "femoral_insertion_femur"], ["graft_force", "graft_length"])

    def evaluate(self, t: np.ndarray, f: np.ndarray):
        """(graft force (N, n) [N], graft length (N, n) [m], fixation length (N,) [m])."""
        m = pair_monomials(t, f)
        length = np.sqrt(np.maximum(m @ self.dsq, 0.0))
        force = self.scale * length / (m @ self.num)
        return force, length, np.sqrt(np.maximum(m @ self.dsq_fix, 0.0))

    def graft_force(self, t, f) -> np.ndarray:
        """Graft force (N, n) [N] of N pairs, in cache-sized blocks."""
        t = np.atleast_2d(t)
        f = np.atleast_2d(f)
        n = self.flexion.size
        coef = np.hstack([self.dsq, self.num])
        out = np.empty((t.shape[0], n))
        for i in range(0, t.shape[0], self.CHUNK):
            x = pair_monomials(t[i:i + self.CHUNK], f[i:i + self.CHUNK]) @ coef
            block = out[i:i + self.CHUNK]
            np.sqrt(np.maximum(x[:, :n], 0.0), out=block)
            block *= self.scale
            block /= x[:, n:]
        return out
