"""Part B: the clinical case study, reconstructed.

The method's Part B plans a patient whose ACL graft "cannot be positioned in its natural
insertion area ... too small for a surgical procedure", so "adjacent areas are chosen".  The
text was not available; this study rebuilds that setting and says so:

* the knee: feikes2003 with native footprints of the small-percentile size (mean - 2 SD of the
  areas in KSSTA 2015;23:3157-62: tibial 71.2 mm^2, femoral 19.8 mm^2; 2:1 ellipses);
* the fact that they are too small is computed: a tunnel of radius r fits an ellipse of short
  semi-axis b exactly when r <= b;
* the adjacent areas: discs tangent to the native footprint -- tibia anterior, posterior, medial,
  lateral; femur deep, shallow (along Blumensaat's line) and high, low (towards and away from it) --
  sized to hold the tunnel (radius: the tunnel's plus a 1 mm margin, the config's
  ``*_area_radius_mm``), since a surgeon drills a tunnel, not a point;
* every tibial area with every femoral area is planned in every mode (native, reconstructed; each
  mode's recommended plan is also evaluated in the compliant knee: graft force and ATT against the
  intact compliant knee) as the planner plans any case: the whole tunnel in its area and within the
  bone (the notch's back wall and roof line, the plateau's rim), the graft clear of the roof in full
  extension and, in native mode, not slackening.  A pair of areas where no plan keeps those limits is
  reported with the planner's named reason (an anterior tibial area impinges on the roof; a femoral
  area above the native footprint lies over Blumensaat's line), not planned anyway;
* the study prints the deviation per pair of areas (or why there is no plan), plots the force curves
  of the best plan per tibial area, and recommends, per mode, the acceptable plan (the verdict's
  checks all passed) with the least deviation.

    python -m studies.part_b [--config FILE] [--out DIR] [--json]
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np


from ..common import report_body, parser as study_parser, load_config, main as study_main

HERE = Path(__file__).parent
MM = 1e-3


def small_knee(knee, tibial_area, femoral_area):
    """The knee with its native footprints scaled to the given areas (2:1 ellipses) [m^2]."""
    fps = {}
    for key, area in (("tibial", tibial_area), ("femoral", femoral_area)):
        b = math.sqrt(area / (2 * math.pi))
        fps[key] = replace(knee.footprints[key], semi_axes=(2 * b, b))
    return replace(knee, footprints=fps)


def areas(knee, which, radius):
    """Adjacent discs tangent to the native footprint, in its plane: {name: (centre_uv, radius)} [m]."""
    from planner.app.case import footprint_plane

    fp = knee.footprints[which]
    plane = footprint_plane(knee, which)
    a, b = fp.semi_axes
    if which == "tibial":
        medial = np.array([0.0, 0.0, -1.0])  # right-knee computation frame: Z lateral
        sv = 1.0 if plane.e_v @ medial > 0 else -1.0
        return plane, {"anterior": (np.array([a + radius, 0.0]), radius), "posterior": (np.array([-a - radius, 0.0]), radius),
                       "medial": (np.array([0.0, sv * (b + radius)]), radius), "lateral": (np.array([0.0, -sv * (b + radius)]), radius)}
    lm = knee.landmarks
    sh = 1.0 if plane.e_u @ (lm["blumensaat_shallow_femur"] - lm["blumensaat_deep_femur"]) > 0 else -1.0
    hi = 1.0 if plane.e_v @ (lm["notch_floor_femur"] - lm["blumensaat_deep_femur"]) < 0 else -1.0
    return plane, {"deep": (np.array([-sh * (a + radius), 0.0]), radius), "shallow": (np.array([sh * (a + radius), 0.0]), radius),
                   "high": (np.array([0.0, hi * (b + radius)]), radius), "low": (np.array([0.0, -hi * (b + radius)]), radius)}


def _problem(knee, cfg, mode, t_area, f_area, plane_t, plane_f):
    from planner.app.case_clinical import clipped
    from planner.app.parsing import parse_flexion
    from planner.planning.problem import PlanProblem
    from planner.planning.regions import Ellipse, Region

    from planner.planning.problem import GraftSpec

    compliant = {} if mode != "compliant" else {"graft": GraftSpec(
        pretension_bounds=tuple(cfg["pretension_bounds_N"]), fixation_bounds=tuple(np.radians(cfg["fixation_bounds_deg"])))}
    prob = PlanProblem(knee=knee, tibial_region=None, femoral_region=None, mode=mode, name="part B", **compliant,
                       flexion=tuple(np.radians(parse_flexion(cfg["flexion_deg"], "flexion_deg"))), robust=False,
                       screening_points=cfg["screening_points"],
                       max_starts=cfg["compliant_max_starts" if mode == "compliant" else "max_starts"],
                       tunnel_diameter=cfg["tunnel_diameter_mm"] * MM, tunnel_apertures=True)
    rt = Region("tibial region", "tibia", plane_t, Ellipse(t_area[0], [1.0, 0.0], (t_area[1], t_area[1])))
    rf = Region("femoral region", "femur", plane_f, Ellipse(f_area[0], [1.0, 0.0], (f_area[1], f_area[1])))
    return replace(prob, tibial_region=clipped(rt, knee, "tibial", prob.back_wall, True),
                   femoral_region=clipped(rf, knee, "femoral", prob.back_wall, True))


def _chosen(cfg, which, plane, found):
    """The plane and the areas the config names under '<which>_areas' (all where it names none)."""
    from ..common import StudyError

    names = list(cfg[f"{which}_areas"])
    bad = [n for n in names if n not in found]
    if bad:
        raise StudyError(f"config '{which}_areas': unknown area '{bad[0]}' ({', '.join(found)})")
    return plane, {k: v for k, v in found.items() if not names or k in names}


def _check(cfg):
    from ..common import StudyError, check_modes

    check_modes(cfg["modes"])
    for key in ("pretension_bounds_N", "fixation_bounds_deg"):
        v = cfg[key]
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and 0 <= v[0] <= v[1]):
            raise StudyError(f"config '{key}' must be two increasing non-negative numbers (got {v!r})")


def _plan(problem):
    """The plan of one pair of areas, or the planner's reason why there is none (a one-line message)."""
    from planner.planning.multistart import solve_plan
    from planner.planning.problem import PlanError

    try:
        return solve_plan(problem)
    except PlanError as exc:
        return str(exc).splitlines()[0]


