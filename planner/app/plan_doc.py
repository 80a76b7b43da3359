"""A plan as a JSON document, a text report and CSV tables -- rendered from the frozen
:class:`~planner.planning.result.PlanResult` alone (mm and degrees, the knee file's own frame)."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from . import report

DISTINCT_MM = 0.05  # local optima closer than this (both bones) count as one
FRAME = "knee file frame (tibia points in the tibia frame, femur points in the femur frame), mm"


def mm(x):
    return None if x is None else [round(float(v) * 1e3, 6) for v in np.ravel(x)]


def mm_rows(x):
    return (np.asarray(x) * 1e3).round(6).tolist()


def distinct_optima(optima) -> list[dict]:
    groups = []
    for o in sorted((o for o in optima if o.success), key=lambda o: o.deviation):
        for g in groups:
            if (np.linalg.norm(g["tibial_uv"] - o.tibial_uv) < DISTINCT_MM * 1e-3
                    and np.linalg.norm(g["femoral_uv"] - o.femoral_uv) < DISTINCT_MM * 1e-3):
                g["count"] += 1
                break
        else:
            groups.append({"tibial_uv": o.tibial_uv, "femoral_uv": o.femoral_uv, "deviation": o.deviation, "count": 1})
    return groups


def rms_force_error(result, force) -> float | None:
    if force is None:
        return None
    w = result.weights
    return float(np.sqrt(np.sum(w * (force - result.reference_force) ** 2) / np.sum(w)))


def curve_doc(result, c) -> dict:
    d = {"name": c.name, "success": c.success, "message": c.message,
         "tibial_insertion_tibia_mm": mm(c.tibial_insertion_tibia), "femoral_insertion_femur_mm": mm(c.femoral_insertion_femur),
         "deviation": c.deviation}
    if c.force is not None:
        d.update({"graft_force_N": c.force.tolist(),
                  "graft_length_change_mm": None if c.length_change is None else (c.length_change * 1e3).tolist(),
                  "rms_force_error_N": rms_force_error(result, c.force)})
    if c.att is not None:
        d.update({"att_mm": (c.att * 1e3).tolist(), "slack_length_mm": c.slack_length * 1e3})
    return d


def _equivalent_fixations(result):
    """The same graft fixed at the other grid angles (within the fixation bounds, where given): only the slack length
    acts after the fixation, so the graft fixed at angle theta with its unloaded force there as the pretension is the
    same graft (the same forces and ATT at every angle).  Angles where it is slack at rest are left out: no pretension
    gives that slack length there.  None where the plan's graft has no unloaded forces."""
    g, m = result.graft, result.graft_mechanics
    if g.rest_force is None:
        return None
    lo, hi = m["fixation_bounds"] or (-math.inf, math.inf)
    p_lo, p_hi = m["pretension_bounds"] or (0.0, math.inf)
    out = []
    for theta, force in zip(result.flexion, g.rest_force):
        if lo - 1e-12 <= theta <= hi + 1e-12 and np.isfinite(force) and force > 0:
            out.append({"fixation_deg": _num(math.degrees(theta)), "pretension_N": float(force),
                        "within_pretension_bounds": bool(p_lo <= force <= p_hi)})
    return out


def _compliant(result) -> dict:
    """Compliant mode: the graft's mechanics and the laxity it restores, intact vs graft."""
    m, g = result.graft_mechanics, result.graft
    diff = None if g.att is None else (g.att - result.intact_att) * 1e3
    return {"att_difference_max_mm": None if diff is None else float(np.max(np.abs(diff))),
            "att_difference_rms_mm": None if diff is None else float(np.sqrt(np.mean(diff ** 2))),
            "graft_stiffness_N_per_mm": m["stiffness"] * 1e-3, "pretension_N": m["pretension"],
            "fixation_deg": math.degrees(m["fixation"]), "decided_by_optimiser": m["decided"],
            "pretension_bounds_N": None if m["pretension_bounds"] is None else list(m["pretension_bounds"]),
            "fixation_bounds_deg": None if m["fixation_bounds"] is None else [_num(math.degrees(b)) for b in m["fixation_bounds"]],
            "intact_att_mm": (result.intact_att * 1e3).tolist(),
            "graft_att_mm": None if g.att is None else (g.att * 1e3).tolist(),
            "graft_slack_length_mm": None if g.slack_length is None else g.slack_length * 1e3,
            "equivalent_fixations": _equivalent_fixations(result),
            "screening_failures": dict(result.screening_failures),
            "reference": "the intact compliant knee under the same drawer (ACL: the resultant of its bundles)"}


