"""Batch reconstructed mode: many grafts at once, each its own fifth constraint.

At a fixed flexion angle the four elements other than the ACL leave a one-parameter family
of tibial poses, a curve x(s) through the intact pose (s = 0).  Every graft picks one point
of that curve, where its length equals its length at the fixation angle on the intact
motion.  The curve does not depend on the graft, so it is computed once per angle and
expanded in Chebyshev polynomials of s; and since |f - p - R t|^2 and the reciprocity
numerator are linear in the 17 pair monomials (see :mod:`planner.graft`), each graft's
closure is a scalar Chebyshev series in s: a Newton iteration on N pairs at once, then the
graft force  F = -Fx ($_Fx . W)(s) |d| / (d . v_t)(s)  with W(s) the twist reciprocal to the
four other elements and Mz at the new pose.

The parameter is s = tau0 . S (x - x0): the projection on the curve's unit tangent at the
intact pose, in the scaled coordinates of :class:`planner.kinematics.KneeMotion`.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev as C

from anatomy import AclplanError, KneeGeometry

from .exact import REPLACED
from .native import distance_coefficients, numerator_coefficients, pair_monomials, reciprocal_twist
from ..model.kinematics import Pose, closure, rotation
from ..model.mechanism import DrawerLoad, load_wrenches


class CurveError(AclplanError):
    pass


def _four_closure(knee, keep, theta, x):
    res, jac = closure(knee, theta, x)
    return res[keep], jac[keep][:, 1:]


class PoseCurve:
    """The one-parameter family of poses at one flexion angle, in Chebyshev form."""

    def __init__(self, knee: KneeGeometry, pose: Pose, load: DrawerLoad, s_max: float = 0.35,
                 degree: int = 28, skip: str = REPLACED):
        self.knee = knee
        self.theta = pose.flexion
        self.keep = [i for i, n in enumerate(knee.element_names) if n != skip]
        self.scale = np.array([1.0, 1.0] + [1.0 / knee.characteristic_length] * 3)
        x0 = pose.coordinates
        _, jac = _four_closure(knee, self.keep, self.theta, x0)
        _, _, vt = np.linalg.svd(jac / self.scale)
        tau = vt[-1]
        self.tau = tau if tau[2] >= 0 else -tau  # s grows with anterior translation
        self.x0 = x0
        self.s_lo, self.s_hi = self._extent(-s_max), self._extent(s_max)
        # an end of the span that is only the span's limit (the curve goes on beyond it)
        self.open_lo, self.open_hi = self.s_lo <= -s_max, self.s_hi >= s_max
        nodes = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))  # Chebyshev points in [-1, 1]
        s_nodes = self.to_s(nodes)
        xs = self._solve_many(s_nodes)
        # twist reciprocal to the four elements and Mz, its sign kept continuous from s = 0 out
        node_poses = [self._pose(x) for x in xs]
        twists = {}
        w_intact = reciprocal_twist(knee, pose, load, skip)
        for i in np.argsort(np.abs(s_nodes)):
            w = reciprocal_twist(knee, node_poses[i], load, skip)
            ref = twists[min(twists, key=lambda j: abs(s_nodes[j] - s_nodes[i]))] if twists else w_intact
            twists[i] = w if w @ ref > 0 else -w
        d_rows, n_rows, c_rows = [], [], []
        for i, pose_i in enumerate(node_poses):
            w = twists[i]
            w_f, _ = load_wrenches(pose_i, load)
            d_rows.append(distance_coefficients(pose_i.R, pose_i.p))
            n_rows.append(numerator_coefficients(pose_i.R, pose_i.p, w))
            c_rows.append(-load.force * (w_f @ w))
        self.x_cheb = C.chebfit(nodes, xs, degree)  # (deg+1, 5)
        self.d_cheb = C.chebfit(nodes, np.array(d_rows), degree)  # (deg+1, 17)
        self.n_cheb = C.chebfit(nodes, np.array(n_rows), degree)
        self.c_cheb = C.chebfit(nodes, np.array(c_rows), degree)  # (deg+1,)
        self.d_cheb_der = C.chebder(self.d_cheb)  # d/dz

    def to_s(self, z):
        return self.s_lo + (np.asarray(z) + 1.0) * 0.5 * (self.s_hi - self.s_lo)

    def to_z(self, s):
        return 2.0 * (np.asarray(s) - self.s_lo) / (self.s_hi - self.s_lo) - 1.0

    def _pose(self, x):
        r = rotation(self.theta, x[0], x[1], self.knee.reference_flexion)
        return Pose(self.theta, float(x[0]), float(x[1]), np.asarray(x[2:5]), r, 0.0)

    def _newton(self, s, guess):
        x = guess.copy()
        for _ in range(30):
            res, jac = _four_closure(self.knee, self.keep, self.theta, x)
            g = np.concatenate([res, [self.tau @ (self.scale * (x - self.x0)) - s]])
            if np.max(np.abs(res)) < 1e-15 and abs(g[-1]) < 1e-15:
                return x
            a = np.vstack([jac, self.tau * self.scale])
            try:
                step = np.linalg.solve(a, -g)
            except np.linalg.LinAlgError:
                return None
            x = x + step
            if not np.all(np.isfinite(x)):
                return None
        res, _ = _four_closure(self.knee, self.keep, self.theta, x)
        return x if np.max(np.abs(res)) < 1e-13 else None

    def _extent(self, s_target, steps=24):
        """How far the curve can be followed towards s_target (stops where Newton fails)."""
        x, s_ok = self.x0.copy(), 0.0
        for s in np.linspace(0.0, s_target, steps + 1)[1:]:
            x_new = self._newton(s, x)
            if x_new is None:
                return 0.9 * s_ok
            x, s_ok = x_new, s
        return s_ok

    def _solve_many(self, s_values):
        out = np.zeros((len(s_values), 5))
        for sign in (1, -1):
            idx = [i for i in np.argsort(np.abs(s_values)) if np.sign(s_values[i]) in (sign, 0)]
            x, s_prev = self.x0.copy(), 0.0
            for i in idx:
                # march in small steps from the previous node
                n_sub = max(1, int(np.ceil(abs(s_values[i] - s_prev) / 0.02)))
                for s in np.linspace(s_prev, s_values[i], n_sub + 1)[1:]:
                    x_new = self._newton(s, x)
                    if x_new is None:
                        raise CurveError(f"pose curve at {np.degrees(self.theta):.1f} deg breaks at s = {s:.3f}")
                    x = x_new
                out[i], s_prev = x, s_values[i]
        return out

    def pose_at(self, s) -> np.ndarray:
        return C.chebval(self.to_z(s), self.x_cheb).T


class ReconstructedBatch:
    """Graft force of many insertion pairs in reconstructed mode."""

    CHUNK = 4096

    def __init__(self, knee: KneeGeometry, poses, fixation_pose: Pose, load: DrawerLoad = DrawerLoad(), **curve_opts):
        self.flexion = np.array([p.flexion for p in poses])
        self.curves = [PoseCurve(knee, p, load, **curve_opts) for p in poses]
        self.dsq_fix = distance_coefficients(fixation_pose.R, fixation_pose.p)
        self.d_cheb = np.stack([c.d_cheb for c in self.curves], axis=1)  # (deg+1, n, 17)
        self.d_der = np.stack([c.d_cheb_der for c in self.curves], axis=1)  # (deg, n, 17)
        self.n_cheb = np.stack([c.n_cheb for c in self.curves], axis=1)
        self.c_cheb = np.stack([c.c_cheb for c in self.curves], axis=1)  # (deg+1, n)
        self.open_lo = np.array([c.open_lo for c in self.curves])
        self.open_hi = np.array([c.open_hi for c in self.curves])
        self.z0 = np.array([c.to_z(0.0) for c in self.curves])

    def solve(self, t, f, max_iter=12):
        """(graft force (N, n) [N], curve parameter z (N, n), fixation length (N,) [m]).

        Where the graft does not close on the traced span of the curve the force is NaN, and
        z is +-inf where the root may lie past an open end of the span (:meth:`beyond_span`:
        the exact path must decide) and NaN where the graft cannot close near this curve
        (its closure has a fold inside the span and no root)."""
        t = np.atleast_2d(t)
        f = np.atleast_2d(f)
        force = np.empty((t.shape[0], self.flexion.size))
        zs = np.empty_like(force)
        lfix = np.empty(t.shape[0])
        for i in range(0, t.shape[0], self.CHUNK):
            force[i:i + self.CHUNK], zs[i:i + self.CHUNK], lfix[i:i + self.CHUNK] = self._solve_block(
                t[i:i + self.CHUNK], f[i:i + self.CHUNK], max_iter)
        return force, zs, lfix

    @staticmethod
    def _newton(z, g, dg, max_iter):
        for _ in range(max_iter):
            step = C.chebval(z, g, tensor=False) / C.chebval(z, dg, tensor=False)
            z = z - step
            if np.all(np.abs(step) < 1e-14):
                break
        return z

    def _classify(self, g, z, ok):
        """For the unclosed entries: a root bracketed on a node grid (returned as the new start),
        or the reason there is none: +-inf = may close past an open end, NaN = a fold, no root."""
        nodes = np.cos(np.linspace(np.pi, 0.0, 65))  # Chebyshev-Lobatto points, increasing
        idx = np.argwhere(~ok)
        vals = np.stack([C.chebval(x, g[:, idx[:, 0], idx[:, 1]]) for x in nodes], axis=1)  # (K, 65)
        change = np.sign(vals[:, :-1]) * np.sign(vals[:, 1:]) <= 0
        z0 = self.z0[idx[:, 1]]
        dist = np.where(change, np.abs(0.5 * (nodes[:-1] + nodes[1:])[None, :] - z0[:, None]), np.inf)
        k = np.argmin(dist, axis=1)
        has_root = np.isfinite(dist[np.arange(len(k)), k])
        start = np.where(has_root, 0.5 * (nodes[k] + nodes[np.minimum(k + 1, 64)]), np.nan)
        low = np.argmin(np.abs(vals), axis=1)
        reason = np.where((low == 0) & self.open_lo[idx[:, 1]], -np.inf,
                          np.where((low == 64) & self.open_hi[idx[:, 1]], np.inf, np.nan))
        out = z.copy()
        out[idx[:, 0], idx[:, 1]] = np.where(has_root, start, reason)
        return out, has_root, idx

    def _solve_block(self, t, f, max_iter):
        m = pair_monomials(t, f)
        l2 = m @ self.dsq_fix  # (N,)
        g = np.einsum("nm,kjm->knj", m, self.d_cheb)  # (deg+1, N, n): the closure |d|^2 - L^2 per pair
        g[0] -= l2[:, None]
        dg = np.einsum("nm,kjm->knj", m, self.d_der)
        z = self._newton(np.broadcast_to(self.z0, (t.shape[0], self.flexion.size)).copy(), g, dg, max_iter)
        closed = lambda z: (np.abs(z) <= 1.0) & (np.abs(C.chebval(np.where(np.isfinite(z), z, 0.0), g, tensor=False)) < 1e-14)
        ok = closed(z)
        if not np.all(ok):  # Newton left the span: look for a bracketed root, else say why there is none
            z, has_root, idx = self._classify(g, z, ok)
            if np.any(has_root):
                z_try = self._newton(np.where(np.isfinite(z), z, 0.0), g, dg, max_iter)
                ok2 = closed(z_try) & ~ok
                z = np.where(ok2, z_try, z)
                ok = ok | ok2
            z = np.where(ok | ~np.isfinite(z), z, np.nan)  # bracketed but not converged: no number
        zz = np.where(ok, z, 0.0)
        num = C.chebval(zz, np.einsum("nm,kjm->knj", m, self.n_cheb), tensor=False)
        c = C.chebval(zz, self.c_cheb[:, None, :], tensor=False)
        force = c * np.sqrt(l2)[:, None] / num
        force[~ok] = np.nan
        return force, z, np.sqrt(l2)

    def beyond_span(self, force, z) -> np.ndarray:
        """(N,) pairs with an angle where the graft was not closed and the root may lie past an
        open end of the traced span: the exact path must decide."""
        return np.any(np.isnan(force) & np.isinf(z), axis=1)
