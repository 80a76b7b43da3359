"""The verdict a surgeon reads first: ACCEPTABLE or NOT ACCEPTABLE, and the clinical reasons, ranked
as they matter to the knee -- roof impingement, the femoral back wall, a tunnel outside its region,
a graft that would go slack, a force match worse than the case's threshold -- each with its number
and unit.  The model's own diagnostics (a rigid model's sign flags, active region boundaries, a
fallback to the screening) are not reasons: they follow in their own list.

A check that cannot be made (a knee without the notch landmarks has no roof or back wall to check)
is not passed: the verdict says what was not checked and is NOT ACCEPTABLE, since a plan whose
impingement nobody checked must not be drilled on the tool's word.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .apertures import fits
from .clinical import FEMORAL, back_wall

#: compliant mode: a graft carrying less than this [N] is slack, where the reference carries more than SLACK_REFERENCE
SLACK_FORCE, SLACK_REFERENCE = 1.0, 10.0
#: a tunnel that leaves its region by less than this [m] is inside (the optimiser's tolerance)
INSIDE_TOL = 1e-9


@dataclass(frozen=True)
class Check:
    """One clinical criterion at the plan (SI numbers; ``unit`` is the display unit: mm, N or %)."""

    key: str  # roof | back_wall | tunnel_tibial | tunnel_femoral | slack | force_match
    label: str
    passed: bool | None  # None: could not be checked
    value: float | None
    limit: float | None
    unit: str
    text: str  # the reason, with its number (shown when not passed)


def _mm(x):
    return f"{x * 1e3:.2f} mm"


def _roof(model, t, f) -> Check:
    prob = model.problem
    c = model.limits.roof(t, f)
    label = "roof impingement (Howell) in maximal extension"
    if c is None:
        return Check("roof", label, None, None, prob.roof_clearance, "mm", "roof impingement not checked: the knee has no "
                     "notch landmarks (blumensaat_deep/shallow_femur, notch_floor_femur)")
    c = float(c[0])
    deg = np.degrees(model.limits.roof_flexion)
    if not np.isfinite(c):
        return Check("roof", label, True, None, prob.roof_clearance, "mm", "no part of the graft lies under the roof")
    ok = c >= prob.roof_clearance - INSIDE_TOL
    what = (f"the {2e3 * prob.graft_radius:g} mm graft comes {-c * 1e3:.2f} mm into Blumensaat's line (the roof) at "
            f"{deg:g} deg" if c < 0 else f"the graft clears the roof by {_mm(c)} at {deg:g} deg")
    need = f" (required {prob.roof_clearance * 1e3:g} mm)" if not ok and c >= 0 else ""
    return Check("roof", label, ok, c, prob.roof_clearance, "mm", f"roof impingement: {what}{need}")


def _back_wall(model, f) -> Check:
    prob = model.problem
    label = "femoral back wall"
    if not all(k in prob.knee.landmarks for k in FEMORAL):
        return Check("back_wall", label, None, None, prob.back_wall, "mm", "back wall not checked: the knee has no notch "
                     "landmarks")
    w = back_wall(prob.knee, prob.femoral_region.plane, f, prob.tunnel_radius("femoral"))
    ok = w >= prob.back_wall - INSIDE_TOL
    text = (f"femoral back wall: {_mm(w)} of bone behind the {2e3 * prob.tunnel_radius('femoral'):g} mm tunnel's edge "
            f"(at least {prob.back_wall * 1e3:g} mm)" if w >= 0 else
            f"femoral back wall: the tunnel breaks through the notch's deep border by {_mm(-w)}")
    return Check("back_wall", label, ok, w, prob.back_wall, "mm", text)


def _tunnel(model, which, uv) -> Check:
    from .summary import tunnel_outside

    prob = model.problem
    region = prob.tibial_region if which == "tibial" else prob.femoral_region
    r = prob.tunnel_radius(which)
    inside = bool(fits(region, uv, r, INSIDE_TOL)[0])
    frac = 0.0 if inside else tunnel_outside(prob, which, region, uv)
    text = (f"the {2e3 * r:g} mm {which} tunnel lies wholly inside its region (within the bone's limits, clear of the "
            "excluded areas)" if inside else
            f"the {2e3 * r:g} mm {which} tunnel leaves its region: {frac:.0%} of it lies outside the allowed area, "
            "beyond the bone's limits or in an excluded area" + ("" if prob.tunnel_apertures else
                                                                " (this case plans points: tunnel_apertures = false)"))
    return Check(f"tunnel_{which}", f"{which} tunnel inside its region", inside, frac, 0.0, "%", text)


def _slack(model, curve) -> Check | None:
    prob = model.problem
    label = "graft tension over flexion"
    if prob.mode == "native":
        if curve.length_change is None:
            return None
        short = float(-np.min(curve.length_change, initial=0.0))
        ok = short <= prob.max_shortening + INSIDE_TOL
        return Check("slack", label, ok, short, prob.max_shortening, "mm",
                     f"the graft shortens by {_mm(short)} at most from its fixation length over the grid (allowed "
                     f"{prob.max_shortening * 1e3:g} mm)" if ok else
                     f"the graft shortens by {_mm(short)} from its fixation length over the grid: fixed with a "
                     f"pretension it would go slack (at most {prob.max_shortening * 1e3:g} mm)")
    if prob.mode == "compliant" and curve.force is not None:
        bad = (curve.force < SLACK_FORCE) & (model.reference > SLACK_REFERENCE)
        degs = np.degrees(model.flexion[bad])
        return Check("slack", label, not bool(np.any(bad)), float(np.sum(bad)), 0.0, "angles",
                     f"the graft goes slack (below {SLACK_FORCE:g} N) at {len(degs)} of {len(bad)} angles"
                     + (f" ({degs[0]:g}-{degs[-1]:g} deg) where the intact ACL carries more than {SLACK_REFERENCE:g} N"
                        if len(degs) else ""))
    return None  # reconstructed mode: the graft is the knee's isometric fifth constraint


def _force(model, curve) -> Check:
    prob = model.problem
    label = "force match"
    if curve.force is None:
        return Check("force_match", label, False, None, prob.max_rms_force_error, "N",
                     f"force match: the graft's force could not be computed ({curve.message})")
    w = model.weights
    rms = float(np.sqrt(np.sum(w * (curve.force - model.reference) ** 2) / np.sum(w)))
    return Check("force_match", label, rms <= prob.max_rms_force_error, rms, prob.max_rms_force_error, "N",
                 f"force match: RMS force error {rms:.2f} N against the reference (at most {prob.max_rms_force_error:g} N)")


def clinical_checks(model, curve, uv_t, uv_f) -> tuple:
    """The ranked checks of the plan (see the module docstring)."""
    prob = model.problem
    t, f = prob.tibial_region.plane.to_bone(uv_t), prob.femoral_region.plane.to_bone(uv_f)
    checks = [_roof(model, t, f), _back_wall(model, f), _tunnel(model, "tibial", uv_t), _tunnel(model, "femoral", uv_f),
              _slack(model, curve), _force(model, curve)]
    return tuple(c for c in checks if c is not None)


def acceptable(checks) -> bool:
    return all(c.passed for c in checks)