def _pe(pe) -> dict:
    d = asdict(pe)
    d["radius_mm"] = d.pop("radius") * 1e3
    return d


def _solver(result) -> dict:
    s = result.solver
    succ = [o.deviation for o in s.optima if o.success]
    return {"name": s.method, "success": s.success, "status": s.status,
            "message": s.message, "nit": s.nit, "starts": len(s.optima), "succeeded": len(succ), "pieces": list(s.pieces),
            "best": min(succ) if succ else None, "worst_local_optimum": max(succ) if succ else None,
            "spread": (max(succ) - min(succ)) if succ else None, "best_screened": s.best_screened,
            "fallback_to_screening": s.fallback_used, "ipopt_best": s.ipopt_best, "seed": s.seed,
            "failed_starts": [{"status": o.status, "start_deviation": o.start_deviation} for o in s.optima if not o.success],
            "distinct_optima": [{"tibial_plane_mm": mm(g["tibial_uv"]), "femoral_plane_mm": mm(g["femoral_uv"]),
                                 "deviation": g["deviation"], "starts": g["count"]} for g in distinct_optima(s.optima)]}


def _robust(r):
    if r is None:
        return None
    return {"tibial_insertion_tibia_mm": mm(r.tibial_insertion_tibia), "femoral_insertion_femur_mm": mm(r.femoral_insertion_femur),
            "tibial_uv_mm": mm(r.tibial_uv), "femoral_uv_mm": mm(r.femoral_uv), "deviation": r.deviation,
            "placement_error": _pe(r.placement_error), "success": r.success, "status": r.status, "nit": r.nit,
            "improved": r.improved}


def _screening(scr) -> list[dict]:
    t, f = mm_rows(scr.tibial_tibia), mm_rows(scr.femoral_femur)
    return [{"tibial_mm": t[k], "femoral_mm": f[k], "deviation": float(d) if math.isfinite(d) else None}
            for k, d in enumerate(scr.deviation)]


SCALE = {"mm": 1e3, "%": 100.0, "N": 1.0, "angles": 1.0}


def _check(c) -> dict:
    k = SCALE[c.unit]
    return {"criterion": c.key, "label": c.label, "passed": c.passed, "value": None if c.value is None else round(c.value * k, 6),
            "limit": None if c.limit is None else round(c.limit * k, 6), "unit": c.unit, "text": c.text}


def verdict_doc(result) -> dict:
    """ACCEPTABLE / NOT ACCEPTABLE, the knee's side, the reasons ranked (each with its number and unit) and
    every check made."""
    checks = [_check(c) for c in result.checks]
    return {"status": "ACCEPTABLE" if result.acceptable else "NOT ACCEPTABLE", "acceptable": result.acceptable,
            "side": result.side.upper(), "reasons": [c for c in checks if not c["passed"]], "checks": checks}


def limits_doc(result) -> dict:
    lim = result.limits
    return {"clinical_constraints": lim.get("constraints", True), "roof_clearance_mm": round(lim["roof_clearance"] * 1e3, 6),
            "roof_flexion_deg": round(math.degrees(lim["roof_flexion"]), 6), "back_wall_mm": round(lim["back_wall"] * 1e3, 6),
            "max_shortening_mm": round(lim["max_shortening"] * 1e3, 6), "max_rms_force_error_N": lim["max_rms_force_error"],
            "graft_diameter_mm": round(lim["graft_diameter"] * 1e3, 6)} if lim else {}


def optimum_doc(result) -> dict:
    o = result.point_optimum
    if not o:
        return {}
    return {"tibial_insertion_tibia_mm": mm(o["tibial_insertion_tibia"]), "femoral_insertion_femur_mm": mm(o["femoral_insertion_femur"]),
            "tibial_plane_mm": mm(o["tibial_uv"]), "femoral_plane_mm": mm(o["femoral_uv"]), "deviation": o["deviation"],
            "rms_force_error_N": o["rms_force_error"],
            "is_the_recommendation": bool(np.allclose(o["tibial_uv"], result.tibial_uv) and
                                          np.allclose(o["femoral_uv"], result.femoral_uv))}


