"""What report.html's script draws and computes with, from the PlanResult and its document: the exact
region shapes (planning.explore), the clinical view of each bone (the same affine map from region-plane
(u, v) to millimetres as regions.png: anatomy_figures.View), what to draw, and the plan's own curve and
figures (the page shows them at load, equal to the summary)."""

from __future__ import annotations

import math

import numpy as np

from .anatomy_figures import View


def _view(result, which) -> dict:
    k = 0 if which == "tibial" else 1
    if result.clinical:
        v = View(result, which)
        a, b = v.affine()
        w, d = v.size
        if which == "tibial":
            phi = np.linspace(0, 2 * math.pi, 97)
            lines = [[[w / 2 + w / 2 * math.cos(p), -d / 2 + d / 2 * math.sin(p)] for p in phi]]
            labels = {"left": "medial", "right": "lateral", "top": "anterior", "bottom": "posterior"}
            axes = ["mm from the medial edge", "mm from the anterior edge"]
        else:
            lines = [[[0.0, 0.0], [w, 0.0]]]
            wall = result.limits.get("back_wall", 0.0) * 1e3
            lines.append([[wall, 0.0], [wall, -d]])
            labels = {"left": "deep", "right": "shallow", "top": "roof: Blumensaat's line", "bottom": "towards the notch floor"}
            axes = ["mm along Blumensaat's line from the deep border", "mm below the line"]
        return {"A": (a * 1.0).tolist(), "b": b.tolist(), "size": [w, d], "flip": bool(v.left and which == "tibial"),
                "lines": lines, "labels": labels, "axes": axes, "grid": [25, 50, 75] + ([100] if which == "femoral" else []),
                "percent": ["% of the ML width from medial", "% of the AP depth from anterior"] if which == "tibial" else
                ["% depth from the deep border", "% of the notch height"]}
    pic = result.regions[k]
    lo, hi = np.min(pic.outline_uv, axis=0) * 1e3, np.max(pic.outline_uv, axis=0) * 1e3
    return {"A": [[1e3, 0.0], [0.0, 1e3]], "b": [0.0, 0.0], "size": (hi - lo).tolist(), "flip": False, "lines": [],
            "labels": {}, "axes": ["u [mm]", "v [mm]"], "grid": [], "percent": None}


def page_data(result, doc) -> dict:
    draw = {}
    for k, which in enumerate(("tibial", "femoral")):
        pic = result.regions[k]
        o = result.point_optimum
        draw[which] = {"outline": np.asarray(pic.outline_uv).tolist(), "exclusions": [np.asarray(e).tolist() for e in pic.exclusions_uv],
                       "native": np.asarray(result.native_uv[k]).tolist(),
                       "zone": np.asarray(result.zone.get(f"{which}_uv", np.zeros((0, 2)))).tolist() if result.zone else [],
                       "optimum": None if not o else np.asarray(o[f"{which}_uv"]).tolist()}
    explore = {k: v for k, v in result.explore.items() if k not in ("isometry", "landmarks")}
    plan = {"tibial_uv": result.tibial_uv.tolist(), "femoral_uv": result.femoral_uv.tolist(),
            "force_N": None if result.graft.force is None else result.graft.force.tolist(),
            "rms_N": doc["objective"]["rms_force_error_N"], "deviation": doc["deviation"]}
    return {"explore": explore, "views": {w: _view(result, w) for w in ("tibial", "femoral")}, "draw": draw, "plan": plan,
            "placement_radius": result.placement_error.radius}