def run(config: dict | None = None, config_file: str | None = None) -> dict:
    from anatomy import load_knee
    from planner.app import report

    cfg = load_config(HERE / "config.toml", config, config_file)
    _check(cfg)
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    knee = small_knee(load_knee(cfg["knee"]), cfg["tibial_area_mm2"] * MM ** 2, cfg["femoral_area_mm2"] * MM ** 2)
    r_tunnel = 0.5 * cfg["tunnel_diameter_mm"] * MM
    fits = {k: bool(r_tunnel <= knee.footprints[k].semi_axes[1]) for k in ("tibial", "femoral")}
    plane_t, t_areas = _chosen(cfg, "tibial", *areas(knee, "tibial", cfg["tibial_area_radius_mm"] * MM))
    plane_f, f_areas = _chosen(cfg, "femoral", *areas(knee, "femoral", cfg["femoral_area_radius_mm"] * MM))
    plans = {}
    for mode in cfg["modes"]:
        for tn, ta in t_areas.items():
            for fn, fa in f_areas.items():
                plans[(mode, tn, fn)] = _plan(_problem(knee, cfg, mode, ta, fa, plane_t, plane_f))
    res = {"knee": knee, "fits": fits, "plans": plans, "t_areas": list(t_areas), "f_areas": list(f_areas),
           "modes": list(cfg["modes"]), "tunnel_radius": r_tunnel}
    res["summary"] = summary(res)
    files = {"part_b.json": report.json_text(res["summary"]), "part_b.txt": table(res), "forces.png": plot(res)}
    if cfg.get("out"):
        res["written"] = report.write_outputs(cfg["out"], files, "out")
    return res