def zone_doc(result) -> dict | None:
    z = result.zone
    if not z:
        return None
    e = z.get("expected")
    return {"tolerance_N": z["tolerance"], "best_rms_N": z["best_rms"], "bound_rms_N": z["bound"], "pairs": z["pairs"],
            "samples": z["samples"], "recommended_rms_N": z["recommended_rms"], "method": z["method"],
            "centre_plane_mm": mm(z["centre"]), "extent_from_recommendation_mm": [round(v * 1e3, 6) for v in z["extent"]],
            "tibial_plane_mm": mm_rows(z["tibial_uv"]), "femoral_plane_mm": mm_rows(z["femoral_uv"]),
            "expected_under_landmark_error": None if e is None else {
                "sigma_mm": e["sigma"] * 1e3, "knees": e["samples"], "failed": e["failed"], "reason": e["reason"],
                "optimum_rms_N": e["optimum_rms"], "recommended_rms_N": e["recommended_rms"]}}


def to_dict(result) -> dict:
    """The plan as one JSON-ready document (no NaN or inf: a failure is null with a message)."""
    g = result.graft
    diag = set(result.diagnostics)
    doc = {"verdict": verdict_doc(result), "patient": dict(result.patient), "case": result.case, "knee": result.knee, "side": result.side, "frame": FRAME, "mode": result.mode,
           "success": result.success, "status": result.status, "message": result.message, "nit": result.nit,
           "tibial_insertion_tibia_mm": mm(result.tibial_insertion_tibia),
           "femoral_insertion_femur_mm": mm(result.femoral_insertion_femur),
           "native_tibial_insertion_tibia_mm": mm(result.native.tibial_insertion_tibia),
           "native_femoral_insertion_femur_mm": mm(result.native.femoral_insertion_femur),
           "tibial_insertion_plane_mm": mm(result.tibial_uv), "femoral_insertion_plane_mm": mm(result.femoral_uv),
           "flexion_deg": np.round(np.degrees(result.flexion), 9).tolist(),
           "fixation_deg": round(math.degrees(result.fixation), 9), "load_N": result.load_force,
           "graft_force_N": None if g.force is None else g.force.tolist(),
           "reference_force_N": result.reference_force.tolist(), "reference": result.reference_label,
           "intact_acl_force_N": result.intact_force.tolist(),
           "graft_length_change_mm": None if g.length_change is None else (g.length_change * 1e3).tolist(),
           "graft_length_at_fixation_mm": None if g.fixation_length is None else g.fixation_length * 1e3,
           "element_forces_N": {} if g.element_forces is None else
           {n: g.element_forces[:, i].tolist() for i, n in enumerate(g.element_names)},
           "deviation": result.deviation,
           "objective": dict(result.objective, weights=result.weights.tolist(), rms_force_error_N=rms_force_error(result, g.force)),
           "placement_error": _pe(result.placement_error), "robust_plan": _robust(result.robust),
           "solver": _solver(result), "native": curve_doc(result, result.native),
           "point_optimum": optimum_doc(result), "near_optimal_zone": zone_doc(result),
           "candidates": [curve_doc(result, c) for c in result.candidates], "warnings": list(result.warnings),
           "cautions": [w for w in result.warnings if w not in diag and w not in {c.text for c in result.checks}],
           "diagnostics": list(result.diagnostics), "clinical_limits": limits_doc(result),
           "screening": _screening(result.screening), "screening_widened": result.screening.exact_fallback,
           "tunnel": {"diameter_mm": _num(result.tunnel.get("diameter", 0.0) * 1e3),
                      "outside_fraction": {c.key.split("_")[1]: _num(c.value, 6) for c in result.checks if c.key.startswith("tunnel_")},
                      "femoral_diameter_mm": _num(result.tunnel.get("femoral_diameter", 0.0) * 1e3),
                      "apertures": result.tunnel.get("apertures", False), "native_footprint": result.tunnel.get("native_fits", {}),
                      "note": ("apertures: the whole tunnel lies in each allowed region, clear of its excluded areas"
                               if result.tunnel.get("apertures") else
                               "points: the tunnel's centre lies in the region (tunnel_apertures = true for the whole "
                               "tunnel); its fit to the native footprints is checked")},
           "timings_s": result.timings}
    if result.clinical:
        doc["clinical"] = result.clinical
    if result.mode == "compliant":
        doc["compliant"] = _compliant(result)
    return doc


