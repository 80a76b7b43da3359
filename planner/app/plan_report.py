"""Report of a plan: text, JSON document, CSV tables and PNG plots."""

from __future__ import annotations

import math

import numpy as np

from . import report
from ..plan.clinical import femoral_percent, has_landmarks, tibial_percent
from ..graft.exact import native_insertions, solve_graft

DISTINCT_MM = 0.05  # local optima closer than this (both bones) count as one


def _mm(x):
    return [round(float(v) * 1e3, 6) for v in x]


def distinct_optima(result) -> list[dict]:
    groups = []
    for o in sorted(result.optima, key=lambda o: o.deviation):
        for g in groups:
            if (np.linalg.norm(g["tibial_uv"] - o.tibial_uv) < DISTINCT_MM * 1e-3
                    and np.linalg.norm(g["femoral_uv"] - o.femoral_uv) < DISTINCT_MM * 1e-3):
                g["count"] += 1
                break
        else:
            groups.append({"tibial_uv": o.tibial_uv, "femoral_uv": o.femoral_uv, "deviation": o.deviation,
                           "status": o.status, "count": 1})
    return groups


def rms_force_error(result, force) -> float:
    m = result.model
    return float(np.sqrt(np.sum(m.weights * (force - m.reference) ** 2) / np.sum(m.weights)))


def to_dict(case, result) -> dict:
    prob, m = result.problem, result.model
    knee = prob.knee
    g = result.graft
    groups = distinct_optima(result)
    succ = [o.deviation for o in result.optima if o.success]
    scr = result.screening
    dev_scr = scr["deviation"]
    t_nat, f_nat = native_insertions(knee)
    doc = {
        "case": case.name,
        "knee": knee.name,
        "mode": prob.mode,
        "tibial_insertion_tibia_mm": _mm(result.tibial_insertion),
        "femoral_insertion_femur_mm": _mm(result.femoral_insertion),
        "native_tibial_insertion_tibia_mm": _mm(t_nat),
        "native_femoral_insertion_femur_mm": _mm(f_nat),
        "tibial_insertion_plane_mm": _mm(prob.tibial_region.plane.to_plane(result.tibial_insertion)),
        "femoral_insertion_plane_mm": _mm(prob.femoral_region.plane.to_plane(result.femoral_insertion)),
        "flexion_deg": np.round(np.degrees(m.flexion), 9).tolist(),
        "fixation_deg": round(math.degrees(prob.fixation), 9),
        "graft_force_N": g.graft_force.tolist(),
        "reference_force_N": m.reference.tolist(),
        "reference": prob.reference_label,
        "intact_acl_force_N": m.intact_force.tolist(),
        "graft_length_change_mm": (g.length_change * 1e3).tolist(),
        "graft_length_at_fixation_mm": g.fixation_length * 1e3,
        "element_forces_N": {n: g.forces[:, i].tolist() for i, n in enumerate(g.element_names)},
        "deviation": result.deviation,
        "objective": {"kind": prob.objective.kind, "weights": m.weights.tolist(),
                      "isometry_weight": prob.objective.isometry_weight, "tension_only": prob.objective.tension_only,
                      "rms_force_error_N": rms_force_error(result, g.graft_force)},
        "placement_error": result.placement_error,
        "robust_plan": result.robust,
        "solver": {
            "name": "ipopt (casadi.nlpsol, exact derivatives)",
            "status": result.status, "success": result.success, "message": result.message,
            "starts": len(result.optima), "succeeded": len(succ), "iterations": result.nit,
            "pieces": [len(prob.tibial_region.pieces()), len(prob.femoral_region.pieces())],
            "best": min(succ) if succ else None,
            "worst_local_optimum": max(succ) if succ else None,
            "spread": (max(succ) - min(succ)) if succ else None,
            "distinct_optima": [{"tibial_plane_mm": _mm(o["tibial_uv"]), "femoral_plane_mm": _mm(o["femoral_uv"]),
                                 "deviation": o["deviation"], "starts": o["count"]} for o in groups],
            "best_screened": float(np.min(dev_scr[np.isfinite(dev_scr)])),
            "optimum_not_worse_than_screening": bool(result.deviation <= np.min(dev_scr[np.isfinite(dev_scr)]) + 1e-15),
            "seed": prob.seed,
        },
        "screening": [{"tibial_mm": _mm(scr["tibial"][k]), "femoral_mm": _mm(scr["femoral"][k]),
                       "deviation": float(dev_scr[k]) if np.isfinite(dev_scr[k]) else None}
                      for k in range(len(dev_scr))],
        "timings_s": result.timings,
    }
    if has_landmarks(knee):
        doc["clinical"] = {
            "tibial": tibial_percent(knee, result.tibial_insertion),
            "femoral": femoral_percent(knee, result.femoral_insertion),
            "native_tibial": tibial_percent(knee, t_nat),
            "native_femoral": femoral_percent(knee, f_nat),
        }
    doc["candidates"] = []
    for cand in case.candidates:
        res = solve_graft(knee, cand.tibial, cand.femoral, m.flexion, prob.mode, prob.fixation, prob.load, m.intact)
        doc["candidates"].append({
            "name": cand.name, "tibial_insertion_tibia_mm": _mm(cand.tibial), "femoral_insertion_femur_mm": _mm(cand.femoral),
            "deviation": float(m.deviation(cand.tibial[None], cand.femoral[None])[0]),
            "graft_force_N": res.graft_force.tolist(), "rms_force_error_N": rms_force_error(result, res.graft_force)})
    return doc


