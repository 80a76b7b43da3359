"""From the solver's findings to a :class:`~planner.planning.result.PlanResult`: the exact path for
the plan, the native insertions and every candidate; warnings; everything in the knee file's frame."""

from __future__ import annotations

import math

import numpy as np

from ..graft.exact import GRAFT, native_insertions
from ..model.simulate import SIGN_TOL
from .clinical import back_wall, femoral_percent, has_landmarks, tibial_percent
from .explore import explore_payload, isometry_map
from .model import PlanModel
from .problem import Candidate
from .verdict import clinical_checks
from .result import GraftCurve, PlanResult, RegionPicture, RobustPlan, Screening, SolverEvidence, finite_or_none
from .regions import Ellipse


def _compliant_curve(model: PlanModel, name: str, t, f, tf, ff) -> GraftCurve:
    res, why = model.compliant.exact(t, f)
    if res is None:
        return GraftCurve(name, tf, ff, False, f"{name}: {why}")
    n = len(res.graft_force)
    dev = finite_or_none(model.objective(res.graft_force[None], np.zeros((1, n)), np.ones(1), res.att[None])[0])
    return GraftCurve(name, tf, ff, dev is not None, "ok" if dev is not None else f"{name}: infeasible for the objective",
                      dev, res.graft_force, att=res.att, slack_length=res.slack_length, rest_force=res.rest_force)


def graft_curve(model: PlanModel, name: str, t, f) -> GraftCurve:
    """The exact path for one pair, in the file frame; a graft that cannot close is a named failure."""
    knee = model.problem.knee
    tf, ff = knee.to_file_frame(t), knee.to_file_frame(f)
    if model.problem.mode == "compliant":
        return _compliant_curve(model, name, t, f, tf, ff)
    res = model.exact(t, f)
    if res is None:
        return GraftCurve(name, tf, ff, False, f"{name}: the reconstructed knee does not assemble over the grid "
                          "(the graft locks the knee or cannot close)")
    dl = res.length_change
    dev = finite_or_none(model.objective(res.graft_force[None], dl[None], np.array([res.fixation_length]))[0])
    return GraftCurve(name, tf, ff, dev is not None, "ok" if dev is not None else f"{name}: infeasible for the objective",
                      dev, res.graft_force, dl, res.fixation_length, res.forces, res.element_names, res.moment)


def _outline(shape) -> np.ndarray:
    if isinstance(shape, Ellipse):
        return shape.boundary(np.linspace(0, 2 * math.pi, 181))
    return np.vstack([shape.vertices, shape.vertices[:1]])


def region_picture(knee, region) -> RegionPicture:
    pl = region.plane
    return RegionPicture(region.name, _outline(region.base), tuple(_outline(e) for e in region.exclusions),
                         knee.to_file_frame(pl.origin), knee.to_file_frame(pl.e_u), knee.to_file_frame(pl.e_v))


def flags(curve: GraftCurve, flexion, kinds) -> list[str]:
    """Non-physical states at the plan, as ``aclplan simulate`` flags them."""
    out = []
    if curve.element_forces is None:
        return out
    for i, (name, kind) in enumerate(zip(curve.element_names, kinds)):
        bad = np.flatnonzero(curve.element_forces[:, i] < -SIGN_TOL)
        if len(bad):
            state = "compression" if kind == "ligament" else "tension"
            degs = np.degrees(flexion[bad])
            out.append(f"{name} in {state} at {len(bad)} of {len(flexion)} angles ({degs[0]:g}-{degs[-1]:g} deg, "
                       f"down to {curve.element_forces[bad, i].min():.1f} N): not physical for a {kind} (rigid model)")
    return out


#: an insertion this close to a region's boundary lies on it (the constraint is active) [m]
BOUNDARY_TOL = 1e-5


def tunnel_fits(prob) -> dict:
    """Whether each bone's tunnel fits its native footprint: a disc of radius r fits an ellipse of
    short semi-axis b exactly when r <= b."""
    return {k: {"fits": bool(prob.tunnel_radius(k) <= fp.semi_axes[1]), "short_semi_axis_mm": round(fp.semi_axes[1] * 1e3, 9),
                "tunnel_diameter_mm": round(2e3 * prob.tunnel_radius(k), 9)} for k, fp in prob.knee.footprints.items()}


