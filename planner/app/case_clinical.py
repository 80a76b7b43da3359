"""The clinical part of a case file: the limits a plan must keep (constraints of the optimiser), the
verdict's thresholds, the recommendation's uncertainty, the patient's identification, and the
bone's limits as clips of the regions.

Fields (top level; all optional):

* ``clinical_constraints`` (default true): roof, back wall, the bone's outline and, in native mode,
  the graft's shortening are constraints of the screening and the local searches.  False reproduces
  the original method, which had none of them (the verdict still checks them).
* ``roof_clearance_mm`` (default 0) and ``roof_flexion_deg`` (default 0: full extension, cut to the
  knee's reachable range; a knee that hyperextends is checked where the case says): Howell's roof
  criterion for the graft of ``[graft] diameter_mm`` (default: the tibial tunnel's diameter).
* ``back_wall_mm`` (default 2): bone left behind the femoral tunnel's edge (a rim of about 2-2.5 mm:
  Piefer et al. 2012; a pilot hole 5 mm from the posterior cortex leaves about 2 mm).
* ``max_shortening_mm`` (default 1): native mode -- how much the graft may shorten from its fixation
  length over the grid; a graft fixed with 40-90 N on a 115-170 N/mm construct stretches well under
  1 mm (elastic_ligaments.md), so a larger shortening slackens it.
* ``max_rms_force_error_N`` (default 10): the verdict's force-match threshold.  No clinical study
  gives one; 10 N is about a tenth of the in situ ACL force under the 110 N drawer (Sakane et al.
  1997: 44-110 N) -- a judgement, stated as such.
* ``recommendation`` (default ``"zone_centre"``; ``"optimum"``: the point optimum, as the original
  method), ``near_optimal_tolerance_N`` (default 1), ``landmark_sigma_mm`` (default 1: a point placed
  on a scan is uncertain by about 1 mm) and ``landmark_samples`` (knees sampled within it; default by
  mode): the near-optimal zone and the recommendation (:mod:`planner.planning.zone`).
* ``[patient]``: strings that identify the case on the report (``id``, ``name``, ``surgeon``,
  ``date``, ``side_checked``...), printed as given.
"""

from __future__ import annotations

import math
from dataclasses import replace

from anatomy import KneeGeometry
from anatomy.fields import Fields

from ..planning.clinical import FEMORAL, TIBIAL, notch_clips, plateau_clips

MM = 1e-3
KEYS = {"clinical_constraints", "roof_flexion_deg", "back_wall_mm", "max_shortening_mm", "max_rms_force_error_N",
        "near_optimal_tolerance_N", "landmark_sigma_mm", "landmark_samples", "recommendation", "patient"}
PATIENT_KEYS = 12  # at most this many identification fields


def clinical_fields(top: Fields) -> dict:
    """PlanProblem keyword arguments of the clinical fields (validated, SI)."""
    patient = top.table_of("patient")
    if len(patient.table) > PATIENT_KEYS:
        patient.fail(f"at most {PATIENT_KEYS} fields")
    ident = {k: patient.string(k) for k in patient.table}
    return {"clinical_constraints": top.boolean("clinical_constraints", True),
            "roof_flexion": math.radians(top.number("roof_flexion_deg", 0.0, minimum=-30.0, maximum=30.0)),
            "back_wall": top.number("back_wall_mm", 2.0, minimum=0.0, maximum=10.0, scale=MM),
            "max_shortening": top.number("max_shortening_mm", 1.0, minimum=0.0, maximum=20.0, scale=MM),
            "max_rms_force_error": top.number("max_rms_force_error_N", 10.0, minimum=0.0, maximum=1000.0),
            "near_optimal_tolerance": top.number("near_optimal_tolerance_N", 1.0, minimum=0.0, maximum=100.0),
            "landmark_sigma": top.number("landmark_sigma_mm", 1.0, minimum=0.0, maximum=5.0, scale=MM),
            "landmark_samples": top.integer("landmark_samples", None, 1, 200),
            "recommendation": top.string("recommendation", "zone_centre", choices=("zone_centre", "optimum")),
            "patient": ident}


def graft_diameter(top: Fields) -> float | None:
    g = top.table_of("graft")
    d = g.number("diameter_mm", None, minimum=3.0, maximum=15.0, scale=MM) if "diameter_mm" in g else None
    return d


def clipped(region, knee: KneeGeometry, which: str, back_wall: float, enabled: bool):
    """The region cut by the bone's limits where the knee's landmarks give them (the notch for the
    femur: back wall, roof line, floor, shallow end; the plateau's rim for the tibia)."""
    if not enabled:
        return region
    lm = knee.landmarks
    if which == "femoral" and all(k in lm for k in FEMORAL):
        return replace(region, clips=region.clips + notch_clips(knee, region.plane, back_wall))
    if which == "tibial" and all(k in lm for k in TIBIAL):
        return replace(region, clips=region.clips + plateau_clips(knee, region.plane))
    return region
