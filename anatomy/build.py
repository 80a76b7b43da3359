"""A patient's knee from scan landmarks (the core of ``aclplan knee build``).

Frames (Grood & Suntay 1983; X anterior, Y proximal, Z to the patient's right -- lateral for a
right knee, medial for a left one, the knee/1 file frame of either side):

* femur: origin midway between the fitted condyle sphere centres; Y towards the hip centre (or a
  femoral shaft point); Z along the epicondylar axis made normal to Y; X = Y x Z;
* tibia (for the scan's flexion only): Y from the ankle centre (or a tibial shaft point) to the
  midpoint of the two plateau fits; the flexion is the angle of that axis about the femoral Z
  axis, theta = atan2(Y_t . X_f, Y_t . Y_f) (R = Rz(-theta) Rx(beta) Ry(gamma)).

The side comes from the anatomy alone (the ACL's tibial insertion is anterior of the PCL's): right
when (proximal x lateral) . anterior > 0.  Everything is written in the femur frame at the scan
pose, which becomes the knee's reference pose (the tibia frame coincides with the femur frame
there, at the measured flexion); lengths are the distances in the scan pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import AclplanError
from .fits import fit_plane, fit_sphere
from .geometry import KneeGeometry
from .landmarks import EITHER, GROUPS, REQUIRED

#: an insertion farther than this from its bone's surface fits (condyle centres, plateaus) is taken for
#: a wrong label [m]: 60 mm, but 130 mm for the MCL's tibial insertion, since the superficial MCL
#: attaches some 60 mm below the joint line and farther in some knees (sancisi2017: 89 mm from its
#: plateau points)
FAR_INSERTION, FAR_INSERTION_BY_LABEL = 60e-3, {"mcl_tibia": 130e-3}


class BuildError(AclplanError):
    """Landmarks from which no knee can be built; the message names the labels."""


@dataclass
class Built:
    knee: KneeGeometry
    provenance: list = field(default_factory=list)  # comment lines for the knee/1 file
    fits: dict = field(default_factory=dict)  # name -> RMS [m]
    side_detected: str = "right"
    scan_flexion: float = 0.0  # [rad]
    from_template: tuple = ()
    unknown_labels: tuple = ()


def _unit(v, what):
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise BuildError(f"{what}: the landmarks coincide")
    return np.asarray(v) / n


def side_of(points) -> str:
    """'right' or 'left' from the anatomy: (proximal x lateral) . anterior."""
    prox = _hip(points) - 0.5 * (points["medial_epicondyle"] + points["lateral_epicondyle"])
    lat = points["lateral_epicondyle"] - points["medial_epicondyle"]
    ant = points["acl_tibia"] - points["pcl_tibia"]
    return "right" if float(np.cross(prox, lat) @ ant) > 0 else "left"


def _hip(points):
    return points["hip_centre"] if "hip_centre" in points else points["femoral_shaft"]


def _ankle(points):
    return points["ankle_centre"] if "ankle_centre" in points else points["tibial_shaft"]


def femur_frame(points, spheres, side):
    """(origin, E): E's columns are the femur frame's X, Y, Z in scan coordinates."""
    origin = 0.5 * (spheres["medial_condyle"].centre + spheres["lateral_condyle"].centre)
    y = _unit(_hip(points) - origin, "femoral long axis (hip centre or shaft point to the condyles)")
    s = 1.0 if side == "right" else -1.0
    z = s * (points["lateral_epicondyle"] - points["medial_epicondyle"])
    z = _unit(z - (z @ y) * y, "epicondylar axis (parallel to the femoral long axis?)")
    return origin, np.column_stack([np.cross(y, z), y, z])


def scan_flexion(points, plateaus, e) -> float:
    """The flexion of the scan pose [rad], from the tibial long axis in the femur frame."""
    top = 0.5 * (plateaus["medial_plateau"] + plateaus["lateral_plateau"])
    yt = e.T @ _unit(top - _ankle(points), "tibial long axis (ankle centre or shaft point to the plateaus)")
    return math.atan2(yt[0], yt[1])


def check_complete(points, groups, template, undefined=frozenset()):
    """Every required label present (all missing ones listed at once), unless a template fills them; a
    required label present only as a point that is not 'defined' is named as such."""
    have = set(points) | {k for k, v in groups.items()}
    missing = [k for k in REQUIRED if k not in have] + ["/".join(pair) for pair in EITHER if not set(pair) & have]
    for m in missing:
        if set(m.split("/")) & set(undefined):
            raise BuildError(f"landmark '{m}' is not 'defined' in the markups (positionStatus): place it in Slicer first")
    if missing and template is None:
        raise BuildError(f"missing landmarks: {', '.join(missing)} (give them, or fill them from a template knee "
                         "with --template)")
    for name, (_, least) in GROUPS.items():
        if name in groups and len(groups[name]) < least:
            raise BuildError(f"'{name}': {len(groups[name])} surface points; at least {least} are needed")
    return missing


def fit_surfaces(groups, plateau: str):
    """Condyle spheres; plateau planes (or concave spheres); name -> fit."""
    out = {}
    for name in ("medial_condyle", "lateral_condyle"):
        if name in groups:
            out[name] = fit_sphere(groups[name], name)
    for name in ("medial_plateau", "lateral_plateau"):
        if name in groups:
            out[name] = fit_sphere(groups[name], name) if plateau == "sphere" else fit_plane(groups[name], name)
    return out


def check_insertions(points, spheres, plateaus):
    """An insertion far from its bone's surface fits is most likely a wrong label."""
    fem = [spheres[k].centre for k in ("medial_condyle", "lateral_condyle") if k in spheres]
    tib = [plateaus[k] for k in ("medial_plateau", "lateral_plateau") if k in plateaus]
    for label, x in points.items():
        ref = fem if label.endswith("_femur") else tib if label.endswith(("_tibia", "_fibula")) else None
        if ref:
            d = min(float(np.linalg.norm(x - r)) for r in ref)
            limit = FAR_INSERTION_BY_LABEL.get(label.lower(), FAR_INSERTION)
            if d > limit:
                bone = "condyle centres" if ref is fem else "plateaus"
                raise BuildError(f"'{label}' lies {d * 1e3:.0f} mm from the {bone} (more than {limit * 1e3:.0f} mm): "
                                 "a wrong label or a point on the wrong bone?")


__all__ = ["BuildError", "Built", "FAR_INSERTION", "check_complete", "check_insertions", "femur_frame", "fit_surfaces",
           "scan_flexion", "side_of"]
