"""Calibration of the compliant knee to measured laxity (anterior tibial translation).

Fits the fibres' reference strains (bounded, pulled gently towards their defaults so that a few
laxity points give a unique fit) and optionally one stiffness scale for all fibres, so that the
model's ATT matches measured (flexion, load, ATT) points.  One IPOPT problem (CasADi) holds the
equilibria inside: for every point an unloaded and a loaded state q with contact forces
lambda >= 0, the stationarity of the Lagrangian, gap >= 0 and lambda * gap <= 1e-10 (relaxed
complementarity); the load direction is the tibia's anterior axis of that point's unloaded
state.  The fitted knee is then re-solved by the forward model and the fit residual per point
is that forward model's ATT minus the measurement -- not the optimiser's own value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from anatomy import AclplanError, KneeGeometry

from .compliant import LOAD_SIZE, CompliantKnee, parameters
from .drawer import drawer
from .kinematics import KneeMotion

STRAIN_BOUND = 0.15  # |eps_r - default| <= this, and |eps_r| < 0.5
#: a fitted knee whose forward-model ATT misses a measured point by more than this is a failed calibration [m]
#: (measured laxity is reported to 0.1 mm; the scatter between knees is 1-3 mm, KSSTA 2020 Table 1)
ATT_TOLERANCE = 0.25e-3
REGULARISATION = 1e-2  # weight of ((eps - eps_default) / 0.01)^2 against (ATT error / 1 mm)^2
COMPLEMENTARITY = 1e-10


class CalibrationError(AclplanError):
    """Laxity data that cannot be fitted (bad points, a failed optimisation)."""


@dataclass(frozen=True)
class LaxityPoint:
    flexion: float  # [rad]
    load: float  # [N]
    att: float  # [m]


@dataclass(frozen=True)
class Calibration:
    knee: KneeGeometry  # the calibrated knee
    points: tuple
    model_att: np.ndarray  # forward model at the fit [m] (NaN where the state failed)
    default_att: np.ndarray  # forward model before the fit [m]
    strains: dict  # fibre -> (default, fitted)
    stiffness_scale: float
    success: bool
    status: str
    nit: int
    forward_status: tuple = ()  # the fitted knee's forward model at each point: "ok" or why it failed

    def failure(self) -> str | None:
        """Why there is no calibrated knee (the refitted knee's forward model fails at a point, or IPOPT found
        no fit), in one line naming what failed; None when there is one."""
        bad = [f"at {math.degrees(p.flexion):g} deg / {p.load:g} N the refitted knee fails ({why})"
               for p, m, why in zip(self.points, self.model_att, self.forward_status or ("ok",) * len(self.points))
               if not np.isfinite(m)]
        if bad:
            return "; ".join(bad) + f" (IPOPT: {self.status})"
        if not self.success:
            return f"IPOPT found no fit ({self.status})"
        return None

    def misses(self, tolerance=ATT_TOLERANCE) -> str | None:
        """The laxity targets the refitted knee misses by more than ``tolerance``, with the figures (None: all met)."""
        bad = [f"at {math.degrees(p.flexion):g} deg / {p.load:g} N it gives {m * 1e3:.2f} mm against the measured "
               f"{p.att * 1e3:.2f} mm ({(m - p.att) * 1e3:+.2f} mm)" for p, m in zip(self.points, self.model_att)
               if np.isfinite(m) and abs(m - p.att) > tolerance]
        if not bad:
            return None
        return (f"the fitted reference strains miss the laxity targets by more than {tolerance * 1e3:g} mm: " + "; ".join(bad)
                + " (the strains are held within 0.15 of their defaults and pulled gently towards them)")


def _forward(knee, points, reasons=None):
    """The forward model's ATT at each point [m] (NaN where it fails; the reason appended to ``reasons``)."""
    ck = CompliantKnee(knee)
    motion = KneeMotion(knee)
    out = []
    for p in points:
        sim = drawer(ck, [p.flexion], [p.load], motion=motion)
        out.append(sim.att[0, 0] if sim.ok[0, 0] else np.nan)
        if reasons is not None:
            reasons.append("ok" if sim.ok[0, 0] else sim.status[0][0])
    return np.array(out)


