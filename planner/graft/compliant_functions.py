"""The compliant graft as a CasADi Function of its insertions, pretension and fixation angle, with
exact derivatives (the implicit function theorem through one Newton rootfinder).

Unknowns: the fixation state (q, contact forces lambda) and the graft's slack length L0, and at
every grid angle the unloaded and the loaded state (q, lambda); on a knee with fibres over tibial ellipsoids
also every state's planes of those paths (after all the states; see
:func:`planner.model.ellipsoid_wrap.plane_terms`).  Equations: the stationarity of the
Lagrangian and closed contacts (gap = 0) at every state (with dL/dpsi = 0 for the planes), and
"graft force = pretension" at the unloaded fixation state.  The contacts are assumed closed (as at every state of the default knees
under the drawer); a solution with a negative contact force, a slack graft at fixation or an
unconverged Newton is not a number: the outputs are then +inf (``ok`` says which).  The guesses come
from the exact path (:func:`planner.graft.compliant_graft.compliant_graft`), which the tests also
check the Function against.
"""

from __future__ import annotations

import numpy as np

from ..model import fibres as law
from ..model.compliant import LOAD_SIZE, CompliantKnee, parameters

_CACHE: dict = {}
#: the planes of the paths over tibial ellipsoids as unknowns of the rootfinder (False: their Newton iteration unrolled
#: into the residual, as before; the benchmark's baseline)
PLANES_AS_UNKNOWNS = True


def state_sizes(nc: int) -> tuple[int, int]:
    """(unknowns of the fixation part: q, lambda (nc), L0, the passive pose (5); unknowns per grid angle: the
    unloaded and the loaded q and lambda) for a knee of nc contacts."""
    return 11 + nc, 2 * (5 + nc)


def _key(knee, flexion, load, fixed):
    geom = np.concatenate([np.concatenate([f.femur, f.tibia, [f.stiffness, f.slack_length]]) for f in fixed])
    return (knee.name, geom.tobytes(), np.asarray(flexion).tobytes(), float(load), knee.compliance, PLANES_AS_UNKNOWNS)


def _state(ca, ck, p, q, lam, planes=None):
    """(stationarity, gaps, strains, load point, R) of one state; with the planes of its ellipsoid paths (unknowns)
    their equations are appended to the stationarity."""
    if planes is None:
        out = ck.evaluate(q=q, p=p, lam=lam)
        return out["residual"], out["gap"], out["strain"], out["load_point"], out["R"]
    out = ck.plane_functions[0](q=q, p=p, lam=lam, planes=planes)
    return (ca.vertcat(out["residual"], out["plane_equations"]), out["gap"], out["strain"], out["load_point"],
            out["R"])


def _n_planes(ck) -> int:
    return ck.n_planes if PLANES_AS_UNKNOWNS else 0


def _planes(x, n_prefix, n_planes, state):
    """The planes of state ``state`` (0 fixation, 1 + 2 j / 2 + 2 j unloaded / loaded at angle j) in x, or None."""
    return x[n_prefix + state * n_planes:n_prefix + (state + 1) * n_planes] if n_planes else None


def _plane_guess(ca, ck, p_of, g, flexion, fix, nc):
    """The planes Newton starts from, of every state of the guess g (the states' layout without planes): the
    planes depend on the geometry alone (flexion, q, insertions), not on the load or the graft's slack length."""
    head, per = state_sizes(nc)
    guess, zs, l0 = ck.plane_functions[1], np.zeros(3), g[5 + nc]
    out = [guess(g[0:5], p_of(fix, 0.0, zs, zs, l0))]
    for j, theta in enumerate(flexion):
        o, p = head + per * j, p_of(theta, 0.0, zs, zs, l0)  # the unloaded and the loaded state's planes alike
        out += [guess(g[o:o + 5], p), guess(g[o + 5 + nc:o + 10 + nc], p)]
    return ca.vertcat(*out)


def _parameters(ca, template, ck, point, comp, kc, t, f, stiff):
    """p(theta, force, d, c, l0): the state parameters with the graft (last fibre) symbolic."""
    nf = len(ck.fibres)
    base = parameters(template, ck.fibres, 0.0, force=0.0, point=point, compression=comp, contact_stiffness=kc)
    ng = len(base) - 1 - 2 * nf - LOAD_SIZE
    from ..model import elements as el
    from ..model.compliant import topology

    kinds = topology(template, ck.fibres).fibre_kinds
    assert kinds[-1] == "ligament"  # the graft is the last fibre, straight: (tibia, femur, length) in the geometry
    g0 = el.geometry_size(kinds[:-1])

    def p_of(theta, force, d, c, l0):
        geom = ca.vertcat(base[1:1 + g0], t, f, 0.0, base[1 + g0 + 7:1 + ng])
        return ca.vertcat(theta, geom, ca.vertcat(base[1 + ng:ng + nf], l0), ca.vertcat(base[1 + ng + nf:ng + 2 * nf], stiff * l0),
                          force, point, d, comp, c, kc)
    return p_of