def tunnel_warnings(prob) -> list[str]:
    return [f"a {v['tunnel_diameter_mm']:g} mm tunnel does not fit the native {k} footprint (its short semi-axis is "
            f"{v['short_semi_axis_mm']:.2f} mm): the native area is too small" for k, v in tunnel_fits(prob).items()
            if not v["fits"]]


def tunnel_outside(prob, which, region, uv) -> float:
    """The fraction of the planned tunnel's disc (area, 400 evenly spread points) outside the allowed
    region or inside an excluded area."""
    from .problem import vogel_disc

    disc = np.asarray(uv) + vogel_disc(400, prob.tunnel_radius(which))
    return float(np.mean(~region.contains(disc)))


def aperture_warnings(prob, uv_t, uv_f) -> list[str]:
    """With apertures: name every boundary the planned tunnel's edge touches (an active constraint)."""
    from .apertures import signed_distance

    out = []
    for label, region, uv in (("tibial", prob.tibial_region, uv_t), ("femoral", prob.femoral_region, uv_f)):
        r = prob.aperture(label)
        shapes = [("the allowed region's outline", region.base, -1.0)] + [
            (f"excluded area {k + 1} of {len(region.exclusions)}", e, 1.0) for k, e in enumerate(region.exclusions)]
        for name, shape, side in shapes:
            if abs(side * float(signed_distance(shape, uv)[0]) - r) < BOUNDARY_TOL:
                out.append(f"the {2e3 * r:g} mm {label} tunnel's edge touches {name} (an active constraint: the optimum "
                           "would go beyond it if that were allowed)")
    return out


def boundary_warnings(prob, uv_t, uv_f) -> list[str]:
    """Name every region boundary a planned insertion lies on (an active constraint)."""
    if prob.tunnel_apertures:
        return aperture_warnings(prob, uv_t, uv_f)
    out = []
    for label, region, uv in (("tibial", prob.tibial_region, uv_t), ("femoral", prob.femoral_region, uv_f)):
        shapes = [("the allowed region's outline", region.base)] + [
            (f"excluded area {k + 1} of {len(region.exclusions)}", e) for k, e in enumerate(region.exclusions)]
        for name, shape in shapes:
            d = float(np.min(np.linalg.norm(shape.critical_points(uv) - uv, axis=1)))
            if d < BOUNDARY_TOL:
                out.append(f"{label} insertion lies on the boundary of {name} (an active constraint: the optimum "
                           "would go beyond it if that were allowed)")
    return out


def landmark_cautions(prob, zone) -> list[str]:
    """What the verdict's checks, made at the landmarks as laid, do not say: the recommendation's expected force match
    under landmark error beyond the force-match limit, and an expectation that rests on fewer than half of the sampled
    knees (the others failed in the model)."""
    e = (zone or {}).get("expected")
    if not e:
        return []
    kept, rec, out = e["samples"] - e["failed"], float(e["mean"][1]), []
    if np.isfinite(rec) and rec > prob.max_rms_force_error:
        out.append(f"under landmark error ({e['sigma'] * 1e3:g} mm SD, {kept} of {e['samples']} sampled knees) the "
                   f"recommendation's expected RMS force error is {rec:.2f} N, beyond the verdict's force-match limit of "
                   f"{prob.max_rms_force_error:g} N: its force match depends on where the landmarks were laid")
    if 2 * e["failed"] > e["samples"]:
        out.append(f"{e['failed']} of the {e['samples']} knees sampled within the landmark uncertainty failed in the model "
                   f"({e['reason']}): the expectation under landmark error rests on {kept}")
    return out


def cautions(model: PlanModel, curve: GraftCurve, candidates, zone=None) -> list[str]:
    """What the user should know that is neither a verdict reason nor a model diagnostic."""
    prob = model.problem
    out = landmark_cautions(prob, zone)
    if prob.load.force <= 0:
        out.append(f"load_N = {prob.load.force:g}: not an anterior drawer (the force must be positive)")
    if prob.mode == "native" and curve.length_change is not None:
        hi = float(curve.length_change.max())
        if hi > prob.length_change_limit:
            out.append(f"graft lengthens by {hi * 1e3:.2f} mm from its fixation length over the grid: a real graft "
                       f"would be over-stretched there (limit {prob.length_change_limit * 1e3:g} mm)")
    out += [c.message for c in candidates if not c.success]
    return out + tunnel_warnings(prob)


