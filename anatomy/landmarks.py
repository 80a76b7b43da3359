"""The landmark vocabulary of ``aclplan knee build``: labels (case-insensitive; spaces, hyphens and
dots count as underscores) and their synonyms.  A surface-point label is a name followed by a
number (``medial_condyle_1``, ``Medial condyle-2``); a footprint is a closed curve named so, or
numbered points of a point list labelled so (``acl_tibial_footprint_1``, ... in order)."""

from __future__ import annotations

import re

from .markups import MarkupsError

#: single points: canonical name -> synonyms
POINTS = {
    "acl_femur": ("acl_femoral", "femoral_acl", "acl_f", "acl_femoral_insertion"),
    "acl_tibia": ("acl_tibial", "tibial_acl", "acl_t", "acl_tibial_insertion"),
    "pcl_femur": ("pcl_femoral", "femoral_pcl", "pcl_f", "pcl_femoral_insertion"),
    "pcl_tibia": ("pcl_tibial", "tibial_pcl", "pcl_t", "pcl_tibial_insertion"),
    "mcl_femur": ("mcl_femoral", "femoral_mcl", "mcl_f", "mcl_femoral_insertion"),
    "mcl_tibia": ("mcl_tibial", "tibial_mcl", "mcl_t", "mcl_tibial_insertion"),
    "acl_am_femur": ("am_femur", "acl_am_femoral"), "acl_am_tibia": ("am_tibia", "acl_am_tibial"),
    "acl_pl_femur": ("pl_femur", "acl_pl_femoral"), "acl_pl_tibia": ("pl_tibia", "acl_pl_tibial"),
    "lcl_femur": ("lcl_femoral", "femoral_lcl"), "lcl_fibula": ("lcl_tibia", "lcl_fibular", "fibular_head"),
    "medial_epicondyle": ("epicondyle_medial", "me", "mec"),
    "lateral_epicondyle": ("epicondyle_lateral", "le", "lec"),
    "hip_centre": ("hip_center", "hip", "femoral_head_centre", "femoral_head_center", "fhc"),
    "femoral_shaft": ("femur_shaft", "shaft_femur"),
    "ankle_centre": ("ankle_center", "ankle", "intermalleolar_midpoint", "ajc"),
    "tibial_shaft": ("tibia_shaft", "shaft_tibia"),
    "plateau_anterior": ("plateau_anterior_tibia",), "plateau_posterior": ("plateau_posterior_tibia",),
    "plateau_medial": ("plateau_medial_tibia",), "plateau_lateral": ("plateau_lateral_tibia",),
    "blumensaat_deep": ("blumensaat_deep_femur",), "blumensaat_shallow": ("blumensaat_shallow_femur",),
    "notch_floor": ("notch_floor_femur",),
}
#: surface-point groups: name -> (synonyms, the least number of points)
GROUPS = {
    "medial_condyle": (("medial_femoral_condyle", "mfc"), 4),
    "lateral_condyle": (("lateral_femoral_condyle", "lfc"), 4),
    "medial_plateau": (("medial_tibial_plateau", "mtp"), 3),
    "lateral_plateau": (("lateral_tibial_plateau", "ltp"), 3),
}
#: closed curves (by the markup's name): name -> synonyms
CURVES = {
    "acl_tibial_footprint": ("acl_footprint_tibia", "tibial_footprint", "acl_tibia_footprint"),
    "acl_femoral_footprint": ("acl_footprint_femur", "femoral_footprint", "acl_femur_footprint"),
}
REQUIRED = ("acl_femur", "acl_tibia", "pcl_femur", "pcl_tibia", "mcl_femur", "mcl_tibia", "medial_epicondyle",
            "lateral_epicondyle", "medial_condyle", "lateral_condyle", "medial_plateau", "lateral_plateau")
EITHER = (("hip_centre", "femoral_shaft"), ("ankle_centre", "tibial_shaft"))


def normal_label(label: str) -> str:
    return re.sub(r"_+", "_", re.sub(r"[\s\-.]+", "_", label.strip().lower())).strip("_")


def _lookup(table: dict) -> dict:
    out = {}
    for canon, syn in table.items():
        for name in (canon,) + tuple(syn):
            out[name] = canon
    return out


_POINTS, _GROUPS, _CURVES = _lookup(POINTS), _lookup({k: v[0] for k, v in GROUPS.items()}), _lookup(CURVES)
_SUFFIX = re.compile(r"^(.*?)_?(\d+)$")


def classify(path, fiducials: dict, curves: dict):
    """(points {canonical: LPS}, groups {canonical: (k, 3)}, footprint outlines {canonical: (k, 3)},
    unknown labels).  A label used twice is an error naming it."""
    import numpy as np

    points, groups, unknown, seen, listed = {}, {}, [], {}, {}
    for label, x in fiducials.items():
        key = normal_label(label)
        if key in seen:
            raise MarkupsError(f"{path}: label '{label}' is used twice (as '{seen[key]}'): labels must be unique")
        seen[key] = label
        if key in _POINTS:
            canon = _POINTS[key]
            if canon in points:
                raise MarkupsError(f"{path}: landmark '{canon}' is given twice (label '{label}' and a synonym)")
            points[canon] = x
            continue
        m = _SUFFIX.match(key)
        if m and m.group(1) in _GROUPS:
            groups.setdefault(_GROUPS[m.group(1)], []).append(x)
        elif m and m.group(1) in _CURVES:  # an outline given as numbered points of a point list
            listed.setdefault(_CURVES[m.group(1)], []).append((int(m.group(2)), x))
        else:
            unknown.append(label)
    outlines = {k: np.array([x for _, x in sorted(v, key=lambda e: e[0])]) for k, v in listed.items()}
    for name, pts in curves.items():
        key = normal_label(name)
        if key in _CURVES:  # other curves (regions) are read by the case file, not here
            outlines[_CURVES[key]] = pts
    return points, {k: np.array(v) for k, v in groups.items()}, outlines, unknown
