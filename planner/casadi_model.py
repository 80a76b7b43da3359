"""The kinetostatic solver as CasADi Functions of the graft's insertions and the geometry.

The geometry is an input (a flat vector, layout from :func:`geometry_layout`), so one
Function serves every knee of the same topology (the kinds of its five elements, in order).
Kinematics sit inside as CasADi rootfinders on the closure equations, so derivatives with
respect to insertions and geometry come from the implicit function theorem.  The statics
are the tibia's equilibrium (6 x 6, solved symbolically), which the tests check against the
numpy Davies path.

Functions returned by :func:`build` (named inputs and outputs, keyword calls read well):

* ``pose`` -- kinematics of one knee at one flexion angle:
  (pose_guess[5], flexion, geometry) -> (pose[5])
* ``statics`` -- graft in the ACL's place at given poses:
  (tibial_insertion_tibia[3], femoral_insertion_femur[3], geometry, flexion[1xn], pose[5xn], load[4])
  -> (element_forces[5xn], Mz[1xn], graft_force[1xn], graft_length[1xn])
* ``kinetostatic`` -- the whole chain over a flexion grid, in the chosen mode:
  (tibial_insertion_tibia, femoral_insertion_femur, geometry, flexion, fixation, load,
  pose_guess[5xn], fixation_guess[5]) -> (graft_force, element_forces, Mz, graft_length, pose)

``load`` is (Fx [N], load point in the tibia frame [m] x3); poses are (beta, gamma, px, py, pz).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from anatomy import KneeGeometry

FIELDS = {
    "ligament": (("femur", 3), ("tibia", 3), ("length", 1)),
    "sphere_on_plane": (("sphere_centre_femur", 3), ("plane_point_tibia", 3), ("plane_normal_tibia", 3), ("radius", 1)),
    "sphere_on_sphere": (("sphere_centre_femur", 3), ("tibial_centre_tibia", 3), ("centre_distance", 1)),
}


def topology(knee: KneeGeometry) -> tuple[str, ...]:
    return tuple(e.kind for e in knee.elements)


def geometry_layout(knee: KneeGeometry) -> list[tuple[str, str, int]]:
    """(element name, field, size) in the order of the geometry vector."""
    return [(e.name, fld, size) for e in knee.elements for fld, size in FIELDS[e.kind]]


def geometry_vector(knee: KneeGeometry) -> np.ndarray:
    out = []
    for e in knee.elements:
        for fld, size in FIELDS[e.kind]:
            out.append(np.atleast_1d(np.asarray(getattr(e, fld), dtype=float)))
    return np.concatenate(out)


def _split(kinds, geom):
    """Per element, a dict field -> CasADi expression."""
    parts, k = [], 0
    for kind in kinds:
        d = {}
        for fld, size in FIELDS[kind]:
            d[fld] = geom[k:k + size]
            k += size
        parts.append(d)
    return parts


def _rot(theta, beta, gamma):
    a = -theta
    rz = ca.vertcat(ca.horzcat(ca.cos(a), -ca.sin(a), 0), ca.horzcat(ca.sin(a), ca.cos(a), 0), ca.horzcat(0, 0, 1))
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(beta), -ca.sin(beta)), ca.horzcat(0, ca.sin(beta), ca.cos(beta)))
    ry = ca.vertcat(ca.horzcat(ca.cos(gamma), 0, ca.sin(gamma)), ca.horzcat(0, 1, 0), ca.horzcat(-ca.sin(gamma), 0, ca.cos(gamma)))
    return ca.mtimes([rz, rx, ry])


def _closure(kinds, parts, theta, x):
    r = _rot(theta, x[0], x[1])
    p = x[2:5]
    res = []
    for kind, e in zip(kinds, parts):
        if kind in ("ligament", "sphere_on_sphere"):
            a_t = e["tibia"] if kind == "ligament" else e["tibial_centre_tibia"]
            a_f = e["femur"] if kind == "ligament" else e["sphere_centre_femur"]
            length = e["length"] if kind == "ligament" else e["centre_distance"]
            res.append(ca.norm_2(p + ca.mtimes(r, a_t) - a_f) - length)
        else:
            n_f = ca.mtimes(r, e["plane_normal_tibia"])
            res.append(ca.dot(n_f, e["sphere_centre_femur"] - p - ca.mtimes(r, e["plane_point_tibia"])) - e["radius"])
    return ca.vertcat(*res)


def _wrench(u, x):
    return ca.vertcat(ca.cross(x, u), u)


def _element_wrenches(kinds, parts, r, p):
    cols = []
    for kind, e in zip(kinds, parts):
        if kind in ("ligament", "sphere_on_sphere"):
            a_t = e["tibia"] if kind == "ligament" else e["tibial_centre_tibia"]
            a_f = e["femur"] if kind == "ligament" else e["sphere_centre_femur"]
            t = p + ca.mtimes(r, a_t)
            d = a_f - t
            cols.append(_wrench(d / ca.norm_2(d), t))
        else:
            n_f = ca.mtimes(r, e["plane_normal_tibia"])
            cols.append(_wrench(-n_f, e["sphere_centre_femur"] - e["radius"] * n_f))
    return cols


@dataclass(frozen=True)
class KinetostaticFunctions:
    kinds: tuple[str, ...]
    acl_index: int
    n_angles: int
    mode: str
    pose: ca.Function
    statics: ca.Function
    kinetostatic: ca.Function


def _with_graft(kinds, parts, acl, t, f, length):
    parts = [dict(e) for e in parts]
    parts[acl] = {"femur": f, "tibia": t, "length": length}
    return parts


@lru_cache(maxsize=32)
def build(kinds: tuple[str, ...], acl_index: int, n_angles: int, mode: str = "native") -> KinetostaticFunctions:
    """CasADi Functions for a knee topology (element kinds in order), its ACL position and a grid size."""
    if kinds[acl_index] != "ligament":
        raise ValueError("the element the graft replaces must be a ligament")
    ng = sum(size for kind in kinds for _, size in FIELDS[kind])
    geom = ca.SX.sym("geometry", ng)
    x = ca.SX.sym("pose", 5)
    theta = ca.SX.sym("flexion")
    t = ca.SX.sym("tibial_insertion_tibia", 3)
    f = ca.SX.sym("femoral_insertion_femur", 3)
    length = ca.SX.sym("graft_length")
    load = ca.SX.sym("load", 4)
    parts = _split(kinds, geom)
    opts = {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False}

    # intact kinematics: residual(x; [theta, geometry])
    prm = ca.vertcat(theta, geom)
    g_intact = ca.Function("closure_intact", [x, prm], [_closure(kinds, parts, theta, x)])
    rf_intact = ca.rootfinder("pose_intact", "newton", g_intact, opts)
    x0 = ca.MX.sym("pose_guess", 5)
    th_mx = ca.MX.sym("flexion")
    geom_mx = ca.MX.sym("geometry", ng)
    pose_fn = ca.Function("pose", [x0, th_mx, geom_mx], [rf_intact(x0, ca.vertcat(th_mx, geom_mx))],
                          ["pose_guess", "flexion", "geometry"], ["pose"])

    # reconstructed kinematics: the graft (t, f, length) in the ACL's place
    g_parts = _with_graft(kinds, parts, acl_index, t, f, length)
    prm_g = ca.vertcat(theta, geom, t, f, length)
    g_rec = ca.Function("closure_graft", [x, prm_g], [_closure(kinds, g_parts, theta, x)])
    rf_rec = ca.rootfinder("pose_graft", "newton", g_rec, opts)

    # statics at one pose with the graft in the ACL's place
    r = _rot(theta, x[0], x[1])
    p = x[2:5]
    cols = _element_wrenches(kinds, g_parts, r, p)
    w_m = ca.vertcat(0, 0, 1, 0, 0, 0)
    d_load = ca.mtimes(r, ca.DM([1.0, 0.0, 0.0]))
    w_f = _wrench(d_load, p + ca.mtimes(r, load[1:4]))
    a = ca.horzcat(*cols, w_m)
    sol = ca.solve(a, -load[0] * w_f)
    lg = ca.norm_2(f - p - ca.mtimes(r, t))
    stat1 = ca.Function("statics1", [x, theta, geom, t, f, load], [sol[:5], sol[5], sol[acl_index], lg])

    n = n_angles
    th_v = ca.MX.sym("flexion", 1, n)
    poses = ca.MX.sym("pose", 5, n)
    t_mx = ca.MX.sym("tibial_insertion_tibia", 3)
    f_mx = ca.MX.sym("femoral_insertion_femur", 3)
    load_mx = ca.MX.sym("load", 4)
    stat_map = stat1.map(n)
    ef, mz, fg, glen = stat_map(poses, th_v, ca.repmat(geom_mx, 1, n), ca.repmat(t_mx, 1, n),
                                ca.repmat(f_mx, 1, n), ca.repmat(load_mx, 1, n))
    statics = ca.Function("statics", [t_mx, f_mx, geom_mx, th_v, poses, load_mx], [ef, mz, fg, glen],
                          ["tibial_insertion_tibia", "femoral_insertion_femur", "geometry", "flexion", "pose", "load"],
                          ["element_forces", "Mz", "graft_force", "graft_length"])

    guess = ca.MX.sym("pose_guess", 5, n)
    fix = ca.MX.sym("fixation")
    fix_guess = ca.MX.sym("fixation_guess", 5)
    intact_map = rf_intact.map(n)
    intact_poses = intact_map(guess, ca.vertcat(th_v, ca.repmat(geom_mx, 1, n)))
    if mode == "native":
        kin = intact_poses
    elif mode == "reconstructed":
        x_fix = rf_intact(fix_guess, ca.vertcat(fix, geom_mx))
        r_fix = _rot(fix, x_fix[0], x_fix[1])
        l_fix = ca.norm_2(f_mx - x_fix[2:5] - ca.mtimes(r_fix, t_mx))
        rec_map = rf_rec.map(n)
        kin = rec_map(intact_poses, ca.vertcat(th_v, ca.repmat(ca.vertcat(geom_mx, t_mx, f_mx, l_fix), 1, n)))
    else:
        raise ValueError(f"unknown mode {mode!r}")
    ef, mz, fg, glen = statics(t_mx, f_mx, geom_mx, th_v, kin, load_mx)
    kfun = ca.Function(
        f"kinetostatic_{mode}", [t_mx, f_mx, geom_mx, th_v, fix, load_mx, guess, fix_guess],
        [fg, ef, mz, glen, kin],
        ["tibial_insertion_tibia", "femoral_insertion_femur", "geometry", "flexion", "fixation", "load",
         "pose_guess", "fixation_guess"],
        ["graft_force", "element_forces", "Mz", "graft_length", "pose"])
    return KinetostaticFunctions(kinds, acl_index, n, mode, pose_fn, statics, kfun)


def functions_for(knee: KneeGeometry, n_angles: int, mode: str = "native") -> KinetostaticFunctions:
    return build(topology(knee), knee.element_names.index("ACL"), n_angles, mode)


def load_vector(load) -> np.ndarray:
    return np.concatenate([[load.force], np.asarray(load.point_tibia, dtype=float)])
