"""The plan as the text a user reads in the terminal (rendered from the JSON document)."""

from __future__ import annotations

import numpy as np

from . import report


def _fmt(v, spec=".4g"):
    return "n/a" if v is None else format(v, spec)


def _insertions(doc) -> list[str]:
    t, f = doc["tibial_insertion_tibia_mm"], doc["femoral_insertion_femur_mm"]
    tn, fn = doc["native_tibial_insertion_tibia_mm"], doc["native_femoral_insertion_femur_mm"]
    lines = [f"Recommended insertions ({doc['frame']})"]
    for label, x, n in (("tibial", t, tn), ("femoral", f, fn)):
        shift = float(np.linalg.norm(np.subtract(x, n)))
        lines.append(f"  {label:8s} [{x[0]:7.2f} {x[1]:7.2f} {x[2]:7.2f}]   native [{n[0]:7.2f} {n[1]:7.2f} {n[2]:7.2f}]"
                     f"   shift {shift:5.2f} mm")
    c = doc.get("clinical")
    if c:
        lines.append(f"  tibia, % of plateau: {c['tibial']['ap_depth_percent_from_anterior']:.1f} % AP depth from anterior, "
                     f"{c['tibial']['ml_width_percent_from_medial']:.1f} % ML width from medial "
                     f"(native {c['native_tibial']['ap_depth_percent_from_anterior']:.1f} %, "
                     f"{c['native_tibial']['ml_width_percent_from_medial']:.1f} %)")
        lines.append(f"  femur, quadrant grid: {c['femoral']['depth_percent_from_deep']:.1f} % depth from the deep border, "
                     f"{c['femoral']['height_percent_from_blumensaat']:.1f} % height from Blumensaat's line "
                     f"(native {c['native_femoral']['depth_percent_from_deep']:.1f} %, "
                     f"{c['native_femoral']['height_percent_from_blumensaat']:.1f} %)")
        if c.get("roof_clearance_mm") is not None:
            lines.append(f"  roof clearance in full extension: {c['roof_clearance_mm']:.2f} mm between the graft's surface "
                         f"and Blumensaat's line (required {c['required_roof_clearance_mm']:g} mm; native insertions "
                         f"{'n/a' if c['native_roof_clearance_mm'] is None else format(c['native_roof_clearance_mm'], '.2f')} mm)")
        lines.append("  (percentages relative to the knee file's landmarks; see its comments for how they were laid)")
    return lines


def _table(doc) -> str:
    n = len(doc["flexion_deg"])
    forces = doc["graft_force_N"] or [float("nan")] * n
    if doc["mode"] == "compliant":
        c = doc["compliant"]
        att = c["graft_att_mm"] or [float("nan")] * n
        rows = [[d, a, b, a - b, x, y] for d, a, b, x, y in zip(doc["flexion_deg"], forces, doc["reference_force_N"], att,
                                                                 c["intact_att_mm"])]
        return report.format_table(["flexion_deg", "graft_N", "reference_N", "difference_N", "graft_ATT_mm",
                                    "intact_ATT_mm"], rows)
    dls = doc["graft_length_change_mm"] or [float("nan")] * n
    rows = [[d, a, b, a - b, dl] for d, a, b, dl in zip(doc["flexion_deg"], forces, doc["reference_force_N"], dls)]
    return report.format_table(["flexion_deg", "graft_N", "reference_N", "difference_N", "graft_dL_mm"], rows)


def how(doc) -> str:
    if doc["mode"] == "native":
        return "intact motion, graft in the ACL's place in the statics"
    if doc["mode"] == "reconstructed":
        return f"graft is the fifth constraint, length set at {doc['fixation_deg']:g} deg"
    c = doc["compliant"]
    chosen = " (chosen by the optimiser)" if c["decided_by_optimiser"] else ""
    return (f"compliant knee, graft {c['graft_stiffness_N_per_mm']:g} N/mm fixed with {c['pretension_N']:.1f} N at "
            f"{c['fixation_deg']:.1f} deg{chosen}")