def diagnostics(model: PlanModel, curve: GraftCurve, fallback: bool, scr, uv_t, uv_f) -> list[str]:
    """The model's own diagnostics: states a rigid model cannot carry, active boundaries, the search."""
    prob = model.problem
    kinds = ["ligament" if e.kind == "ligament" else "contact" for e in prob.knee.elements]
    out = flags(curve, model.flexion, kinds) + boundary_warnings(prob, uv_t, uv_f) + screening_warnings(scr)
    if fallback:
        out.append("no local search improved on the best screened pair: the plan is that screened pair")
    return out


def _roof(model, t, f):
    c = model.limits.roof(t, f)
    return None if c is None or not np.isfinite(c[0]) else float(c[0])


def _clinical(model, knee, t, f, c):
    """Clinical positions of the plan and the native insertions; c: the plan's roof clearance [m]."""
    if not has_landmarks(knee):
        return None
    t_nat, f_nat = native_insertions(knee)
    c_nat = _roof(model, t_nat, f_nat)
    bw = back_wall(knee, model.problem.femoral_region.plane, f, model.problem.tunnel_radius("femoral"))
    return {"tibial": tibial_percent(knee, t), "femoral": femoral_percent(knee, f),
            "native_tibial": tibial_percent(knee, t_nat), "native_femoral": femoral_percent(knee, f_nat),
            "roof_clearance_mm": None if c is None else c * 1e3,
            "native_roof_clearance_mm": None if c_nat is None else c_nat * 1e3,
            "required_roof_clearance_mm": model.problem.roof_clearance * 1e3,
            "roof_flexion_deg": float(np.degrees(model.limits.roof_flexion)),
            "back_wall_mm": None if bw is None else bw * 1e3, "required_back_wall_mm": model.problem.back_wall * 1e3}


def _robust(knee, r) -> RobustPlan | None:
    if r is None:
        return None
    return RobustPlan(knee.to_file_frame(r["tibial"]), knee.to_file_frame(r["femoral"]), r["tibial_uv"], r["femoral_uv"],
                      r["deviation"], r["placement_error"], r["success"], r["status"], r["nit"], r["improved"])


def _screening(knee, scr) -> Screening:
    return Screening(scr["uv_t"], scr["uv_f"], scr["pair_t"], scr["pair_f"], knee.to_file_frame(scr["tibial"]),
                     knee.to_file_frame(scr["femoral"]), scr["deviation"], scr["exact_fallback"])


def _evidence(prob, optima, best, fallback, best_scr, status) -> SolverEvidence:
    from .multistart import local_search_class

    succ = [o for o in optima if o.success]
    message = (f"{len(optima)} local searches from {len(prob.tibial_region.pieces())} x {len(prob.femoral_region.pieces())} "
               f"convex pieces, {len(succ)} succeeded; best screened J {best_scr:.4g}"
               + (f", best local optimum J {best.deviation:.4g}" if best else ""))
    return SolverEvidence(bool(best is not None and not fallback), status, message, sum(o.nit for o in optima),
                          tuple(optima), best_scr, fallback, best.deviation if best else None, prob.seed,
                          (len(prob.tibial_region.pieces()), len(prob.femoral_region.pieces())),
                          local_search_class(prob).method_for(prob))


def _optimum(model, knee, optimum, zone) -> dict:
    """The point optimum (when the plan recommends another pair: SI, file frame)."""
    prob = model.problem
    uv_t, uv_f = optimum
    t, f = prob.tibial_region.plane.to_bone(uv_t), prob.femoral_region.plane.to_bone(uv_f)
    dev = finite_or_none(model.deviation(t[None], f[None])[0])
    return {"tibial_uv": uv_t, "femoral_uv": uv_f, "tibial_insertion_tibia": knee.to_file_frame(t),
            "femoral_insertion_femur": knee.to_file_frame(f), "deviation": dev,
            "rms_force_error": None if zone is None else zone["best_rms"]}


def _zone(zone) -> dict:
    """What the outputs show of the near-optimal zone (SI; plane coordinates, the same in either frame)."""
    if zone is None:
        return {}
    m = zone["members"]
    out = {k: zone[k] for k in ("best_rms", "bound", "tolerance", "recommended_rms", "method", "extent", "samples")}
    out.update(tibial_uv=np.unique(np.round(m[:, :2], 12), axis=0), femoral_uv=np.unique(np.round(m[:, 2:], 12), axis=0),
               centre=zone["centre"], pairs=len(m))
    e = zone.get("expected")
    if e is not None:
        out["expected"] = {"optimum_rms": finite_or_none(e["mean"][0]), "recommended_rms": finite_or_none(e["mean"][1]),
                           "samples": e["samples"], "sigma": e["sigma"], "failed": e["failed"], "reason": e["reason"]}
    return out


