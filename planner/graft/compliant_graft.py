"""A graft in the compliant knee (the exact path, one insertion pair): a fibre of its own stiffness,
fixed with a pretension at the fixation flexion, in place of the ACL's bundles.

The graft's slack length is the one that gives the pretension in the unloaded reconstructed knee
at the fixation angle: a scalar root (scipy's brentq) of graft force minus pretension, each value
an unloaded equilibrium of the compliant model, bracketed outwards from a closed-form guess.  Then at every flexion the unloaded equilibrium and
the drawer, as for the intact knee: graft force and ATT, next to the intact knee's ACL force and ATT.
Figures for the defaults (elastic_ligaments.md): most studies tension a graft with about 90 N and
favour fixation at 30 deg (review, PMC7923495); a 4-strand hamstring construct with button
fixation is about 171 N/mm (cadaveric construct studies).  This is the reference path on which a
batched evaluator and the compliant planning mode will rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from anatomy import AclplanError, Fibre, KneeGeometry

from ..model import fibres as law
from ..model.compliant import CompliantKnee
from ..model.drawer import drawer, modified_reference
from ..model.kinematics import KneeMotion

DEFAULT_STIFFNESS = 171e3  # [N/m], 4-strand hamstring construct
DEFAULT_PRETENSION = 90.0  # [N]
DEFAULT_FIXATION = math.radians(30.0)


class CompliantGraftError(AclplanError):
    """A graft that cannot be fixed or evaluated in the compliant knee (named)."""


@dataclass(frozen=True)
class CompliantGraftResult:
    flexion: np.ndarray  # (n,) [rad]
    graft_force: np.ndarray  # (n,) [N], NaN where the state failed
    att: np.ndarray  # (n,) [m]
    intact_acl_force: np.ndarray  # (n,) [N]
    intact_att: np.ndarray  # (n,) [m]
    ok: np.ndarray  # (n,) bool
    status: tuple
    slack_length: float  # [m]
    pretension: float  # [N], achieved at fixation
    fixation: float  # [rad]
    #: (n,) [N] the graft's force in the unloaded state at each angle: the pretension that, fixed at that angle, gives
    #: the same slack length -- the same graft at every angle (0 where the graft is slack there: no pretension does)
    rest_force: np.ndarray = None


def _graft_knee(knee, t, f, stiffness, slack):
    graft = Fibre("graft", "graft", np.asarray(f, float), np.asarray(t, float), stiffness * slack, 0.0, slack)
    return replace(knee, fibres=tuple(x for x in knee.fibres if x.ligament != "ACL") + (graft,))


def graft_reference(knee, flexion, motion):
    """The rest reference (n, 5) of the reconstructed knee's unloaded states at the flexion angles: the passive poses,
    or the intact knee's rest where the knee's ``rest_reference`` is "intact" (:func:`planner.model.drawer.rest_reference`)."""
    flexion = np.atleast_1d(np.asarray(flexion, float))
    return modified_reference(knee, flexion, motion.poses(flexion), motion)


def _fixation_force(knee, t, f, stiffness, slack, fixation, motion, length=False, reference=None):
    """The graft's force [N] in the unloaded fixation state with the given slack length (with ``length``: its
    length there [m]); ``reference``: the rest reference at the fixation angle (default :func:`graft_reference`)."""
    reference = graft_reference(knee, [fixation], motion) if reference is None else reference
    sim = drawer(CompliantKnee(_graft_knee(knee, t, f, stiffness, slack)), [fixation], [0.0], motion=motion,
                 reference=reference)  # a graft knee: drawer.default_hold_distance
    if not sim.ok[0, 0]:
        raise CompliantGraftError(f"{_pair_text(t, f)}: unloaded knee at fixation failed ({sim.status[0][0]})")
    if length:
        return float(sim.slack_lengths[-1] * (1.0 + sim.fibre_strains[0, 0, -1]))
    return float(sim.rest_fibre_forces[0, -1])


def _pair_text(t, f):
    return (f"graft t={np.round(np.asarray(t) * 1e3, 2).tolist()} mm, "
            f"f={np.round(np.asarray(f) * 1e3, 2).tolist()} mm")


def slack_from_tension(length, tension, stiffness) -> float:
    """The slack length L0 [m] at which a graft of length L [m] and stiffness S [N/m] (k = S L0)
    carries the tension T [N]: T = S L0 phi(eps) with L0 = L / (1 + eps), phi the Blankevoort law
    per unit k; phi(eps) / (1 + eps) increases with eps, so the root is unique (closed forms)."""
    a = tension / (stiffness * length)  # = phi(eps) / (1 + eps)
    el = law.EPS_L
    eps = 2.0 * el * a + math.sqrt(4.0 * el * el * a * a + 4.0 * el * a)  # toe: eps^2 / (4 el) = a (1 + eps)
    if eps > 2.0 * el:
        if a >= 1.0:
            raise CompliantGraftError(f"a pretension of {tension:g} N would stretch a {stiffness * 1e-3:g} N/mm graft "
                                      "to twice its length")
        eps = (a + el) / (1.0 - a)  # linear: eps - el = a (1 + eps)
    return length / (1.0 + eps)


#: the bracket's first relative step from a slack length guessed by the graft's length in the passive pose, and from
#: one another method gives (the batch's: it agrees with this path to ~1e-10 relative; the root is then taken to
#: 1e-13 m instead of 1e-10 m, a bracket narrower than the guess's own distance from it)
FIRST_STEP, GIVEN_FIRST_STEP = 0.002, 1e-8


def slack_length_for(knee, t, f, stiffness, pretension, fixation, motion=None, guess=None, reference=None) -> float:
    """The graft slack length [m] giving ``pretension`` [N] at the unloaded fixation state (a pretension of zero:
    the graft just taut there, its length in the state of the knee it does not pull on).

    The first guess is ``guess`` (another method's answer) or the slack length for the graft's length in the passive
    pose; the bracket of the root (scipy's brentq) grows from there in steps that double, so that it never reaches far
    into slack grafts (with which a cruciate-deficient knee may not be held at rest at all).  ``reference``: the rest
    reference at the fixation angle where the caller has it (default :func:`graft_reference`)."""
    from scipy.optimize import brentq

    motion = motion or KneeMotion(knee)
    pose = motion.pose(fixation)
    length = float(np.linalg.norm(np.asarray(f) - pose.tibia2femur(t)))
    ref = graft_reference(knee, [fixation], motion) if reference is None else reference
    if not pretension > 0:  # just taut: its length in the fixation state it does not pull on (a slack graft's)
        return _fixation_force(knee, t, f, stiffness, 2.0 * length, fixation, motion, length=True, reference=ref)
    given = guess is not None
    first = GIVEN_FIRST_STEP if given else FIRST_STEP
    guess = float(guess) if given else slack_from_tension(length, pretension, stiffness)
    g = lambda s: _fixation_force(knee, t, f, stiffness, s, fixation, motion, reference=ref) - pretension  # noqa: E731
    g0 = g(guess)
    if g0 == 0.0:
        return guess
    step = 1.0 if g0 > 0 else -1.0  # too much force: lengthen the graft
    for k in range(30 if given else 12):
        s = guess * (1.0 + step * min(first * 2 ** k, 0.5))
        try:
            gs = g(s)
        except CompliantGraftError as exc:
            raise CompliantGraftError(f"no slack length gives {pretension:g} N at fixation: with a slack length of "
                                      f"{s * 1e3:.2f} mm {str(exc).split(': ', 1)[1]}") from None
        if np.sign(gs) != np.sign(g0):
            return brentq(g, min(guess, s), max(guess, s), xtol=1e-13 if given else 1e-10)
        guess, g0 = s, gs
    raise CompliantGraftError(f"{_pair_text(t, f)}: no slack length gives {pretension:g} N at fixation")


def compliant_graft(knee: KneeGeometry, t, f, flexion, stiffness=DEFAULT_STIFFNESS, pretension=DEFAULT_PRETENSION,
                    fixation=DEFAULT_FIXATION, load=110.0, intact=None, slack_guess=None) -> CompliantGraftResult:
    """Graft force and ATT over ``flexion`` [rad] for the graft t (tibia frame) - f (femur frame) [m]
    (``intact``: the intact knee's (ACL force, ATT) over the same grid and load, when already computed;
    ``slack_guess``: where the slack length's root search starts, another method's answer)."""
    if stiffness <= 0:
        raise CompliantGraftError(f"graft stiffness must be positive (got {stiffness:g} N/m)")
    if pretension < 0:
        raise CompliantGraftError(f"graft pretension must not be negative (got {pretension:g} N)")
    motion = KneeMotion(knee)
    try:
        motion.check_reachable([fixation])
    except AclplanError as exc:
        raise CompliantGraftError(f"fixation: {exc}") from None
    ref_fix = graft_reference(knee, [fixation], motion)  # for the slack search and the pretension reached
    slack = slack_length_for(knee, t, f, stiffness, pretension, fixation, motion, slack_guess, ref_fix)
    flexion = np.atleast_1d(np.asarray(flexion, float))
    sim = drawer(CompliantKnee(_graft_knee(knee, t, f, stiffness, slack)), flexion, [load], motion=motion,
                 reference=graft_reference(knee, flexion, motion))
    if intact is None:
        sim_i = drawer(CompliantKnee(knee), flexion, [load], motion=motion)
        intact = sim_i.ligament_forces["ACL"][:, 0], sim_i.att[:, 0]
    return CompliantGraftResult(flexion, sim.ligament_forces["graft"][:, 0], sim.att[:, 0], intact[0], intact[1],
                                sim.ok[:, 0], tuple(r[0] for r in sim.status), slack,
                                _fixation_force(knee, t, f, stiffness, slack, fixation, motion, reference=ref_fix), fixation,
                                np.where(sim.ok[:, 0], sim.rest_fibre_forces[:, sim.fibre_names.index("graft")], np.nan))


def exact_states(knee, t, f, flexion, stiffness=DEFAULT_STIFFNESS, pretension=DEFAULT_PRETENSION,
                 fixation=DEFAULT_FIXATION, load=110.0) -> np.ndarray:
    """The exact path's states packed as the CasADi Function's unknowns (a starting point for its
    Newton): fixation state q, lambda, slack length, the passive pose at fixation, then per angle the
    unloaded and loaded q, lambda."""
    motion = KneeMotion(knee)
    slack = slack_length_for(knee, t, f, stiffness, pretension, fixation, motion)
    ck = CompliantKnee(_graft_knee(knee, t, f, stiffness, slack))
    comp, point = knee.compliance.joint_compression, knee.compliance.load_point_tibia
    pose_f = motion.pose(fixation)
    s_fix = ck.solve(fixation, pose_f.coordinates, point=point, compression=comp, comp_direction=pose_f.R[:, 1])
    out = [s_fix.q, s_fix.contact_forces, [slack], pose_f.coordinates]
    for theta in np.atleast_1d(flexion):
        pose = motion.pose(theta)
        s0 = ck.solve(theta, pose.coordinates, point=point, compression=comp, comp_direction=pose.R[:, 1])
        s1 = ck.solve(theta, s0.q, force=load, point=point, direction=s0.R[:, 0], compression=comp,
                      comp_direction=pose.R[:, 1])
        out += [s0.q, s0.contact_forces, s1.q, s1.contact_forces]
    return np.concatenate([np.ravel(v) for v in out])
