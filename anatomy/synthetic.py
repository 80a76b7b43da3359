"""Synthetic scan landmarks of a knee (for the example patient and the frame-invariance tests): a
knee/1 geometry placed in scanner coordinates, at a chosen pose, optionally as a left knee, with
surface points sampled on its condyles and plateaus and a little noise.  Not a real person's data.

The frame landmarks are laid so that ``aclplan knee build`` recovers the knee's own femur frame:
epicondyles on the femoral Z axis through the midpoint of the condyle sphere centres (40 mm each
side), the hip centre 400 mm up the femoral Y axis, the ankle centre 380 mm down the tibial Y axis
from the midpoint of the plateau samples.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import MIRROR, KneeGeometry
from .markups import SCHEMA, ScanFrame

#: the scanner placement of a knee frame (X anterior -> -y, Y proximal -> +z, Z patient's right -> -x), LPS
SUPINE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _cap(centre, radius, n, down):
    """n points on the sphere's cap facing ``down`` (a unit vector), spread by a Fibonacci spiral."""
    k = np.arange(n) + 0.5
    cos_t = 1.0 - k / n * 0.8  # the cap within ~78 deg of the pole
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    sin_t = np.sqrt(1.0 - cos_t ** 2)
    a = np.cross(down, [1.0, 0.0, 0.0] if abs(down[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(down, a)
    dirs = cos_t[:, None] * down + sin_t[:, None] * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    return centre + radius * dirs


def _ring(point, normal, radius, n):
    """n points on a circle in the plane (centroid = point exactly)."""
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    phi = 2 * math.pi * np.arange(n) / n
    return point + radius * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)


def _ellipse(fp, n=24):
    phi = 2 * math.pi * np.arange(n) / n
    short = np.cross(fp.normal, fp.axis_long)
    return fp.centre + fp.semi_axes[0] * np.cos(phi)[:, None] * fp.axis_long + fp.semi_axes[1] * np.sin(phi)[:, None] * short


def landmarks_of(knee: KneeGeometry, pose_r=np.eye(3), pose_p=np.zeros(3), n_condyle=20, n_plateau=10):
    """(points {label: x}, groups {name: (k, 3)}, curves {name: (k, 3)}) in the femur frame at the pose
    (computation frame, metres); tibial points moved by x_femur = p + R x_tibia."""
    tib = lambda x: pose_p + np.asarray(x) @ pose_r.T  # noqa: E731
    pts = {}
    for lig in knee.ligaments:
        pts[f"{lig.name}_femur"], pts[f"{lig.name}_tibia"] = lig.femur, tib(lig.tibia)
    groups, plateau_mid = {}, []
    for c in knee.contacts:
        groups[f"{c.name}_condyle"] = _cap(c.sphere_centre_femur, c.radius, n_condyle, np.array([-0.3, -1.0, 0.0]) / math.hypot(0.3, 1.0))
        if c.kind == "sphere_on_plane":
            ring = _ring(c.plane_point_tibia, c.plane_normal_tibia, 8e-3, n_plateau)
        else:
            ring = _cap(c.tibial_centre_tibia, c.tibial_radius, n_plateau, np.array([0.0, -1.0, 0.0]))
        plateau_mid.append(ring.mean(axis=0))
        groups[f"{c.name}_plateau"] = tib(ring)
    origin = 0.5 * (knee.contacts[0].sphere_centre_femur + knee.contacts[1].sphere_centre_femur)
    pts["medial_epicondyle"] = origin - np.array([0.0, 0.0, 40e-3])  # computation frame: Z lateral
    pts["lateral_epicondyle"] = origin + np.array([0.0, 0.0, 40e-3])
    pts["hip_centre"] = origin + np.array([0.0, 400e-3, 0.0])
    mid = 0.5 * (plateau_mid[0] + plateau_mid[1])
    pts["ankle_centre"] = tib(mid - np.array([0.0, 380e-3, 0.0]))
    for k, v in knee.landmarks.items():
        pts[k.rsplit("_", 1)[0]] = v if k.endswith("_femur") else tib(v)
    curves = {}
    for which, fp in knee.footprints.items():
        outline = _ellipse(fp)
        curves[f"ACL_{which}_footprint"] = tib(outline) if fp.frame == "tibia" else outline
    return pts, groups, curves


def markups_document(knee: KneeGeometry, rotation=SUPINE, origin=np.zeros(3), side="right", system="LPS", units="mm",
                     noise=0.0, rng=None, pose=None, extra_curves=None) -> dict:
    """A Slicer markups document of the knee's landmarks in a scanner: ``rotation`` and ``origin`` (LPS
    metres) place the knee file frame (a left knee: the mirror image); ``pose`` = (R, p) of the scan."""
    rng = rng or np.random.default_rng(0)
    r, p = pose if pose is not None else (np.eye(3), np.zeros(3))
    pts, groups, curves = landmarks_of(knee, r, p)
    curves.update(extra_curves or {})
    m = MIRROR if side == "left" else np.eye(3)
    frame = ScanFrame(system, units)

    def scan(x):
        x = np.atleast_2d(x) @ m.T @ np.asarray(rotation).T + origin
        return frame.to_file(x + noise * rng.standard_normal(x.shape))

    cps = [(lab, scan(x)[0]) for lab, x in pts.items()]
    cps += [(f"{name}_{i + 1}", y) for name, g in groups.items() for i, y in enumerate(scan(g))]
    doc = {"@schema": SCHEMA, "markups": [_markup("Fiducial", "landmarks", cps, system, units)]}
    for name, c in curves.items():
        doc["markups"].append(_markup("ClosedCurve", name, [(f"{name}-{i + 1}", y) for i, y in enumerate(scan(c))],
                                      system, units))
    return doc


def _markup(kind, name, cps, system, units):
    return {"type": kind, "name": name, "coordinateSystem": system, "coordinateUnits": units,
            "controlPoints": [{"id": str(i + 1), "label": lab, "position": [float(v) for v in x],
                               "positionStatus": "defined"} for i, (lab, x) in enumerate(cps)]}