def text(case, result, doc) -> str:
    prob = result.problem
    degs = doc["flexion_deg"]
    lines = [f"ACL graft plan: {case.name}",
             f"knee {prob.knee.name}, mode {prob.mode} ("
             + ("intact motion, graft in the ACL's place in the statics" if prob.mode == "native"
                else f"graft is the fifth constraint, length set at {doc['fixation_deg']:g} deg")
             + f"), drawer {prob.load.force:g} N",
             f"reference: {prob.reference_label}; objective {prob.objective.kind} over {degs[0]:g}-{degs[-1]:g} deg "
             f"({len(degs)} angles)", ""]
    t, f = doc["tibial_insertion_tibia_mm"], doc["femoral_insertion_femur_mm"]
    tn, fn = doc["native_tibial_insertion_tibia_mm"], doc["native_femoral_insertion_femur_mm"]
    shift_t = float(np.linalg.norm(np.subtract(t, tn)))
    shift_f = float(np.linalg.norm(np.subtract(f, fn)))
    lines.append("Recommended insertions (bone frames, mm; X anterior, Y proximal, Z lateral)")
    lines.append(f"  tibial   [{t[0]:7.2f} {t[1]:7.2f} {t[2]:7.2f}]   native [{tn[0]:7.2f} {tn[1]:7.2f} {tn[2]:7.2f}]   shift {shift_t:5.2f} mm")
    lines.append(f"  femoral  [{f[0]:7.2f} {f[1]:7.2f} {f[2]:7.2f}]   native [{fn[0]:7.2f} {fn[1]:7.2f} {fn[2]:7.2f}]   shift {shift_f:5.2f} mm")
    if "clinical" in doc:
        c = doc["clinical"]
        lines.append(f"  tibia, % of plateau: {c['tibial']['ap_depth_percent_from_anterior']:.1f} % AP depth from anterior, "
                     f"{c['tibial']['ml_width_percent_from_medial']:.1f} % ML width from medial "
                     f"(native {c['native_tibial']['ap_depth_percent_from_anterior']:.1f} %, "
                     f"{c['native_tibial']['ml_width_percent_from_medial']:.1f} %)")
        lines.append(f"  femur, quadrant grid: {c['femoral']['depth_percent_from_deep']:.1f} % depth from the deep border, "
                     f"{c['femoral']['height_percent_from_blumensaat']:.1f} % height from Blumensaat's line "
                     f"(native {c['native_femoral']['depth_percent_from_deep']:.1f} %, "
                     f"{c['native_femoral']['height_percent_from_blumensaat']:.1f} %)")
        lines.append("  (percentages relative to the knee file's landmarks; see its comments for how they were laid)")
    lines.append("")
    rows = [[d, a, b, a - b, dl] for d, a, b, dl in zip(degs, doc["graft_force_N"], doc["reference_force_N"],
                                                         doc["graft_length_change_mm"])]
    lines.append(report.format_table(["flexion_deg", "graft_N", "reference_N", "difference_N", "graft_dL_mm"], rows))
    lines.append("")
    lines.append(f"deviation J = {doc['deviation']:.4g} (RMS force error {doc['objective']['rms_force_error_N']:.2f} N)")
    pe = doc["placement_error"]
    lines.append(f"placement error, {pe['radius_mm']:g} mm disc on both bones ({pe['samples_per_bone']} points each): "
                 f"mean J {pe['mean']:.4g}, worst J {pe['worst']:.4g} (tibia alone {pe['tibial_only_worst']:.4g}, "
                 f"femur alone {pe['femoral_only_worst']:.4g})")
    if doc.get("robust_plan"):
        r = doc["robust_plan"]
        lines.append(f"robust plan (minimum expected J over the disc): tibial {np.round(r['tibial_insertion_tibia_mm'], 2).tolist()} mm, "
                     f"femoral {np.round(r['femoral_insertion_femur_mm'], 2).tolist()} mm; J {r['deviation']:.4g}, "
                     f"mean J over the disc {r['placement_error']['mean']:.4g} [{r['status']}]")
    s = doc["solver"]
    lines.append(f"solver: IPOPT from {s['starts']} starts over {s['pieces'][0]} x {s['pieces'][1]} convex pieces, "
                 f"{s['succeeded']} succeeded, {len(s['distinct_optima'])} distinct optima "
                 f"(J from {s['best']:.4g} to {s['worst_local_optimum']:.4g}); status {s['status']}"
                 if s["best"] is not None else f"solver: no local search succeeded; status {s['status']}")
    lines.append(f"screening: {len(doc['screening'])} pairs, best J {s['best_screened']:.4g}; "
                 f"plan {'not worse' if s['optimum_not_worse_than_screening'] else 'WORSE'} than the best screened pair")
    for cand in doc.get("candidates", []):
        lines.append(f"candidate '{cand['name']}': J {cand['deviation']:.4g}, RMS force error {cand['rms_force_error_N']:.2f} N")
    return "\n".join(lines)