def summary(res) -> dict:
    out = {"native_footprints": {k: {"semi_axes_mm": [v * 1e3 for v in res["knee"].footprints[k].semi_axes],
                                     "fits_tunnel": res["fits"][k]} for k in ("tibial", "femoral")},
           "tunnel_diameter_mm": 2e3 * res["tunnel_radius"], "deviation": {}, "recommendation": {}}
    out["no_plan"] = {}
    for mode in res["modes"]:
        plans = {f"{t}/{f}": res["plans"][(mode, t, f)] for t in res["t_areas"] for f in res["f_areas"]}
        devs = {k: (p.deviation if not isinstance(p, str) else None) for k, p in plans.items()}
        out["deviation"][mode] = devs
        out["no_plan"][mode] = {k: p for k, p in plans.items() if isinstance(p, str)}
        out["verdict"] = out.get("verdict", {})
        out["verdict"][mode] = {k: ("ACCEPTABLE" if p.acceptable else "NOT ACCEPTABLE: " + "; ".join(
            c.text for c in p.checks if not c.passed)) for k, p in plans.items() if not isinstance(p, str)}
        good = [k for k, p in plans.items() if not isinstance(p, str) and p.acceptable]
        planned = [k for k, p in plans.items() if not isinstance(p, str)]
        out["recommendation"][mode] = _entry(res, plans, min(good, key=devs.get)) if good else None
        # where no plan is acceptable, the least deviation still says how this mode's best plan performs
        out.setdefault("best_not_acceptable", {})[mode] = (
            _entry(res, plans, min(planned, key=devs.get)) if planned and not good else None)
    return out


def _entry(res, plans, key) -> dict:
    p = plans[key]
    return {"areas": key, "deviation": p.deviation, "rms_force_error_N": _rms(p.graft.force, p.reference_force),
            "tibial_insertion_tibia_mm": (p.tibial_insertion_tibia * 1e3).round(3).tolist(),
            "femoral_insertion_femur_mm": (p.femoral_insertion_femur * 1e3).round(3).tolist(),
            "in_compliant_knee": in_compliant_knee(res["knee"], p)}


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def in_compliant_knee(knee, plan) -> dict:
    """The plan evaluated in the compliant knee by the exact path: graft force and ATT next to the intact compliant
    knee's ACL force and ATT.  A native or reconstructed plan's graft there is the default one (171 N/mm, 90 N at
    30 deg: those modes do not choose it); a compliant plan's is its own (the pretension and fixation it chose)."""
    from anatomy import AclplanError
    from planner.graft.compliant_graft import compliant_graft

    t, f = knee.from_file_frame(plan.tibial_insertion_tibia), knee.from_file_frame(plan.femoral_insertion_femur)
    m = plan.graft_mechanics if plan.mode == "compliant" else {}
    own = {k: m[k] for k in ("stiffness", "pretension", "fixation") if k in m}
    try:
        r = compliant_graft(knee, t, f, plan.flexion, **own)
    except AclplanError as exc:
        return {"ok": False, "message": str(exc).splitlines()[0]}
    ok = r.ok & np.isfinite(r.intact_att)
    if not np.any(ok):
        return {"ok": False, "message": "no angle where both knees are held"}
    return {"ok": True, "angles": int(ok.sum()), "graft": _graft_words(plan, own),
            "rms_force_difference_N": _rms(r.graft_force[ok], r.intact_acl_force[ok]),
            "rms_att_difference_mm": float(np.sqrt(np.mean((r.att[ok] - r.intact_att[ok]) ** 2)) * 1e3)}


def _graft_words(plan, own) -> str:
    if not own:
        return "graft 171 N/mm, 90 N at 30 deg; not optimised there"
    return (f"its own graft: {own['stiffness'] * 1e-3:g} N/mm, {own['pretension']:.1f} N at "
            f"{math.degrees(own['fixation']):.1f} deg, optimised there")


