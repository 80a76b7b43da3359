"""Insertion positions in the clinical reference systems surgeons read, and the clinical limits of a
tunnel plan (roof, back wall, the bone's outline) as numbers and as constraints.

Tibia: % of the antero-posterior plateau depth (from the anterior edge) and of the
medio-lateral width (from the medial edge), measured along the lines between the plateau
landmarks.  Femur: the quadrant method of Bernard and Hertel on a lateral view (projection
along the femoral Z axis): % of the depth along Blumensaat's line from its deep (posterior)
end, and % of the notch height from that line towards the notch floor.

Landmarks (knee data file, ``[landmarks]``): ``plateau_anterior_tibia``,
``plateau_posterior_tibia``, ``plateau_medial_tibia``, ``plateau_lateral_tibia``,
``blumensaat_deep_femur``, ``blumensaat_shallow_femur``, ``notch_floor_femur``.

Limits (see ``clinical_criteria.md`` in the README's sources):

* roof impingement (Howell and Taylor 1993: with the knee in maximal extension the graft must run
  posterior to the intercondylar roof; grafts wholly anterior to it failed 4 of 4, partly anterior
  4 of 14, wholly posterior 3 of 29): on the lateral view, the least distance of the graft's axis
  from Blumensaat's line on the notch-floor side, over the part of the graft beneath the anterior
  half of the roof and its anterior extension, minus the graft's radius.  The axis is a segment, its
  distances from the line and along it are linear in the segment's parameter, so the least distance
  lies at an end of that part: a closed form (:class:`LateralView`), the same in numpy and CasADi;
* the femoral back wall (a rim of about 2-2.5 mm of bone behind the tunnel: Piefer et al. 2012, a
  blown-out wall rules out interference-screw fixation): the tunnel's edge at least ``back_wall``
  anterior to the deep border of the notch (0 % depth), on the lateral view;
* the femoral tunnel below Blumensaat's line (inside the notch) and within the grid; the tibial
  tunnel inside the plateau's outline (the ellipse through its four landmarks, as an inscribed
  polygon: conservative by its sagitta, 0.1 mm on a 50 mm plateau).

The bone's limits become :class:`~planner.planning.regions.Clip` half-planes of the regions (a
lateral-view half-plane is a half-plane of any region plane: the projection is affine).
"""

from __future__ import annotations

import math

import numpy as np

from anatomy import KneeGeometry

TIBIAL = ("plateau_anterior_tibia", "plateau_posterior_tibia", "plateau_medial_tibia", "plateau_lateral_tibia")
FEMORAL = ("blumensaat_deep_femur", "blumensaat_shallow_femur", "notch_floor_femur")
#: the part of the roof under which the graft must clear it: from this fraction of its length on (Howell)
ROOF_FROM = 0.5
#: sides of the polygon inscribed in the plateau's outline
PLATEAU_SIDES = 32
#: a height [m] under the roof that never wins the least of the candidates: "this candidate does not apply"
ROOF_NONE = 1e3
DROP = np.array([1.0, 1.0, 0.0])  # the lateral view: drop the femoral Z axis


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


class LateralView:
    """The femoral notch on a lateral view: Blumensaat's line from its deep end (unit ``line``, length
    ``length``), the unit ``normal`` towards the notch floor and the notch ``height`` [m]."""

    def __init__(self, knee: KneeGeometry):
        deep, shallow, floor = (np.asarray(knee.landmarks[k], float) * DROP for k in FEMORAL)
        self.deep = deep
        d = shallow - deep
        self.length = float(np.linalg.norm(d))
        self.line = d / self.length
        h = (floor - deep) - ((floor - deep) @ self.line) * self.line
        self.height = float(np.linalg.norm(h))
        self.normal = h / self.height

    def coordinates(self, x_femur):
        """(along the line from the deep end, below the line towards the floor) [m] of femur-frame points."""
        p = np.asarray(x_femur, float) * DROP - self.deep
        return p @ self.line, p @ self.normal

    def roof_clearance(self, x_tibia_femur, x_femur, radius, ops=np):
        """Howell's clearance [m] of a graft from its femoral point to its tibial point (femur frame, the
        knee extended), points (..., 3) or CasADi 3-vectors; NaN (numpy) where no part of the graft lies
        under the anterior half of the roof.  ``ops``: numpy, or a namespace with CasADi's functions."""
        cands = self.roof_candidates(x_tibia_femur, x_femur, ops)
        least = ops.fmin(ops.fmin(cands[0], cands[1]), cands[2])
        if ops is np:
            return np.where(least >= ROOF_NONE, np.nan, least - radius)
        return least - radius

    def roof_candidates(self, x_tibia_femur, x_femur, ops=np) -> list:
        """The three heights [m] under Blumensaat's line whose least is the clearance plus the radius: the femoral end's
        and the tibial end's where each lies under the roof's anterior half, and the graft's where it crosses into that
        half (ROOF_NONE where a candidate does not apply).  A clearance of at least c is each of them at least c + r:
        the smooth form the optimisers take (the least of them has a kink where two are equal)."""
        a_f, h_f = self._ah(x_femur, ops)
        a_t, h_t = self._ah(x_tibia_femur, ops)
        half = ROOF_FROM * self.length
        denom = a_t - a_f
        safe = ops.where(ops.fabs(denom) > 1e-12, denom, 1e-12)
        s = (half - a_f) / safe
        crosses = ops.logical_and(s > 0.0, s < 1.0)
        return [ops.where(a >= half, h, ROOF_NONE) for a, h in ((a_f, h_f), (a_t, h_t))] + [
            ops.where(crosses, h_f + s * (h_t - h_f), ROOF_NONE)]

    def _ah(self, x, ops):
        if ops is np:
            return self.coordinates(x)
        p = ops.times(x, ops.DM(DROP)) - ops.DM(self.deep)
        return ops.dot(p, ops.DM(self.line)), ops.dot(p, ops.DM(self.normal))


