"""``plan.mrk.json``: the plan as a 3D Slicer point list, so that loading it over the patient's images
shows where the tunnels enter -- in the scan's coordinate system and units when the knee was built
from markups (``aclplan knee build`` records where its frame sits in the scan), else in the knee
frame (the femur frame at the reference pose, mm; labelled so)."""

from __future__ import annotations

import json

import numpy as np

from anatomy.markups import UNITS, ScanFrame, fiducials_document


def to_scan(scan: dict, x_file) -> np.ndarray:
    """Knee file frame [m] -> LPS [m] of the scan the knee was built from."""
    frame = ScanFrame(scan["system"], scan["units"])
    return frame.from_file(scan["origin"] + np.atleast_2d(x_file) @ np.asarray(scan["axes"]) / UNITS[scan["units"]])


def from_scan(scan: dict, lps) -> np.ndarray:
    """LPS [m] -> the knee file frame [m] (the inverse of :func:`to_scan`)."""
    frame = ScanFrame(scan["system"], scan["units"])
    return (frame.to_file(np.atleast_2d(lps)) - scan["origin"]) @ np.asarray(scan["axes"]).T * UNITS[scan["units"]]


def plan_points(result) -> dict:
    """label -> knee-file-frame point [m] (tibial points in the tibia frame = the femur frame at the
    reference pose)."""
    pts = {"plan tibial insertion": result.tibial_insertion_tibia, "plan femoral insertion": result.femoral_insertion_femur}
    if result.robust is not None:
        pts["robust tibial insertion"] = result.robust.tibial_insertion_tibia
        pts["robust femoral insertion"] = result.robust.femoral_insertion_femur
    pts["native tibial insertion"] = result.native.tibial_insertion_tibia
    pts["native femoral insertion"] = result.native.femoral_insertion_femur
    for which, centre in (result.footprint_centres or {}).items():
        pts[f"native {which} footprint centre"] = centre
    return pts


def plan_markups(result) -> str:
    pts = plan_points(result)
    if result.scan:
        lps = {k: to_scan(result.scan, v)[0] for k, v in pts.items()}
        frame = ScanFrame(result.scan["system"], result.scan["units"])
        desc = {k: f"{k} ({result.mode} mode), scan frame {frame.system} {frame.units}" for k in pts}
        doc = fiducials_document(lps, frame, f"ACL plan {result.case}", desc)
    else:  # knee frame, mm: not a scan frame, and said so
        desc = {k: f"{k} ({result.mode} mode), knee frame of {result.knee} (femur frame at the reference pose), mm -- "
                   "not a scan frame" for k in pts}
        doc = fiducials_document(pts, ScanFrame("LPS", "mm"), f"ACL plan {result.case} (knee frame, not a scan frame)", desc)
    return json.dumps(doc, indent=2) + "\n"
