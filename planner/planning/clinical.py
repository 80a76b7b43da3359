"""Insertion positions in the clinical reference systems surgeons read.

Tibia: % of the antero-posterior plateau depth (from the anterior edge) and of the
medio-lateral width (from the medial edge), measured along the lines between the plateau
landmarks.  Femur: the quadrant method of Bernard and Hertel on a lateral view (projection
along the femoral Z axis): % of the depth along Blumensaat's line from its deep (posterior)
end, and % of the notch height from that line towards the notch floor.

Landmarks (knee data file, ``[landmarks]``): ``plateau_anterior_tibia``,
``plateau_posterior_tibia``, ``plateau_medial_tibia``, ``plateau_lateral_tibia``,
``blumensaat_deep_femur``, ``blumensaat_shallow_femur``, ``notch_floor_femur``.
"""

from __future__ import annotations

import numpy as np

from anatomy import KneeGeometry

TIBIAL = ("plateau_anterior_tibia", "plateau_posterior_tibia", "plateau_medial_tibia", "plateau_lateral_tibia")
FEMORAL = ("blumensaat_deep_femur", "blumensaat_shallow_femur", "notch_floor_femur")


def has_landmarks(knee: KneeGeometry) -> bool:
    return all(k in knee.landmarks for k in TIBIAL + FEMORAL)


def _along(x, a, b) -> float:
    d = b - a
    return float((x - a) @ d / (d @ d) * 100.0)


def tibial_percent(knee: KneeGeometry, x_tibia) -> dict:
    lm = knee.landmarks
    x = np.asarray(x_tibia, dtype=float)
    return {"ap_depth_percent_from_anterior": _along(x, lm["plateau_anterior_tibia"], lm["plateau_posterior_tibia"]),
            "ml_width_percent_from_medial": _along(x, lm["plateau_medial_tibia"], lm["plateau_lateral_tibia"])}


def femoral_percent(knee: KneeGeometry, x_femur) -> dict:
    lm = knee.landmarks
    sagittal = np.array([1.0, 1.0, 0.0])  # lateral view: drop Z
    x = np.asarray(x_femur, dtype=float) * sagittal
    deep = lm["blumensaat_deep_femur"] * sagittal
    shallow = lm["blumensaat_shallow_femur"] * sagittal
    floor = lm["notch_floor_femur"] * sagittal
    line = (shallow - deep) / np.linalg.norm(shallow - deep)
    height_dir = (floor - deep) - ((floor - deep) @ line) * line
    height = np.linalg.norm(height_dir)
    return {"depth_percent_from_deep": _along(x, deep, shallow),
            "height_percent_from_blumensaat": float((x - deep) @ height_dir / height ** 2 * 100.0)}


def roof_clearance(knee: KneeGeometry, x_tibia_at_extension_femur, x_femur, graft_radius) -> float | None:
    """Roof impingement in full extension, on the lateral view (projection along the femoral Z axis), as
    Howell's criterion reads it (the graft must run posterior to the intercondylar roof with the knee
    extended): the least distance [m] of the graft's axis from Blumensaat's line, on the notch-floor
    side, minus the graft's radius, over the part of the graft beneath the anterior half of the roof
    and its anterior extension (the posterior part of the graft lies against the lateral wall, not
    the roof).  Negative: the graft presses into the roof.  None: no part of the graft lies there."""
    lm = knee.landmarks
    if not all(k in lm for k in FEMORAL):
        return None
    drop = np.array([1.0, 1.0, 0.0])
    deep, shallow, floor = (lm[k] * drop for k in FEMORAL)
    line = shallow - deep
    length = float(np.linalg.norm(line))
    line = line / length
    normal = (floor - deep) - ((floor - deep) @ line) * line
    normal /= np.linalg.norm(normal)  # towards the notch floor: where the graft belongs
    s = np.linspace(0.0, 1.0, 401)[:, None]
    axis = (np.asarray(x_femur) + s * (np.asarray(x_tibia_at_extension_femur) - np.asarray(x_femur))) * drop
    along = (axis - deep) @ line
    under = along >= 0.5 * length
    if not np.any(under):
        return None
    return float(np.min((axis[under] - deep) @ normal) - graft_radius)