class CasadiNamespace:
    """The numpy names :meth:`LateralView.roof_clearance` uses, for CasADi expressions."""

    def __init__(self, ca):
        self.ca, self.DM, self.dot, self.times = ca, ca.DM, ca.dot, ca.times
        self.where = lambda c, a, b: ca.if_else(c, a, b)
        self.fmin, self.fabs = ca.fmin, ca.fabs
        self.logical_and = ca.logic_and


def femoral_percent(knee: KneeGeometry, x_femur) -> dict:
    view = LateralView(knee)
    along, below = view.coordinates(x_femur)
    return {"depth_percent_from_deep": float(along / view.length * 100.0),
            "height_percent_from_blumensaat": float(below / view.height * 100.0)}


def roof_clearance(knee: KneeGeometry, x_tibia_at_extension_femur, x_femur, graft_radius) -> float | None:
    """Roof impingement in maximal extension (Howell's criterion, see the module docstring): the least
    distance [m] of the graft's axis from Blumensaat's line minus the graft's radius; negative: the graft
    presses into the roof.  None without the femoral landmarks or when no part of the graft lies under
    the anterior half of the roof."""
    if not all(k in knee.landmarks for k in FEMORAL):
        return None
    c = float(LateralView(knee).roof_clearance(np.asarray(x_tibia_at_extension_femur, float), np.asarray(x_femur, float),
                                               graft_radius))
    return None if math.isnan(c) else c


def back_wall(knee: KneeGeometry, plane, x_femur, radius) -> float | None:
    """Bone left behind the femoral tunnel [m]: the tunnel centre's depth from the notch's deep border on
    the lateral view minus the tunnel's projected half-width along the line (its radius for a sagittal
    plane).  None without the femoral landmarks."""
    if not all(k in knee.landmarks for k in FEMORAL):
        return None
    view = LateralView(knee)
    along, _ = view.coordinates(x_femur)
    half = radius * math.hypot(float(view.line @ (plane.e_u * DROP)), float(view.line @ (plane.e_v * DROP)))
    return float(along - half)


def _lateral_clip(plane, a, c, label):
    """The region-plane half-plane of the lateral-view half-plane a . P x >= c (P drops Z)."""
    from .regions import Clip

    n = -np.array([a @ (plane.e_u * DROP), a @ (plane.e_v * DROP)])
    return Clip(n, float(a @ (plane.origin * DROP) - c), label)


def notch_clips(knee: KneeGeometry, plane, back_wall_m: float) -> tuple:
    """The femoral notch as clips of a region plane: the back wall, Blumensaat's line (the roof), the
    notch floor and the grid's shallow end (a tunnel must lie wholly inside them)."""
    v = LateralView(knee)
    d, n, o = v.line, v.normal, v.deep
    return (_lateral_clip(plane, d, d @ o + back_wall_m, f"the notch's back wall ({back_wall_m * 1e3:g} mm rim)"),
            _lateral_clip(plane, n, n @ o, "Blumensaat's line (the notch roof)"),
            _lateral_clip(plane, -n, -(n @ o) - v.height, "the notch floor"),
            _lateral_clip(plane, -d, -(d @ o) - v.length, "the shallow end of Blumensaat's line"))


def plateau_outline(knee: KneeGeometry, k: int = PLATEAU_SIDES) -> np.ndarray:
    """(k, 3) tibia-frame points of the polygon inscribed in the plateau's outline (the ellipse through
    its four landmarks, centred between them)."""
    lm = knee.landmarks
    a, p, m, lat = (np.asarray(lm[x], float) for x in TIBIAL)
    centre = 0.25 * (a + p + m + lat)
    phi = 2 * math.pi * np.arange(k) / k
    return centre + np.cos(phi)[:, None] * 0.5 * (a - p) + np.sin(phi)[:, None] * 0.5 * (lat - m)


def plateau_clips(knee: KneeGeometry, plane) -> tuple:
    """The plateau's outline (an inscribed polygon, projected along the plane's normal) as clips."""
    from .regions import Clip

    uv = plane.to_plane(plateau_outline(knee))
    area2 = np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1])
    if area2 < 0:
        uv = uv[::-1]
    e = np.roll(uv, -1, axis=0) - uv
    out = []
    for p, edge in zip(uv, e):
        n = np.array([edge[1], -edge[0]])
        out.append(Clip(n, float(n @ p), "the plateau's rim"))
    return tuple(out)