def csv_files(doc) -> dict:
    rows = [[d, a, b, a - b, dl] for d, a, b, dl in zip(doc["flexion_deg"], doc["graft_force_N"],
                                                         doc["reference_force_N"], doc["graft_length_change_mm"])]
    forces = report.csv_text(["flexion_deg", "graft_N", "reference_N", "difference_N", "graft_length_change_mm"], rows)
    scr_rows = [[*s["tibial_mm"], *s["femoral_mm"], s["deviation"] if s["deviation"] is not None else "inf"]
                for s in doc["screening"]]
    screening = report.csv_text(["tibial_x_mm", "tibial_y_mm", "tibial_z_mm", "femoral_x_mm", "femoral_y_mm",
                                 "femoral_z_mm", "deviation"], scr_rows)
    return {"plan_forces.csv": forces, "screening.csv": screening}


def force_plot(result, doc) -> bytes:
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    degs = doc["flexion_deg"]
    ax.plot(degs, doc["reference_force_N"], "k-", lw=2, label=f"reference: {result.problem.reference_label}")
    ax.plot(degs, doc["graft_force_N"], "o-", color="C0", label="graft at the plan")
    ax.plot(degs, result.native.graft_force, "--", color="C2", label="graft at the native insertions")
    ax.set_xlabel("flexion [deg]")
    ax.set_ylabel("force [N] (tension +)")
    ax.set_title(f"{result.problem.knee.name}, {result.problem.mode} mode: J = {doc['deviation']:.3g}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return report.figure_png(fig)


def _outline(ax, shape, **kw):
    from ..plan.regions import Ellipse

    if isinstance(shape, Ellipse):
        pts = shape.boundary(np.linspace(0, 2 * math.pi, 200))
    else:
        pts = np.vstack([shape.vertices, shape.vertices[:1]])
    ax.plot(pts[:, 0] * 1e3, pts[:, 1] * 1e3, **kw)


def region_plot(result, doc) -> bytes:
    plt = report.pyplot()
    prob = result.problem
    scr = result.screening
    dev = np.where(np.isfinite(scr["deviation"]), scr["deviation"], np.nan)
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.2))
    t_nat, f_nat = native_insertions(prob.knee)
    for ax, region, uv_grid, pair_idx, plan, native, label in (
            (axes[0], prob.tibial_region, scr["uv_t"], scr["pair_t"], result.tibial_insertion, t_nat, "tibial (plateau plane)"),
            (axes[1], prob.femoral_region, scr["uv_f"], scr["pair_f"], result.femoral_insertion, f_nat, "femoral (notch wall)")):
        best = np.full(len(uv_grid), np.nan)
        for k in range(len(uv_grid)):
            vals = dev[pair_idx == k]
            if np.any(np.isfinite(vals)):
                best[k] = np.nanmin(vals)
        sc = ax.scatter(uv_grid[:, 0] * 1e3, uv_grid[:, 1] * 1e3, c=np.log10(best), s=18, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="log10 J (best partner)")
        _outline(ax, region.base, color="k", lw=1.2)
        for ex in region.exclusions:
            _outline(ax, ex, color="r", lw=1.2, ls="--")
        p = region.plane.to_plane(plan) * 1e3
        n = region.plane.to_plane(native) * 1e3
        ax.plot(*n, "rx", ms=10, mew=2, label="native insertion")
        ax.plot(*p, "w*", ms=16, mec="k", label="plan")
        disc = np.linspace(0, 2 * math.pi, 100)
        ax.plot(p[0] + prob.placement_radius * 1e3 * np.cos(disc), p[1] + prob.placement_radius * 1e3 * np.sin(disc),
                ":", color="0.3", lw=1, label=f"{prob.placement_radius * 1e3:g} mm drilling error")
        if result.robust:
            key = "tibial_uv_mm" if region is prob.tibial_region else "femoral_uv_mm"
            ax.plot(*result.robust[key], "c^", ms=9, mec="k", label="robust plan")
        ax.set_aspect("equal")
        ax.set_xlabel("u [mm] (along the native footprint's long axis)")
        ax.set_ylabel("v [mm]")
        ax.set_title(label)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8)
    fig.suptitle("allowed regions (black), excluded native footprint (red dashed), screened deviation")
    fig.subplots_adjust(bottom=0.2, wspace=0.35)
    return report.figure_png(fig)


def html_page(case, result, doc, pngs: dict[str, bytes]) -> str:
    """One self-contained page (plots embedded) a surgeon can open in any browser, offline."""
    import base64
    import html

    body = html.escape(text(case, result, doc))
    imgs = "".join(f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
                   f"<figcaption>{html.escape(name)}</figcaption></figure>" for name, data in pngs.items())
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>ACL graft plan: {html.escape(case.name)}</title>"
            "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
            "pre{background:#f6f6f6;padding:1em;overflow-x:auto;font-size:90%}img{max-width:100%}"
            "figure{margin:1.5em 0}</style></head><body>"
            f"<h1>ACL graft plan</h1><pre>{body}</pre>{imgs}"
            "<p><small>Computed by aclplan; every figure on this page comes from plan.json.</small></p>"
            "</body></html>\n")