def table(res) -> str:
    s = res["summary"]
    lines = [f"Part B (reconstructed setting): {res['knee'].name} with small-percentile native footprints; "
             f"a {s['tunnel_diameter_mm']:g} mm tunnel " + ", ".join(
                 f"{'fits' if v['fits_tunnel'] else 'does NOT fit'} the {k} footprint (short semi-axis {v['semi_axes_mm'][1]:.2f} mm)"
                 for k, v in s["native_footprints"].items())]
    for mode in res["modes"]:
        lines += ["", f"deviation J, {mode} mode (rows: tibial area, columns: femoral area; '-': no plan keeps the "
                      "clinical limits; '*': a plan the verdict does not accept)",
                  "            " + "".join(f"{f:>11}" for f in res["f_areas"])]
        for t in res["t_areas"]:
            cells = []
            for f in res["f_areas"]:
                d, v = s["deviation"][mode][f"{t}/{f}"], s["verdict"][mode].get(f"{t}/{f}", "")
                cells.append(f"{'-':>11}" if d is None else f"{d:10.4g}" + ("*" if not v.startswith("ACCEPTABLE") else " "))
            lines.append(f"{t:>12}" + "".join(cells))
        reasons = dict.fromkeys(m.split(":")[0] for m in s["no_plan"][mode].values())
        if reasons:
            lines.append("no plan: " + " | ".join(f"{sum(1 for m in s['no_plan'][mode].values() if m.startswith(r))} "
                                                  f"pairs: {r}" for r in reasons))
        r = s["recommendation"][mode]
        if r is None:
            lines.append(f"recommended ({mode}): none -- no pair of areas gives a plan the verdict accepts")
            r = s.get("best_not_acceptable", {}).get(mode)
            if r is None:
                continue
        lines.append(f"{'recommended' if s['recommendation'][mode] else 'least deviation (not acceptable)'} ({mode}): "
                     f"{r['areas']} (J {r['deviation']:.4g}, RMS force error {r['rms_force_error_N']:.1f} N), tibial "
                     f"{r['tibial_insertion_tibia_mm']} mm, femoral {r['femoral_insertion_femur_mm']} mm")
        c = r["in_compliant_knee"]
        lines.append(f"  in the compliant knee ({c.get('graft', 'graft 171 N/mm, 90 N at 30 deg; not optimised there')}): " + (
            f"graft vs intact ACL force RMS {c['rms_force_difference_N']:.1f} N, ATT RMS {c['rms_att_difference_mm']:.2f} mm "
            f"over {c['angles']} angles" if c["ok"] else f"failed: {c['message']}"))
    modes = res["modes"]
    if len(modes) > 1 and all(s["recommendation"][m] for m in modes):
        same = len({s["recommendation"][m]["areas"] for m in modes}) == 1
        lines.append(f"the modes {'agree' if same else 'DISAGREE'} on the areas to choose")
    return "\n".join(lines)


def plot(res) -> bytes:
    from planner.app import report

    plt = report.pyplot()
    fig, axes = plt.subplots(1, len(res["modes"]), figsize=(6 * len(res["modes"]), 4.5), squeeze=False)
    for ax, mode in zip(axes[0], res["modes"]):
        first = None
        for k, t in enumerate(res["t_areas"]):
            cands = [res["plans"][(mode, t, f)] for f in res["f_areas"] if not isinstance(res["plans"][(mode, t, f)], str)]
            if not cands:
                continue
            best = min(cands, key=lambda p: p.deviation)
            first = first or best
            ax.plot(np.degrees(best.flexion), best.graft.force, "o-", ms=3, color=f"C{k}", label=f"tibia {t} (J {best.deviation:.3g})")
        if first is not None:
            ax.plot(np.degrees(first.flexion), first.reference_force, "k-", lw=2, label="intact ACL")
        ax.set_xlabel("flexion [deg]")
        ax.set_ylabel("graft force [N]")
        ax.set_title(f"{mode} mode: best plan per tibial area")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    return report.figure_png(fig)


def _body(args) -> int:
    return report_body(args, run, lambda r: r["summary"], table)


def main(argv=None) -> int:
    parser = study_parser("part_b", __doc__, "part_b.json, part_b.txt and forces.png")
    return study_main(parser, _body, argv)