def _state_vars(ca, ck, p_sym, q, lam):
    out = ck.evaluate(q=q, p=p_sym, lam=lam)
    return out["residual"], out["gap"], out["load_point"], out["R"]


def _point_problem(ca, ck, knee, pt, eps, scale, guess, closed=False):
    """Variables, constraints (g, lbg, ubg) and ATT expression of one laxity point; ``closed``: every contact
    closed (gap = 0, its force free, checked afterwards) instead of the relaxed complementarity."""
    fibres, comp = ck.fibres, knee.compliance.joint_compression
    pose = KneeMotion(knee).pose(pt.flexion)
    c = pose.R @ np.array([0.0, 1.0, 0.0])
    base = parameters(knee, fibres, pt.flexion, compression=comp, comp_direction=c,
                      point=knee.compliance.load_point_tibia, contact_stiffness=knee.compliance.contact_stiffness)
    nf, nc = len(fibres), len(knee.contacts)
    l_ref = np.array([f.slack_length * (1 + f.reference_strain) for f in fibres])
    k = np.array([f.stiffness for f in fibres])
    ng = len(base) - 1 - 2 * nf - LOAD_SIZE
    q0, q1, l0, l1 = ca.MX.sym("q0", 5), ca.MX.sym("q1", 5), ca.MX.sym("lam0", nc), ca.MX.sym("lam1", nc)
    head = ca.vertcat(base[:1 + ng], l_ref / (1 + eps), scale * k)
    load0 = ca.DM(base[1 + ng + 2 * nf:])
    r0, g0, x0, rot0 = _state_vars(ca, ck, ca.vertcat(head, 0.0, load0[1:]), q0, l0)
    d = rot0[:, 0]
    load1 = ca.vertcat(pt.load, load0[1:4], d, load0[7:])
    r1, g1, x1, _ = _state_vars(ca, ck, ca.vertcat(head, load1), q1, l1)
    if closed:
        g, lbg, ubg = [r0, r1, g0, g1], [np.zeros(10 + 2 * nc)], [np.zeros(10 + 2 * nc)]
    else:
        g = [r0, r1, g0, g1, l0 * g0, l1 * g1]
        lbg = [np.zeros(5), np.zeros(5), np.zeros(nc), np.zeros(nc), -np.inf * np.ones(nc), -np.inf * np.ones(nc)]
        ubg = [np.zeros(5), np.zeros(5), np.inf * np.ones(nc), np.inf * np.ones(nc), COMPLEMENTARITY * np.ones(nc),
               COMPLEMENTARITY * np.ones(nc)]
    return ca.vertcat(q0, q1, l0, l1), guess, ca.vertcat(*g), np.concatenate(lbg), np.concatenate(ubg), ca.dot(d, x1 - x0)


def _guess(ck, knee, pt):
    motion = KneeMotion(knee)
    pose = motion.pose(pt.flexion)
    c = pose.R @ np.array([0.0, 1.0, 0.0])
    comp = knee.compliance.joint_compression
    s0 = ck.solve(pt.flexion, pose.coordinates, compression=comp, comp_direction=c, point=knee.compliance.load_point_tibia)
    s1 = ck.solve(pt.flexion, s0.q, force=pt.load, point=knee.compliance.load_point_tibia,
                  direction=s0.R @ np.array([1.0, 0.0, 0.0]), compression=comp, comp_direction=c)
    return np.concatenate([s0.q, s1.q, s0.contact_forces, s1.contact_forces])