def recommendation_lines(doc) -> list[str]:
    z, o = doc.get("near_optimal_zone"), doc.get("point_optimum") or {}
    if not z:
        return ["recommendation: the point optimum (recommendation = \"optimum\")"]
    lines = [f"recommendation (robust to landmark error): {z['method']}; its RMS force error {z['recommended_rms_N']:.2f} N",
             f"  near-optimal zone: {z['pairs']} sampled pairs within {z['tolerance_N']:g} N RMS of the best ({z['best_rms_N']:.2f} N), "
             f"spanning {z['extent_from_recommendation_mm'][0]:.1f} mm (tibia) and {z['extent_from_recommendation_mm'][1]:.1f} mm "
             "(femur) around the recommendation"]
    if o and not o["is_the_recommendation"]:
        lines.append(f"  point optimum: tibial {np.round(o['tibial_insertion_tibia_mm'], 2).tolist()} mm, femoral "
                     f"{np.round(o['femoral_insertion_femur_mm'], 2).tolist()} mm (RMS {o['rms_force_error_N']:.2f} N)")
    e = z.get("expected_under_landmark_error")
    if e:
        lines.append(f"  under landmark error ({e['sigma_mm']:g} mm SD, {e['knees'] - e['failed']} of {e['knees']} sampled knees): "
                     f"expected RMS force error {_fmt(e['recommended_rms_N'], '.2f')} N at the recommendation, "
                     f"{_fmt(e['optimum_rms_N'], '.2f')} N at the point optimum")
    return lines


def _evidence(doc) -> list[str]:
    pe, s = doc["placement_error"], doc["solver"]
    lines = [f"placement error, {pe['radius_mm']:g} mm disc on both bones ({pe['samples_per_bone']} points each): "
             f"mean J {_fmt(pe['mean'])}, worst J {_fmt(pe['worst'])} (tibia alone {_fmt(pe['tibial_only_worst'])}, "
             f"femur alone {_fmt(pe['femoral_only_worst'])}); infeasible {pe['infeasible_fraction']:.0%}, outside the "
             f"regions {pe['outside_region_fraction_tibial']:.0%} (tibia) / {pe['outside_region_fraction_femoral']:.0%} (femur)"]
    r = doc.get("robust_plan")
    if r:
        lines.append(f"robust plan (minimum expected J over the disc): tibial {np.round(r['tibial_insertion_tibia_mm'], 2).tolist()} mm, "
                     f"femoral {np.round(r['femoral_insertion_femur_mm'], 2).tolist()} mm; J {_fmt(r['deviation'])}, "
                     f"mean J over the disc {_fmt(r['placement_error']['mean'])} [{r['status']}]")
    if s["best"] is not None:
        lines.append(f"solver: {search_label(s)} from {s['starts']} starts over {s['pieces'][0]} x {s['pieces'][1]} convex pieces, "
                     f"{s['succeeded']} succeeded ({s['starts'] - s['succeeded']} failed), {len(s['distinct_optima'])} "
                     f"distinct optima (J from {s['best']:.4g} to {s['worst_local_optimum']:.4g}); status {s['status']}")
    else:
        lines.append(f"solver: no local search succeeded; status {s['status']}")
    lines.append(f"screening: {len(doc['screening'])} pairs ({doc['screening_widened']} followed past the batch's span), best J "
                 f"{s['best_screened']:.4g}; " + ("the plan IS the best screened pair (no local optimum improved on it)"
                                                 if s["fallback_to_screening"] else f"the {search_label(s)} optimum is the plan"))
    return lines


def search_label(solver: dict) -> str:
    """The local searches' method in a few words (the JSON's ``solver.name`` says it in full)."""
    return "trust-region Gauss-Newton (IPOPT steps)" if solver["name"].startswith("trust-region") else "IPOPT"


def verdict_lines(doc) -> list[str]:
    v = doc["verdict"]
    if v["acceptable"]:
        head = [f"VERDICT: ACCEPTABLE -- {v['side']} knee: every clinical check passed"]
    else:
        head = [f"VERDICT: NOT ACCEPTABLE -- {v['side']} knee: do not drill this plan"]
        head += [f"  {i + 1}. {r['text']}" for i, r in enumerate(v["reasons"])]
    ok = [c for c in v["checks"] if c["passed"]]
    if ok:
        head.append("  passed: " + "; ".join(f"{c['label']} ({_value(c)})" for c in ok))
    return head


