"""The kinetostatic solver as CasADi Functions of the graft's insertions and the geometry.

Built from the same element model as the numpy path (:mod:`planner.model.elements`,
evaluated in the CasADi namespace).  Nothing about a particular knee is baked in: the
geometry (every element's parameters and the reference flexion theta_ref, layout from
:func:`geometry_layout`) and the load (force, point, direction and the Mz axis) are inputs,
so one Function serves every knee of a topology (the kinds of its elements, in order) and
the cache key (topology, ACL position, grid size, mode) is everything a Function depends on.

Functions returned by :func:`build` (named inputs and outputs):

* ``pose`` -- kinematics of one knee at one flexion angle:
  (pose_guess[5], flexion, geometry) -> (pose[5], closure_residual)
* ``statics`` -- graft in the ACL's place at given poses:
  (tibial_insertion_tibia[3], femoral_insertion_femur[3], geometry, flexion[1xn], pose[5xn], load[10])
  -> (element_forces[5xn], Mz[1xn], graft_force[1xn], graft_length[1xn])
* ``kinetostatic`` -- the whole chain over a flexion grid, in the chosen mode:
  (tibial_insertion_tibia, femoral_insertion_femur, geometry, flexion, fixation, load,
  pose_guess[5xn], fixation_guess[5]) -> (graft_force, element_forces, Mz, graft_length, pose,
  closure_residual[1xn])

In reconstructed mode the kinematics sit inside as rootfinders (derivatives by the implicit
function theorem).  A rootfinder that does not close the graft (past a turning point, or no
nearby assembly) is not a number: ``closure_residual`` reports it, and ``graft_force`` is
then +inf (an evaluation failure IPOPT backs off from), never a finite force; so is a root
that Newton found on another branch of the mechanism (more than BRANCH_ANGLE or
BRANCH_DISTANCE from the intact pose at that angle).

``load`` = (Fx [N], load point tibia frame [m] x3, force direction tibia frame x3, Mz axis
femur frame x3); poses are (beta, gamma, px, py, pz) [rad, m].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from anatomy import KneeGeometry

from ..model import elements as el
from ..model.backend import casadi_ops
from ..model.screws import force_wrench

#: a returned pose whose largest closure residual exceeds this is a failure [m]
CLOSURE_TOL = 1e-9
#: a reconstructed pose farther than this from the intact one at the same angle is another
#: assembly of the mechanism (Newton jumped branches), not the reconstructed knee: a failure
BRANCH_ANGLE, BRANCH_DISTANCE = 0.3, 0.02  # [rad], [m]
LOAD_SIZE = 10
geometry_layout = el.geometry_layout
geometry_vector = el.geometry_vector


def topology(knee: KneeGeometry) -> tuple[str, ...]:
    return tuple(e.kind for e in knee.elements)


def load_vector(load) -> np.ndarray:
    """The ``load`` input of the Functions for a :class:`~planner.model.mechanism.DrawerLoad`."""
    return np.concatenate([[load.force], np.asarray(load.point_tibia, dtype=float),
                           np.asarray(load.direction_tibia, dtype=float), np.asarray(load.moment_axis_femur, dtype=float)])


def _graft_geometry(kinds, acl, geom, t, f, length):
    """The geometry vector with the ACL's parameters (tibia, femur, length) replaced by the graft's."""
    start = sum(size for k in kinds[:acl] for _, _, size in el.KINDS[k].params)
    return ca.vertcat(geom[:start], t, f, length, geom[start + 7:])


def _symbolic(ops, kinds, geom, theta, x):
    """(closure residuals, unit wrenches 6 x n, R, p) of the knee at pose x."""
    groups, theta_ref = el.groups_symbolic(ops, kinds, geom)
    r = el.rotation(ops, theta, x[0], x[1], theta_ref)
    p = x[2:5]
    h, u, pts = el.evaluate(groups, r, p, len(kinds), ops)
    return h, force_wrench(u, pts, ops).T, r, p


def _statics_one(ops, kinds, acl):
    """Statics at one pose, graft in the ACL's place: the tibia's 6 x 6 equilibrium, solved."""
    x, theta = ca.SX.sym("pose", 5), ca.SX.sym("flexion")
    geom = ca.SX.sym("geometry", el.geometry_size(kinds) + 1)
    t, f, load = ca.SX.sym("t", 3), ca.SX.sym("f", 3), ca.SX.sym("load", LOAD_SIZE)
    g_geom = _graft_geometry(kinds, acl, geom, t, f, 0.0)
    _, w, r, p = _symbolic(ops, kinds, g_geom, theta, x)
    d = ca.mtimes(r, load[4:7])
    w_f = force_wrench((d / ca.norm_2(d)).T, (p + ca.mtimes(r, load[1:4])).T, ops).T
    axis = load[7:10] / ca.norm_2(load[7:10])
    w_m = ca.vertcat(axis, ca.DM.zeros(3))  # a pure moment: (S; 0)
    sol = ca.solve(ca.horzcat(w, w_m), -load[0] * w_f)
    n = len(kinds)
    length = ca.norm_2(f - p - ca.mtimes(r, t))
    return ca.Function("statics1", [x, theta, geom, t, f, load], [sol[:n], sol[n], sol[acl], length])


@dataclass(frozen=True)
class KinetostaticFunctions:
    kinds: tuple[str, ...]
    acl_index: int
    n_angles: int
    mode: str
    pose: ca.Function
    statics: ca.Function
    kinetostatic: ca.Function
    closure: ca.Function  # (pose[5], flexion, geometry) -> residuals[n]: the element model in CasADi


def _rootfinders(ops, kinds, acl):
    ng = el.geometry_size(kinds) + 1
    x, theta, geom = ca.SX.sym("pose", 5), ca.SX.sym("flexion"), ca.SX.sym("geometry", ng)
    t, f, length = ca.SX.sym("t", 3), ca.SX.sym("f", 3), ca.SX.sym("graft_length")
    closure = ca.Function("closure", [x, theta, geom], [_symbolic(ops, kinds, geom, theta, x)[0]],
                          ["pose", "flexion", "geometry"], ["residual"])
    opts = {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False}
    g_int = ca.Function("closure_intact", [x, ca.vertcat(theta, geom)], [closure(x, theta, geom)])
    g_rec = ca.Function("closure_graft", [x, ca.vertcat(theta, geom, t, f, length)],
                        [closure(x, theta, _graft_geometry(kinds, acl, geom, t, f, length))])
    return closure, ca.rootfinder("pose_intact", "newton", g_int, opts), ca.rootfinder("pose_graft", "newton", g_rec, opts)


def _max_abs(residuals):
    return ca.mmax(ca.fabs(residuals))


@lru_cache(maxsize=32)
def build(kinds: tuple[str, ...], acl_index: int, n_angles: int, mode: str = "native") -> KinetostaticFunctions:
    """CasADi Functions for a knee topology (element kinds in order), its ACL position and a grid size."""
    if kinds[acl_index] != "ligament":
        raise ValueError("the element the graft replaces must be a ligament")
    if mode not in ("native", "reconstructed"):
        raise ValueError(f"unknown mode {mode!r}")
    ops = casadi_ops()
    closure, rf_intact, rf_rec = _rootfinders(ops, kinds, acl_index)
    ng, n = el.geometry_size(kinds) + 1, n_angles
    x0, th, geom = ca.MX.sym("pose_guess", 5), ca.MX.sym("flexion"), ca.MX.sym("geometry", ng)
    x_sol = rf_intact(x0, ca.vertcat(th, geom))
    pose_fn = ca.Function("pose", [x0, th, geom], [x_sol, _max_abs(closure(x_sol, th, geom))],
                          ["pose_guess", "flexion", "geometry"], ["pose", "closure_residual"])
    stat1 = _statics_one(ops, kinds, acl_index)
    th_v, poses, load = ca.MX.sym("flexion", 1, n), ca.MX.sym("pose", 5, n), ca.MX.sym("load", LOAD_SIZE)
    t, f = ca.MX.sym("tibial_insertion_tibia", 3), ca.MX.sym("femoral_insertion_femur", 3)
    ef, mz, fg, glen = stat1.map(n)(poses, th_v, ca.repmat(geom, 1, n), ca.repmat(t, 1, n), ca.repmat(f, 1, n),
                                    ca.repmat(load, 1, n))
    statics = ca.Function("statics", [t, f, geom, th_v, poses, load], [ef, mz, fg, glen],
                          ["tibial_insertion_tibia", "femoral_insertion_femur", "geometry", "flexion", "pose", "load"],
                          ["element_forces", "Mz", "graft_force", "graft_length"])
    guess, fix, fix_guess = ca.MX.sym("pose_guess", 5, n), ca.MX.sym("fixation"), ca.MX.sym("fixation_guess", 5)
    kin = intact = rf_intact.map(n)(guess, ca.vertcat(th_v, ca.repmat(geom, 1, n)))
    g_geom = ca.repmat(geom, 1, n)
    if mode == "reconstructed":
        x_fix = rf_intact(fix_guess, ca.vertcat(fix, geom))
        _, theta_ref = el.groups_symbolic(ops, kinds, geom)
        r_fix = el.rotation(ops, fix, x_fix[0], x_fix[1], theta_ref)
        l_fix = ca.norm_2(f - x_fix[2:5] - ca.mtimes(r_fix, t))
        kin = rf_rec.map(n)(kin, ca.vertcat(th_v, ca.repmat(ca.vertcat(geom, t, f, l_fix), 1, n)))
        g_geom = ca.repmat(_graft_geometry(kinds, acl_index, geom, t, f, l_fix), 1, n)
    residual = ca.fabs(closure.map(n)(kin, th_v, g_geom))
    res_max = ca.mmax(residual) if n == 1 else ca.vertcat(*[ca.mmax(residual[:, i]) for i in range(n)]).T
    ef, mz, fg, glen = statics(t, f, geom, th_v, kin, load)
    if mode == "reconstructed":  # a graft that does not close (or only on another branch) is not a number
        d = ca.fabs(kin - intact)
        ok = (res_max < CLOSURE_TOL) * (ca.fmax(d[0, :], d[1, :]) <= BRANCH_ANGLE) * (ca.sqrt(ca.sum1(d[2:5, :] ** 2)) <= BRANCH_DISTANCE)
        fg, ef = fg / ok, ef / ca.repmat(ok, len(kinds), 1)
    kfun = ca.Function(
        f"kinetostatic_{mode}", [t, f, geom, th_v, fix, load, guess, fix_guess], [fg, ef, mz, glen, kin, res_max],
        ["tibial_insertion_tibia", "femoral_insertion_femur", "geometry", "flexion", "fixation", "load",
         "pose_guess", "fixation_guess"],
        ["graft_force", "element_forces", "Mz", "graft_length", "pose", "closure_residual"])
    return KinetostaticFunctions(kinds, acl_index, n, mode, pose_fn, statics, kfun, closure)


def functions_for(knee: KneeGeometry, n_angles: int, mode: str = "native") -> KinetostaticFunctions:
    return build(topology(knee), knee.element_names.index("ACL"), n_angles, mode)