def _fit(ca, ck, knee, points, fit_stiffness, closed):
    """(x, IPOPT stats, ok) of the calibration problem; with ``closed`` every contact is held closed and the fit
    is ok only where IPOPT succeeded and every contact force came out pressing (then it solves the complementarity
    problem as well: gap = 0, force >= 0)."""
    eps0 = np.array([f.reference_strain for f in ck.fibres])
    eps, scale = ca.MX.sym("eps", len(eps0)), ca.MX.sym("scale") if fit_stiffness else 1.0
    xs, x0s, gs, lbgs, ubgs, obj = [eps], [eps0], [], [], [], REGULARISATION * ca.sumsqr((eps - eps0) / 0.01)
    if fit_stiffness:
        xs.append(scale)
        x0s.append([1.0])
    lam_rows, offset = [], len(eps0) + int(fit_stiffness)
    for p in points:
        x, guess, g, lbg, ubg, att = _point_problem(ca, ck, knee, p, eps, scale, _guess(ck, knee, p), closed)
        lam_rows += list(range(offset + 10, offset + x.shape[0]))
        offset += x.shape[0]
        xs.append(x), x0s.append(guess), gs.append(g), lbgs.append(lbg), ubgs.append(ubg)
        obj = obj + ((att - p.att) / 1e-3) ** 2
    lo = np.concatenate([np.maximum(eps0 - STRAIN_BOUND, -0.45), [0.25] if fit_stiffness else []])
    hi = np.concatenate([np.minimum(eps0 + STRAIN_BOUND, 0.45), [4.0] if fit_stiffness else []])
    x_all = ca.vertcat(*xs)
    lbx = np.concatenate([lo, -np.inf * np.ones(x_all.shape[0] - len(lo))])
    ubx = np.concatenate([hi, np.inf * np.ones(x_all.shape[0] - len(lo))])
    solver = ca.nlpsol("calibration", "ipopt", {"x": x_all, "f": obj, "g": ca.vertcat(*gs)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 3000,
                        "ipopt.acceptable_tol": 1e-6, "ipopt.acceptable_iter": 15,
                        "ipopt.tol": 1e-8, "show_eval_warnings": False})
    sol = solver(x0=np.concatenate([np.ravel(v) for v in x0s]), lbx=lbx, ubx=ubx, lbg=np.concatenate(lbgs),
                 ubg=np.concatenate(ubgs))
    stats, x = solver.stats(), np.array(sol["x"]).ravel()
    return x, stats, bool(stats["success"]) and (not closed or bool(np.all(x[lam_rows] >= 0.0)))


def calibrate(knee: KneeGeometry, points, fit_stiffness: bool = False) -> Calibration:
    """Fit the reference strains (and optionally a stiffness scale) to laxity points: with the relaxed
    complementarity of unilateral contacts, and where IPOPT fails on it, again with every contact held closed (a
    smooth problem, taken if every contact force comes out pressing: sancisi2017's three-point test fit stalled
    at IPOPT's iteration limit after a change in the last digit of numpy's dot products; this fit recovers it)."""
    import casadi as ca

    ck = CompliantKnee(knee)
    motion = KneeMotion(knee)
    for p in points:
        if p.load <= 0:
            raise CalibrationError(f"--laxity {math.degrees(p.flexion):g}:{p.load:g}:{p.att * 1e3:g}: the load must be positive")
        try:
            motion.check_reachable([p.flexion])
        except AclplanError as exc:
            raise CalibrationError(f"--laxity {math.degrees(p.flexion):g}:{p.load:g}:{p.att * 1e3:g}: {exc}") from None
    x, stats, ok = _fit(ca, ck, knee, points, fit_stiffness, closed=False)
    if not ok:  # IPOPT on the complementarity can stall on a last-digit change of its start
        x2, stats2, ok2 = _fit(ca, ck, knee, points, fit_stiffness, closed=True)
        if ok2:
            x, stats, ok = x2, stats2, ok2
    nf = len(ck.fibres)
    fitted, s = x[:nf], float(x[nf]) if fit_stiffness else 1.0
    by_name = dict(zip((f.name for f in ck.fibres), fitted))
    new = tuple(replace(f, reference_strain=float(by_name[f.name]), stiffness=f.stiffness * s,
                        slack_length=f.slack_length * (1 + f.reference_strain) / (1 + by_name[f.name]))
                if f.name in by_name else f for f in knee.fibres)
    fitted_knee = replace(knee, fibres=new)
    reasons = []
    fitted_att = _forward(fitted_knee, points, reasons)
    return Calibration(fitted_knee, tuple(points), fitted_att, _forward(knee, points),
                       {f.name: (f.reference_strain, by_name[f.name]) for f in ck.fibres}, s, ok,
                       stats["return_status"], int(stats.get("iter_count", 0)), tuple(reasons))
