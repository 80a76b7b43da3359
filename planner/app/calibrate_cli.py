"""``aclplan calibrate``: fit the compliant knee's reference strains to measured laxity."""

from __future__ import annotations

import math
import sys
from datetime import date

import numpy as np

from .parsing import UsageError
from .report import check_out_file, format_table, json_text, write_file


def parse_laxity(spec: str):
    from ..model.calibration import LaxityPoint

    parts = spec.split(":")
    try:
        deg, load, att = (float(v) for v in parts)
    except ValueError:
        raise UsageError(f"--laxity '{spec}': expected FLEXION_DEG:LOAD_N:ATT_MM (three numbers)") from None
    if not all(math.isfinite(v) for v in (deg, load, att)):
        raise UsageError(f"--laxity '{spec}': numbers must be finite")
    if load <= 0:
        raise UsageError(f"--laxity '{spec}': the load must be positive (got {load:g} N)")
    if att <= 0:
        raise UsageError(f"--laxity '{spec}': the translation must be positive (got {att:g} mm)")
    return LaxityPoint(math.radians(deg), load, att * 1e-3)


def _doc(cal, source) -> dict:
    return {"knee": cal.knee.name, "source_knee": source, "success": cal.success, "status": cal.status, "nit": cal.nit,
            "stiffness_scale": cal.stiffness_scale,
            "points": [{"flexion_deg": round(math.degrees(p.flexion), 9), "load_N": p.load, "measured_att_mm": p.att * 1e3,
                        "default_att_mm": None if not np.isfinite(d) else d * 1e3,
                        "fitted_att_mm": None if not np.isfinite(m) else m * 1e3,
                        "residual_mm": None if not np.isfinite(m) else (m - p.att) * 1e3}
                       for p, d, m in zip(cal.points, cal.default_att, cal.model_att)],
            "reference_strains": {n: {"default": a, "fitted": b} for n, (a, b) in cal.strains.items()}}


def _text(doc) -> str:
    rows = [[f"{p['flexion_deg']:g}", f"{p['load_N']:g}", f"{p['measured_att_mm']:.2f}",
             "-" if p["default_att_mm"] is None else f"{p['default_att_mm']:.2f}",
             "-" if p["fitted_att_mm"] is None else f"{p['fitted_att_mm']:.2f}",
             "failed" if p["residual_mm"] is None else f"{p['residual_mm']:+.2f}"] for p in doc["points"]]
    strains = [[n, f"{v['default']:.4f}", f"{v['fitted']:.4f}"] for n, v in doc["reference_strains"].items()]
    return "\n".join([f"calibration of {doc['source_knee']} to {len(rows)} laxity points: IPOPT {doc['status']} "
                      f"({doc['nit']} iterations), stiffness scale {doc['stiffness_scale']:.3f}",
                      "ATT of the forward model (re-solved with the fitted parameters), residual = model - measured", "",
                      format_table(["flexion_deg", "load_N", "measured_mm", "default_mm", "fitted_mm", "residual_mm"], rows), "",
                      format_table(["fibre", "eps_r default", "eps_r fitted"], strains)])


def cmd_calibrate(args) -> int:
    from anatomy import load_knee
    from anatomy.writer import knee_toml

    from ..model.calibration import CalibrationError, calibrate

    if not args.laxity:
        raise UsageError("give at least one --laxity FLEXION_DEG:LOAD_N:ATT_MM")
    points = [parse_laxity(s) for s in args.laxity]
    seen = {}
    for spec, p in zip(args.laxity, points):  # one measured translation per flexion and load: two would contradict
        other, att = seen.setdefault((round(p.flexion, 12), round(p.load, 9)), (spec, p.att))
        if att != p.att:
            raise UsageError(f"--laxity '{other}' and '{spec}': two translations at the same flexion and load")
    out = check_out_file(args.out)
    knee = load_knee(args.knee)
    cal = calibrate(knee, points, args.fit_stiffness)
    doc = _doc(cal, args.knee)
    why = cal.failure()
    if why is not None:
        raise CalibrationError(f"calibration of {args.knee} failed: {why}; no file written")
    miss = cal.misses()
    doc["targets_met"], doc["misses"] = miss is None, miss
    comments = [f"Calibrated by aclplan calibrate on {date.today().isoformat()} from {args.knee}:",
                "reference strains fitted to laxity " + ", ".join(args.laxity) + " (FLEXION_DEG:LOAD_N:ATT_MM)",
                f"stiffness scale {cal.stiffness_scale:.6g}; residuals (mm) "
                + ", ".join(f"{p['residual_mm']:+.3f}" for p in doc["points"])]
    if miss:
        comments.insert(0, "WARNING: TARGETS MISSED -- " + miss)
        print(f"aclplan: warning: TARGETS MISSED: {miss}", file=sys.stderr)
    sys.stdout.write(json_text(doc) if args.json else ("WARNING: TARGETS MISSED: " + miss + "\n" if miss else "") + _text(doc) + "\n")
    write_file(out, knee_toml(cal.knee, comments))
    print(f"wrote {out}", file=sys.stderr)
    return 0
