"""What the interactive report needs to answer "what if I drill here" in the browser, computed here:
in native mode the per-angle screws of the reciprocity closed form (the native batch's: with
d = f - x_t, x_t = p + R t, the graft force is scale |d| / (d . (a + omega x x_t)), a + omega x x the
velocity field of the twist reciprocal to the other elements and Mz); in the other modes the
screened grid's force curves (the page shows the nearest screened pair).  Computation frame, SI."""

from __future__ import annotations

import numpy as np

from ..graft.native import reciprocal_twist
from ..model.screws import force_part, moment_part


def _plane(region) -> dict:
    pl = region.plane
    return {"origin": pl.origin.tolist(), "e_u": pl.e_u.tolist(), "e_v": pl.e_v.tolist()}


def _shape(shape) -> dict:
    if shape.kind == "ellipse":
        return {"kind": "ellipse", "centre": shape.centre.tolist(), "axis": shape.axis.tolist(), "semi_axes": list(shape.semi_axes)}
    return {"kind": "polygon", "vertices": shape.vertices.tolist()}


def region_shapes(prob, which) -> dict:
    """A region exactly as the planner sees it, for the page's membership tests: its outline, exclusions
    (polygons by their convex parts, as the planner splits them), clips, and the tunnel radius."""
    region = prob.tibial_region if which == "tibial" else prob.femoral_region
    ex = [_shape(p) for e in region.exclusions for p in (e.parts if e.kind == "polygon" else (e,))]
    return {"base": _shape(region.base), "exclusions": ex, "exclusion_labels": [
        f"excluded area {k + 1}" for k, e in enumerate(region.exclusions) for _ in (e.parts if e.kind == "polygon" else (e,))],
            "clips": [{"normal": c.normal.tolist(), "offset": c.offset, "label": c.label} for c in region.clips],
            "radius": prob.tunnel_radius(which), "apertures": prob.tunnel_apertures}


def explore_payload(model, scr) -> dict:
    prob = model.problem
    out = {"mode": prob.mode, "flexion_deg": np.degrees(model.flexion).tolist(), "reference_N": model.reference.tolist(),
           "weights": model.weights.tolist(), "planes": {"tibial": _plane(prob.tibial_region),
                                                           "femoral": _plane(prob.femoral_region)},
           "shapes": {w: region_shapes(prob, w) for w in ("tibial", "femoral")}}
    if prob.mode == "native":
        angles = []
        for pose, scale in zip(model.poses, model.batch.scale):
            w = reciprocal_twist(prob.knee, pose, prob.load)
            angles.append({"R": pose.R.tolist(), "p": pose.p.tolist(), "a": force_part(w).tolist(),
                           "omega": moment_part(w).tolist(), "scale": float(scale)})
        out["screws"] = angles
    else:
        force = np.asarray(scr["force"], float)
        out["grid"] = {"tibial_uv": scr["uv_t"].tolist(), "femoral_uv": scr["uv_f"].tolist(), "n_femoral": len(scr["uv_f"]),
                       "force_N": [None if not np.all(np.isfinite(row)) else row.round(9).tolist() for row in force],
                       "not_evaluated": np.flatnonzero(scr.get("not_evaluated", np.zeros(0, bool))).tolist()}
    return out


def native_force(payload: dict, t, f) -> np.ndarray:
    """The page's formula in numpy (a check of the embedded screws against the batch)."""
    out = []
    for a in payload["screws"]:
        x = np.asarray(a["p"]) + np.asarray(a["R"]) @ np.asarray(t)
        d = np.asarray(f) - x
        vel = np.asarray(a["a"]) + np.cross(a["omega"], x)
        out.append(a["scale"] * np.linalg.norm(d) / (d @ vel))
    return np.array(out)


def isometry_map(model, t, n=1600) -> dict:
    """The graft's length change over the grid (max - min, on the intact motion) [m] for the plan's
    tibial insertion t (computation frame) and every femoral point of a fine grid of the region."""
    region = model.problem.femoral_region
    uv = region.grid(n)
    f = region.plane.to_bone(uv)
    x = np.array([p.p + p.R @ np.asarray(t) for p in model.poses])  # (n_angles, 3)
    lengths = np.linalg.norm(f[:, None, :] - x[None, :, :], axis=2)
    return {"femoral_uv": uv.tolist(), "length_change_range": (lengths.max(axis=1) - lengths.min(axis=1)).tolist()}