def _value(c) -> str:
    if c["value"] is None:
        return "n/a"
    if c["unit"] == "%":
        return f"{c['value']:.0f} % outside"
    if c["criterion"] == "force_match":
        return f"RMS {c['value']:.2f} N, at most {c['limit']:g} N"
    if c["unit"] == "angles":
        return f"slack at {c['value']:.0f} angles"
    return f"{c['value']:.2f} {c['unit']}, at least {c['limit']:g} {c['unit']}" if c["criterion"] != "slack" else \
        f"shortens {c['value']:.2f} mm, at most {c['limit']:g} mm"


def equivalent_fixations_text(c) -> str | None:
    """The plan's equivalent fixations (the document's ``compliant`` part) in words; None where there are none."""
    eq = c.get("equivalent_fixations")
    if not eq or c.get("graft_slack_length_mm") is None:
        return None
    return (f"the same graft (slack length {c['graft_slack_length_mm']:.2f} mm) fixed at another angle: "
            + ", ".join(f"{e['pretension_N']:.1f} N at {e['fixation_deg']:g} deg"
                        + ("" if e["within_pretension_bounds"] else " (outside the pretension bounds)") for e in eq))


def compliant_lines(doc) -> list[str]:
    c = doc.get("compliant")
    if not c:
        return []
    out = [f"graft {c['graft_stiffness_N_per_mm']:g} N/mm fixed with {c['pretension_N']:.1f} N at {c['fixation_deg']:.1f} deg"
           + (" (chosen by the optimiser)" if c["decided_by_optimiser"] else "")]
    same = equivalent_fixations_text(c)
    if same:
        out.append("  " + same)
    if c["graft_att_mm"] is not None:
        i, g = c["intact_att_mm"], c["graft_att_mm"]
        out.append(f"laxity (ATT under the drawer): intact {min(i):.2f}-{max(i):.2f} mm, reconstructed {min(g):.2f}-{max(g):.2f} mm: "
                   f"restored within {c['att_difference_max_mm']:.2f} mm (RMS {c['att_difference_rms_mm']:.2f} mm)")
    return out


def identification(doc) -> str:
    p = doc.get("patient") or {}
    who = ", ".join(f"{k} {v}" for k, v in p.items()) if p else "no patient fields in the case file"
    return f"case: {doc['case']} | knee {doc['knee']} ({doc['side'].upper()}) | {who}"


def text(doc) -> str:
    degs = doc["flexion_deg"]
    lines = verdict_lines(doc) + compliant_lines(doc) + [identification(doc), "",
                                  f"ACL graft plan: {doc['case']}", f"knee {doc['knee']} ({doc['side']}), mode {doc['mode']} "
                                  f"({how(doc)}), drawer {doc['load_N']:g} N", f"reference: {doc['reference']}; objective "
                                  f"{doc['objective']['kind']} over {degs[0]:g}-{degs[-1]:g} deg ({len(degs)} angles)", ""]
    lines += _insertions(doc) + ["", _table(doc), ""]
    lines.append(f"deviation J = {doc['deviation']:.4g} (RMS force error {_fmt(doc['objective']['rms_force_error_N'], '.2f')} N)")
    lines += recommendation_lines(doc) + _evidence(doc)
    for cand in doc["candidates"]:
        if cand["success"]:
            lines.append(f"candidate '{cand['name']}': J {cand['deviation']:.4g}, RMS force error {cand['rms_force_error_N']:.2f} N")
        else:
            lines.append(f"candidate '{cand['name']}': FAILED: {cand['message']}")
    for w in doc["cautions"]:
        lines.append(f"warning: {w}")
    if doc["diagnostics"]:
        lines += ["", "model diagnostics (what the model reports about itself; not clinical reasons):"]
        lines += [f"  - {w}" for w in doc["diagnostics"]]
    return "\n".join(lines)