def _num(v, digits=9):
    """A number as the user reads it: rounded to ``digits`` significant figures (no float noise)."""
    return None if v is None else float(f"{float(v):.{digits}g}")


def parameters(prob) -> dict:
    """Every parameter of the problem in the user's units (mm, deg, N, N/mm), by name."""
    g, o, deg = prob.graft, prob.objective, math.degrees
    return {
        "mode": prob.mode, "flexion_deg": [_num(deg(x)) for x in prob.flexion], "fixation_deg": _num(deg(prob.fixation)),
        "load_N": _num(prob.load.force), "load_point_tibia_mm": [_num(x * 1e3) for x in prob.knee.to_file_frame(np.asarray(prob.load.point_tibia))],
        "reference": prob.reference_label, "objective": o.kind, "isometry_weight": _num(o.isometry_weight),
        "tension_only": o.tension_only, "att_weight": _num(o.att_weight),
        "weights": None if o.weights is None else [_num(w) for w in o.weights],
        "tunnel_diameter_mm": [_num(2e3 * prob.tunnel_radius(w)) for w in ("tibial", "femoral")],
        "tunnel_apertures": prob.tunnel_apertures, "graft_diameter_mm": _num(2e3 * prob.graft_radius),
        "clinical_constraints": prob.clinical_constraints, "roof_clearance_mm": _num(prob.roof_clearance * 1e3),
        "roof_flexion_deg": _num(deg(prob.roof_flexion)), "back_wall_mm": _num(prob.back_wall * 1e3),
        "max_shortening_mm": _num(prob.max_shortening * 1e3), "length_change_warn_mm": _num(prob.length_change_limit * 1e3),
        "max_rms_force_error_N": _num(prob.max_rms_force_error), "recommendation": prob.recommendation,
        "near_optimal_tolerance_N": _num(prob.near_optimal_tolerance), "landmark_sigma_mm": _num(prob.landmark_sigma * 1e3),
        "landmark_samples": prob.landmark_samples, "placement_radius_mm": _num(prob.placement_radius * 1e3),
        "placement_samples": prob.placement_samples, "robust_drilling_plan": prob.robust, "robust_samples": prob.robust_samples,
        "robust_tunnel_inside": prob.robust_tunnel_inside, "seed": prob.seed, "screening_points": prob.screening_points,
        "max_starts": prob.max_starts, "graft_stiffness_N_per_mm": _num(g.stiffness * 1e-3), "graft_pretension_N": _num(g.pretension),
        "graft_pretension_bounds_N": None if g.pretension_bounds is None else [_num(b) for b in g.pretension_bounds],
        "graft_fixation_bounds_deg": None if g.fixation_bounds is None else [_num(deg(b)) for b in g.fixation_bounds],
        "candidates": [c.name for c in prob.candidates], "name": prob.name}


def provenance(case) -> dict:
    """The tool's version, the input files with their SHA-256, and every parameter of the problem (user units)."""
    import hashlib
    from importlib.metadata import PackageNotFoundError, version
    from pathlib import Path

    try:
        ver = version("aclplan")
    except PackageNotFoundError:  # pragma: no cover - running from a checkout without install
        ver = "unknown"
    files = []
    for role, path in (("case", case.path), ("knee", case.knee_path)):
        p = Path(path)
        if p.is_file():
            files.append({"role": role, "path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()})
    return {"version": ver, "files": files, "parameters": parameters(case.problem)}


def csv_files(doc) -> dict:
    forces = doc["graft_force_N"] or [math.nan] * len(doc["flexion_deg"])
    dls = doc["graft_length_change_mm"] or [math.nan] * len(doc["flexion_deg"])
    rows = [[d, a, b, a - b, dl] for d, a, b, dl in zip(doc["flexion_deg"], forces, doc["reference_force_N"], dls)]
    header = ["flexion_deg", "graft_N", "reference_N", "difference_N", "graft_length_change_mm"]
    scr_rows = [[*s["tibial_mm"], *s["femoral_mm"], "inf" if s["deviation"] is None else s["deviation"]]
                for s in doc["screening"]]
    screening = report.csv_text(["tibial_x_mm", "tibial_y_mm", "tibial_z_mm", "femoral_x_mm", "femoral_y_mm",
                                 "femoral_z_mm", "deviation"], scr_rows)
    return {"plan_forces.csv": report.csv_text(header, rows), "screening.csv": screening}
