"""The five-link rigid version of a knee that has measured ligament strands (the seed method's mechanism on a
measured knee): one isometric fibre per ligament, chosen on the compliant knee's own passive motion.

Rule (fixed before any comparison):

1. the compliant knee's unloaded states over ``FLEXION`` (0-90 deg by 5 deg; the joint compression along the
   tibia's long axis of the previous state, continuation from the reference pose): its passive motion;
2. for the ACL, the PCL and the MCL, every candidate fibre from a point of the ligament's femoral insertion to a
   point of its tibial one -- the strands' insertion points and each bundle's centroid on either bone -- and its
   length change (max - min) along that motion;
3. per ligament the ``TOP`` most nearly isometric candidates, each fibre's length its length at the compliant
   knee's 0 deg rest state; of their combinations, those whose five-link mechanism (with the knee's two contacts)
   moves over the whole of 0-90 deg with 5 deg to spare below 0, and of these the one whose passive motion stays closest to the compliant one
   (the least largest distance of the tibial origin over the angles).

The rigid passive motion runs near, not on, the compliant one (three fibres and two spheres cannot follow 55
strands exactly): :func:`isometric_links` reports the largest distance (the drawer's "held at rest" test allows
6 mm).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from anatomy import AclplanError, Ligament

FLEXION = np.radians(np.arange(0.0, 95.0, 5.0))
LIGAMENTS = ("ACL", "PCL", "MCL")
TOP = 5
#: the mechanism must move this far below 0 deg, so that it still assembles at 0 deg when a study moves the
#: contacts by a cartilage thickness (the fibre lengths are the 0 deg rest's: a combination at the edge of its
#: range there fails with the slightest change)
RANGE_MARGIN = math.radians(5.0)


class IsometricError(AclplanError):
    """No rigid version by the rule: the compliant knee not at rest, a ligament missing, no combination that moves."""


@dataclass(frozen=True)
class RigidVersion:
    ligaments: tuple  # the three Ligament elements
    names: tuple  # per ligament: "femoral point -> tibial point" of the chosen candidate
    length_change: tuple  # per ligament, along the compliant passive motion [m]
    reachable: tuple  # the mechanism's reachable range [rad]
    max_distance: float  # largest distance of the rigid passive pose from the compliant one over FLEXION [m]
    tried: int  # combinations tried


def passive_motion(knee, flexion=FLEXION):
    """The compliant knee's unloaded states (continuation from the reference pose); an error names the angle
    where a state fails."""
    from .compliant import CompliantKnee

    ck = CompliantKnee(knee)
    q, c, out = np.zeros(5), np.array([0.0, 1.0, 0.0]), []
    for theta in flexion:
        s = ck.solve(theta, q, compression=knee.compliance.joint_compression, comp_direction=c)
        if not s.ok:
            raise IsometricError(f"the compliant knee's unloaded state at {math.degrees(theta):.0f} deg "
                                 f"{'is unstable' if s.converged else 'did not converge'} "
                                 f"({f'{s.failure}; ' if not s.converged else ''}IPOPT: {s.status}): no passive "
                                 "motion to choose isometric fibres on")
        out.append(s)
        q, c = s.q, s.R @ np.array([0.0, 1.0, 0.0])
    return out


def _candidates(knee, lig, states):
    fibres = [f for f in knee.fibres if f.ligament == lig]
    if not fibres:
        raise IsometricError(f"knee '{knee.name}' has no {lig} fibres: the rigid version needs an isometric {lig}")
    bundles = list(dict.fromkeys(f.bundle or f.ligament for f in fibres))
    fem = [(f.name, f.femur) for f in fibres] + [(f"{b} centroid", np.mean([f.femur for f in fibres if (f.bundle or f.ligament) == b], axis=0)) for b in bundles]
    tib = [(f.name, f.tibia) for f in fibres] + [(f"{b} centroid", np.mean([f.tibia for f in fibres if (f.bundle or f.ligament) == b], axis=0)) for b in bundles]
    rot = np.array([s.R for s in states])
    pos = np.array([s.q[2:5] for s in states])
    out = []
    for (nf, a), (nt, b) in itertools.product(fem, tib):
        lengths = np.linalg.norm(a - (pos + rot @ b), axis=1)
        out.append((float(lengths.max() - lengths.min()), f"{nf} -> {nt}", a, b, float(lengths[0])))
    out.sort(key=lambda c: c[0])
    return out[:TOP]


def isometric_links(knee, flexion=FLEXION) -> RigidVersion:
    """The rigid version of ``knee`` by the module's rule (its reference flexion must be 0, the first angle)."""
    from .closure import KinematicsError
    from .kinematics import KneeMotion

    if not (abs(knee.reference_flexion) < 1e-12 and abs(flexion[0]) < 1e-12):
        raise IsometricError("the rule takes the fibre lengths at the 0 deg rest state: the knee's reference flexion "
                             "and the first angle must be 0 deg")
    states = passive_motion(knee, flexion)
    cands = [_candidates(knee, lig, states) for lig in LIGAMENTS]
    combos = list(itertools.product(*cands))
    lo, hi = float(flexion[0]), float(flexion[-1])
    best = None
    for combo in combos:
        links = tuple(Ligament(lig, c[2], c[3], c[4]) for lig, c in zip(LIGAMENTS, combo))
        try:
            motion = KneeMotion(replace(knee, ligaments=links))
            r = motion.reachable_range
            if not (r[0] <= lo - RANGE_MARGIN and r[1] >= hi - 1e-9):
                continue
            poses = motion.poses(flexion)
        except KinematicsError:
            continue
        dist = max(float(np.linalg.norm(p.p - s.q[2:5])) for p, s in zip(poses, states))
        if best is None or dist < best.max_distance:
            best = RigidVersion(links, tuple(c[1] for c in combo), tuple(c[0] for c in combo), tuple(r), dist, len(combos))
    if best is None:
        raise IsometricError(f"no combination of the {TOP} most nearly isometric ACL, PCL and MCL fibres gives a mechanism "
                             f"that moves over {math.degrees(lo - RANGE_MARGIN):g}-{math.degrees(hi):g} deg "
                             f"({len(combos)} tried)")
    return best