def _system(ca, knee, ck, p_of, x, flexion, load, tens, fix, stiff):
    """(equations, graft forces, ATTs, contact forces) of the unknowns x."""
    from ..model import elements as el
    from ..model.backend import casadi_ops
    from ..model.kinematics import KneeMotion
    from .functions import functions_for, geometry_vector

    nc = len(knee.contacts)
    head, per = state_sizes(nc)
    n0, npl = head + per * len(flexion), _n_planes(ck)
    qf, lf, l0, xp = x[0:5], x[5:5 + nc], x[5 + nc], x[6 + nc:11 + nc]
    rigid = functions_for(knee, 1, "native").closure  # the passive pose at the (symbolic) fixation angle
    c_fix = el.rotation(casadi_ops(), fix, xp[0], xp[1], knee.reference_flexion)[:, 1]
    r, g, eps, _, _ = _state(ca, ck, p_of(fix, 0.0, np.zeros(3), c_fix, l0), qf, lf, _planes(x, n0, npl, 0))
    # the fixation's last equation: the graft's force is the pretension, or with none the graft is just taut there
    # (strain zero: any longer slack length would carry no force either)
    last = ca.if_else(tens > 0, law.force(eps[-1], stiff * l0, ca.if_else) - tens, eps[-1])
    eqs, forces, atts, lams = [rigid(xp, fix, geometry_vector(knee)), r, g, last], [], [], [lf]
    motion = KneeMotion(knee)
    for j, theta in enumerate(flexion):
        c = motion.pose(theta).R @ np.array([0.0, 1.0, 0.0])
        o = head + per * j
        q0, l0s, q1, l1s = x[o:o + 5], x[o + 5:o + 5 + nc], x[o + 5 + nc:o + 10 + nc], x[o + 10 + nc:o + per]
        r0, g0_, _, xp0, rot0 = _state(ca, ck, p_of(theta, 0.0, np.zeros(3), c, l0), q0, l0s, _planes(x, n0, npl, 1 + 2 * j))
        r1, g1, eps1, xp1, _ = _state(ca, ck, p_of(theta, load, rot0[:, 0], c, l0), q1, l1s, _planes(x, n0, npl, 2 + 2 * j))
        eqs += [r0, g0_, r1, g1]
        forces.append(law.force(eps1[-1], stiff * l0, ca.if_else))
        atts.append(ca.dot(rot0[:, 0], xp1 - xp0))
        lams += [l0s, l1s]
    return eqs, forces, atts, lams


def build(knee, flexion, load=110.0):
    """The Function (tibial_insertion_tibia[3], femoral_insertion_femur[3], pretension, fixation, stiffness,
    guess) -> (graft_force[1xn], att[1xn], ok, states) for this knee (cached on everything baked in)."""
    import casadi as ca

    from .compliant_graft import _graft_knee

    fixed = tuple(f for f in knee.fibres if f.ligament != "ACL")
    key = _key(knee, flexion, load, fixed)
    if key in _CACHE:
        return _CACHE[key]
    template = _graft_knee(knee, np.zeros(3), np.array([0.0, 0.03, 0.0]), 1.0, 0.03)
    ck = CompliantKnee(template)
    n = len(flexion)
    t, f, tens, fix, stiff = (ca.MX.sym(nm, sz) for nm, sz in (("t", 3), ("f", 3), ("pretension", 1), ("fixation", 1),
                                                                 ("stiffness", 1)))
    p_of = _parameters(ca, template, ck, np.asarray(knee.compliance.load_point_tibia), knee.compliance.joint_compression,
                       knee.compliance.contact_stiffness, t, f, stiff)
    head, per = state_sizes(len(knee.contacts))
    n0 = head + per * n
    x = ca.MX.sym("x", n0 + (1 + 2 * n) * _n_planes(ck))  # the states, then their ellipsoid paths' planes
    eqs, forces, atts, lams = _system(ca, knee, ck, p_of, x, flexion, load, tens, fix, stiff)
    params = ca.vertcat(t, f, tens, fix, stiff)
    # one SX graph (expanded from the calls of the state Functions): its Jacobian is several times
    # cheaper to evaluate than the MX graph's
    residual = ca.Function("compliant_graft_residual", [x, params], [ca.vertcat(*eqs)]).expand()
    rf = ca.rootfinder("compliant_graft_states", "newton", residual, {"error_on_fail": False, "abstol": 1e-10,
                                                                       "max_iter": 30, "show_eval_warnings": False})
    guess = ca.MX.sym("guess", n0)
    start = ca.vertcat(guess, _plane_guess(ca, ck, p_of, guess, flexion, fix, len(knee.contacts))) if _n_planes(ck) else guess
    sol = rf(start, params)
    # the outputs as SX too (about twice as fast to evaluate and differentiate as the MX calls)
    outs = ca.Function("outputs", [x, params], [ca.vertcat(*forces).T, ca.vertcat(*atts).T,
                                                ca.mmax(ca.fabs(ca.vertcat(*eqs))), ca.mmin(ca.vertcat(*lams))]).expand()
    force, att, worst, least = outs(sol, params)
    ok = (worst < 1e-6) * (least >= 0)
    fn = ca.Function("compliant_graft", [t, f, tens, fix, stiff, guess], [force / ok, att / ok, ok, sol[:n0]],
                     ["tibial_insertion_tibia", "femoral_insertion_femur", "pretension", "fixation", "stiffness",
                      "guess"], ["graft_force", "att", "ok", "states"])
    _CACHE[key] = (fn, n)
    return _CACHE[key]