def summarise(model: PlanModel, scr, optima, best, fallback, uv_t, uv_f, pe, robust, times, optimum=None,
              zone=None) -> PlanResult:
    prob, knee = model.problem, model.problem.knee
    rt, rf = prob.tibial_region, prob.femoral_region
    t, f = rt.plane.to_bone(uv_t), rf.plane.to_bone(uv_f)
    clearance = _roof(model, t, f)
    graft = graft_curve(model, GRAFT, t, f)
    native = graft_curve(model, "native insertions", *native_insertions(knee))
    cands = tuple(graft_curve(model, c.name, c.tibial, c.femoral) for c in prob.candidates if isinstance(c, Candidate))
    best_scr = float(scr["deviation"][int(np.argmin(scr["deviation"]))])
    status = "screening point kept (no local optimum improved on it)" if fallback else best.status
    solver = _evidence(prob, optima, best, fallback, best_scr, status)
    dev = graft.deviation if graft.deviation is not None else best_scr
    t_nat, f_nat = native_insertions(knee)
    checks = clinical_checks(model, graft, uv_t, uv_f)
    reasons = [c.text for c in checks if not c.passed]
    diag = diagnostics(model, graft, fallback, scr, uv_t, uv_f)
    return PlanResult(
        prob.name, knee.name, knee.side, prob.mode, solver.success and graft.success, status, solver.message, solver.nit,
        knee.to_file_frame(t), knee.to_file_frame(f), uv_t, uv_f, dev, model.flexion, prob.fixation, prob.load.force,
        knee.to_file_frame(np.asarray(prob.load.point_tibia)), model.reference, prob.reference_label, model.intact_force,
        model.weights, {"kind": prob.objective.kind, "isometry_weight": prob.objective.isometry_weight,
                        "tension_only": prob.objective.tension_only, "att_weight": prob.objective.att_weight}, graft, native, cands, _screening(knee, scr), pe,
        _robust(knee, robust), solver, (region_picture(knee, rt), region_picture(knee, rf)),
        (rt.plane.to_plane(t_nat), rf.plane.to_plane(f_nat)), _clinical(model, knee, t, f, clearance),
        tuple(reasons + cautions(model, graft, cands, zone) + diag),
        dict(times),
        prob.length_change_limit, {"diameter": prob.tunnel_diameter, "femoral_diameter": 2 * prob.tunnel_radius("femoral"),
                                   "apertures": prob.tunnel_apertures, "native_fits": tunnel_fits(prob)},
        model.intact_att, _mechanics(prob), dict(scr.get("failures", {})), knee.scan,
        {k: knee.to_file_frame(fp.centre) for k, fp in knee.footprints.items()},
        dict(explore_payload(model, scr), isometry=isometry_map(model, t),
             landmarks={k: knee.to_file_frame(v).tolist() for k, v in knee.landmarks.items()}),
        checks, tuple(diag), dict(prob.patient), _limits(prob),
        _optimum(model, knee, optimum if optimum is not None else (uv_t, uv_f), zone), _zone(zone))


def _limits(prob) -> dict:
    """The case's clinical thresholds (SI), as the verdict applied them."""
    return {"constraints": prob.clinical_constraints, "roof_clearance": prob.roof_clearance, "roof_flexion": prob.roof_flexion,
            "back_wall": prob.back_wall, "max_shortening": prob.max_shortening, "max_rms_force_error": prob.max_rms_force_error,
            "graft_diameter": 2 * prob.graft_radius, "tunnel_diameter": prob.tunnel_diameter,
            "femoral_tunnel_diameter": 2 * prob.tunnel_radius("femoral")}


def screening_warnings(scr) -> list[str]:
    fails = scr.get("failures") or {}
    if not fails:
        return []
    n = len(scr["deviation"])
    return [f"{sum(fails.values())} of {n} screened pairs fail in the compliant knee and are infeasible ("
            + "; ".join(f"{k}: {v}" for k, v in fails.items()) + ")"]


def _mechanics(prob) -> dict:
    if prob.mode != "compliant":
        return {}
    g = prob.graft
    return {"stiffness": g.stiffness, "pretension": g.pretension, "fixation": prob.fixation,
            "pretension_bounds": g.pretension_bounds, "fixation_bounds": g.fixation_bounds, "decided": g.decided}
