"""Writing a knee as a knee/1 file (mm, the knee's own frame), for calibrated and built knees."""

from __future__ import annotations

import math

import numpy as np

from .geometry import KneeGeometry


def _v(knee, x, scale=1e3) -> str:
    return "[" + ", ".join(f"{c:.12g}" for c in knee.to_file_frame(np.asarray(x)) * scale) + "]"


def _elements(knee) -> list[str]:
    lines = []
    for lig in knee.ligaments:
        lines += ["[[ligament]]", f'name = "{lig.name}"', f"femur = {_v(knee, lig.femur)}", f"tibia = {_v(knee, lig.tibia)}",
                  f"length = {lig.length * 1e3:.9g}", ""]
    for c in knee.contacts:
        lines += ["[[contact]]", f'name = "{c.name}"', f'kind = "{c.kind}"', f"sphere_centre_femur = {_v(knee, c.sphere_centre_femur)}",
                  f"radius = {c.radius * 1e3:.9g}"]
        if c.kind == "sphere_on_plane":
            lines += [f"plane_point_tibia = {_v(knee, c.plane_point_tibia)}", f"plane_normal_tibia = {_v(knee, c.plane_normal_tibia, 1.0)}"]
        else:
            lines += [f"tibial_centre_tibia = {_v(knee, c.tibial_centre_tibia)}", f"tibial_radius = {c.tibial_radius * 1e3:.9g}"]
        lines.append("")
    return lines


def _extras(knee) -> list[str]:
    lines = []
    for key, fp in knee.footprints.items():
        lines += [f"[footprint.{key}]", f"centre = {_v(knee, fp.centre)}", f"axis_long = {_v(knee, fp.axis_long, 1.0)}",
                  f"normal = {_v(knee, fp.normal, 1.0)}", f"semi_axes = [{fp.semi_axes[0] * 1e3:.12g}, {fp.semi_axes[1] * 1e3:.12g}]", ""]
    if knee.landmarks:
        lines += ["[landmarks]"] + [f"{k} = {_v(knee, v)}" for k, v in knee.landmarks.items()] + [""]
    c = knee.compliance
    lines += ["[compliance]", f"joint_compression_N = {c.joint_compression:.9g}",
              f"contact_stiffness_N_per_mm = {c.contact_stiffness * 1e-3:.9g}", f"load_point_mm = {_v(knee, c.load_point_tibia)}"]
    lines += ([f'rest_reference = "{c.rest_reference}"'] if c.rest_reference != "rigid" else []) + [""]
    for w in knee.wraps.values():
        axes = knee.to_file_frame(w.axes) if knee.mirrored else w.axes
        dims = (f"semi_axes = [{', '.join(f'{d * 1e3:.12g}' for d in w.dimensions)}]" if w.kind == "ellipsoid" else
                f"radius = {w.dimensions[0] * 1e3:.12g}\nlength = {w.dimensions[1] * 1e3:.12g}")
        lines += ["[[wrap]]", f'name = "{w.name}"', f'kind = "{w.kind}"', f'side = "{w.side}"', f"centre = {_v(knee, w.centre)}",
                  "axes = [" + ", ".join("[" + ", ".join(f"{v:.15g}" for v in row) + "]" for row in axes) + "]", dims]
        if w.source:
            lines.append(f"source = {w.source!r}".replace("'", '"'))
        lines.append("")
    for f in knee.fibres:
        lines += ["[[fibre]]", f'name = "{f.name}"', f'ligament = "{f.ligament}"', f"femur = {_v(knee, f.femur)}",
                  f"tibia = {_v(knee, f.tibia)}", f"stiffness_N = {f.stiffness:.9g}", f"reference_strain = {f.reference_strain:.12g}",
                  f"slack_length = {f.slack_length * 1e3:.12g}"]
        if f.bundle:
            lines.append(f'bundle = "{f.bundle}"')
        if f.wrap:
            lines.append(f'wrap = "{f.wrap}"')
        if f.source:
            lines.append(f"source = {f.source!r}".replace("'", '"'))
        lines.append("")
    return lines


def knee_toml(knee: KneeGeometry, comments: list[str] = ()) -> str:
    """The knee as a knee/1 document; ``comments`` go at the top (provenance)."""
    head = [f"# {c}" for c in comments] + ['schema = "knee/1"', f'name = "{knee.name}"', f'side = "{knee.side}"',
                                           'length_unit = "mm"', f"reference_flexion_deg = {math.degrees(knee.reference_flexion):.9g}"]
    if knee.source:
        head.append(f"source = {knee.source!r}".replace("'", '"'))
    return "\n".join(head + [""] + _elements(knee) + _extras(knee) + _scan(knee))


def _scan(knee) -> list[str]:
    sc = knee.scan
    if not sc:
        return []
    rows = ", ".join("[" + ", ".join(f"{v:.15g}" for v in row) + "]" for row in sc["axes"])
    return ["# where this file's frame sits in the scan: x_scan = origin + axes^T x_file (scan system and units)",
            "[scan]", f'coordinate_system = "{sc["system"]}"', f'units = "{sc["units"]}"',
            "origin = [" + ", ".join(f"{v:.12g}" for v in sc["origin"]) + "]", f"axes = [{rows}]", ""]
