"""An imported OpenSim knee (:mod:`anatomy.osim`) as a knee/1 document.

* fibres: every strand as a ``[[fibre]]`` (name, bundle, ligament, insertions, ``stiffness_N`` = the
  model's linear_stiffness, ``slack_length`` as published -- never retuned), with its wrap object;
* wrap objects as ``[[wrap]]`` tables (centre, axes, semi-axes or radius and length);
* the five-link rigid version (the seed method): given, or provisional -- per ligament the line between the
  centroids of its strands' insertions (the importer then replaces it by the isometric fibres of
  :mod:`planner.model.isometric`) -- and the two condyle contacts from the contacts file;
* the native ACL footprints: the ellipses of the ACL strands' insertions on each bone (centroid, the
  plane and principal axes of the points, semi-axes two standard deviations -- those of an evenly filled
  ellipse): the spread of a dozen strand ends, not a traced footprint outline (on lenhart2015 the tibial one
  comes out long medio-laterally);
* provenance in the file's comments: the model file and its SHA-256, the joint, the strands left out.
"""

from __future__ import annotations

import numpy as np

from .errors import AclplanError
from .osim import Imported

RIGID = {"ACL": None, "PCL": None, "MCL": "MCLs"}  # ligament -> the bundle used for the rigid link (None: all)


class KneeImportError(AclplanError):
    """An imported knee that cannot become a knee/1 file (a ligament missing, no contacts)."""


def _mm(x):
    return [round(float(v) * 1e3, 9) for v in x]


def rigid_links(imp: Imported) -> list[dict]:
    out = []
    for lig, bundle in RIGID.items():
        strands = [s for s in imp.strands if s.ligament == lig and (bundle is None or s.bundle == bundle
                                                                    or not any(x.bundle == bundle for x in imp.strands))]
        if not strands:
            raise KneeImportError(f"no {lig} strands in the model: the rigid five-link knee needs an {lig} (give --bundles "
                               "so that its strands are named)")
        f = np.mean([s.femur for s in strands], axis=0)
        t = np.mean([s.tibia for s in strands], axis=0)
        out.append({"name": lig, "femur": _mm(f), "tibia": _mm(t), "length": round(float(np.linalg.norm(f - t)) * 1e3, 9)})
    return out


def footprints(imp: Imported) -> dict:
    acl = [s for s in imp.strands if s.ligament == "ACL"]
    out = {}
    for key, pts, up in (("tibial", [s.tibia for s in acl], 1), ("femoral", [s.femur for s in acl], 2)):
        p = np.array(pts)
        c = p.mean(axis=0)
        w, v = np.linalg.eigh(np.cov((p - c).T, bias=True))
        v[:, 0] *= np.sign(v[up, 0]) or 1.0  # normals as the bundled knees have them: tibial proximal, femoral lateral
        out[key] = {"centre": _mm(c), "axis_long": [round(float(x), 12) for x in v[:, 2]],
                    "normal": [round(float(x), 12) for x in v[:, 0]],
                    "semi_axes": [round(2e3 * float(np.sqrt(max(w[2], 0.0))), 9), round(2e3 * float(np.sqrt(max(w[1], 0.0))), 9)]}
    return out


def document(imp: Imported, extra: dict, name: str, links=None) -> dict:
    """The knee/1 document (mm): the imported strands and wraps, the rigid links (``links``: knee/1 [[ligament]]
    tables in mm; default the strand-centroid lines, a provisional version to compute the isometric one from),
    and what ``extra`` (the contacts file: ``[[contact]]``, optional ``[landmarks]``, ``[compliance]``,
    ``[footprint.*]``) adds."""
    if len(extra.get("contact", [])) != 2:
        raise KneeImportError("the contacts file must give the two condyle contacts ([[contact]] tables, knee/1 fields, mm)")
    fibres = []
    for s in imp.strands:
        f = {"name": s.name, "ligament": s.ligament, "bundle": s.bundle, "femur": _mm(s.femur), "tibia": _mm(s.tibia),
             "stiffness_N": s.stiffness, "slack_length": round(s.slack_length * 1e3, 9),
             "source": f"{imp.source['file']} (Blankevoort1991Ligament {s.name})"}
        if len(s.wraps) > 1:
            raise KneeImportError(f"ligament '{s.name}' wraps over {len(s.wraps)} objects; one is supported")
        if s.wraps:
            f["wrap"] = s.wraps[0]
        fibres.append(f)
    wraps = []
    for w in imp.wraps.values():
        d = {"name": w.name, "kind": w.kind, "side": w.side, "centre": _mm(w.centre),
             "axes": [[round(float(v), 15) for v in row] for row in w.axes], "source": f"{imp.source['file']} ({w.name})"}
        if w.kind == "ellipsoid":
            d["semi_axes"] = _mm(w.dimensions)
        else:
            d["radius"], d["length"] = (round(v * 1e3, 9) for v in w.dimensions)
        wraps.append(d)
    doc = {"schema": "knee/1", "name": name, "side": "right", "length_unit": "mm", "reference_flexion_deg": 0.0,
           "source": f"{imp.source['file']} (SHA-256 {imp.source['sha256']}), joint {imp.joint}",
           "ligament": links if links is not None else rigid_links(imp), "contact": extra["contact"], "fibre": fibres, "wrap": wraps,
           "footprint": extra.get("footprint") or footprints(imp)}
    for key in ("landmarks", "compliance"):
        if key in extra:
            doc[key] = extra[key]
    unknown = sorted(set(extra) - {"contact", "landmarks", "compliance", "footprint", "source", "comments"})
    if unknown:
        raise KneeImportError(f"the contacts file has a field the importer does not take: '{unknown[0]}' (allowed: contact, "
                           "landmarks, compliance, footprint, source)")
    return doc


def comments(imp: Imported, extra_source: str = "", rigid: str = "") -> list[str]:
    lines = [f"Imported by aclplan knee import from {imp.source['file']} (SHA-256 {imp.source['sha256']}), joint "
             f"'{imp.joint}' ({imp.femur_body} -> {imp.tibia_body}, coordinates {', '.join(imp.coordinates)}).",
             f"{len(imp.strands)} Blankevoort1991Ligament strands spanning the joint, as published (stiffness, slack "
             "length); units converted from the model's metres to mm.",
             "Rigid five-link version (planner.model.isometric): per ligament (ACL, PCL, MCL) the 5 most nearly isometric "
             "fibres between its strands' insertion points and bundle centroids along the compliant knee's passive "
             "motion 0-90 deg, lengths at its 0 deg rest; of their combinations the one whose mechanism moves over "
             "-5-90 deg (5 deg to spare in extension) closest to that motion.",
             "Left out (not spanning the joint, or excluded): " + (", ".join(f"{n} ({why})" for n, why in imp.left_out) or "none")]
    if rigid:
        lines.append(rigid)
    if extra_source:
        lines.append(f"Contacts and landmarks: {extra_source}")
    return lines
