"""``aclplan knee build``: a patient's knee/1 file from 3D Slicer landmarks (or a label,x,y,z CSV).

Reads the markups, builds the knee (:mod:`anatomy.patient`), writes it to text, reads that text
back with the knee/1 loader, checks that it assembles over 0-90 deg, and only then writes the file.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np

from anatomy import AclplanError, load_knee
from anatomy.io import parse_knee, resolve_knee
from anatomy.markups import read_csv, read_markups
from anatomy.patient import build_knee
from anatomy.writer import knee_toml

from .report import check_out_file, write_file

#: the built knee must assemble over at least this range [deg]
CHECK_DEG = (0.0, 90.0)


class AssemblyError(AclplanError):
    """A built knee that does not move through the checked range; names the elements to check."""


def _blocking_elements(knee, theta) -> str:
    """The elements whose constraints become dependent at a turning point (the smallest singular
    vector of the closure Jacobian in the five free coordinates), largest share first."""
    from planner.model.closure import closure
    from planner.model.kinematics import KneeMotion

    x = KneeMotion(knee).pose(theta).coordinates
    _, jac = closure(knee, theta, x)
    u = np.linalg.svd(jac[:, 1:] * np.array([1.0, 1.0, 20.0, 20.0, 20.0]))[0][:, -1]
    order = np.argsort(-np.abs(u))
    return ", ".join(f"'{knee.elements[i].name}'" for i in order[:2] if abs(u[i]) > 0.3)


def check_assembly(knee) -> tuple[float, float]:
    """The reachable range [rad]; an AssemblyError if it does not cover CHECK_DEG."""
    from planner.model.kinematics import KinematicsError, KneeMotion

    try:
        motion = KneeMotion(knee)
        lo, hi = motion.reachable_range
    except KinematicsError as exc:
        raise AssemblyError(f"the built knee does not assemble: {exc}; check that each surface point lies on its own "
                            "condyle or plateau and that no two labels are swapped") from None
    want = [math.radians(d) for d in CHECK_DEG]
    if lo > want[0] + 1e-9 or hi < want[1] - 1e-9:
        at = hi if hi < want[1] else lo
        who = _blocking_elements(knee, at)
        raise AssemblyError(f"the built knee moves only over {math.degrees(lo):.1f}-{math.degrees(hi):.1f} deg, not "
                            f"{CHECK_DEG[0]:g}-{CHECK_DEG[1]:g} deg: it locks at {math.degrees(at):.1f} deg"
                            + (f" where {who} become dependent" if who else "")
                            + "; check those landmarks (a point on the wrong condyle, swapped femur/tibia labels)")
    return lo, hi


def _read(args):
    path = Path(args.markups)
    if path.suffix.lower() == ".csv":
        return read_csv(path, args.csv_system, args.csv_units)
    return read_markups(path)


def cmd_knee_build(args) -> int:
    out = check_out_file(args.out)
    template = load_knee(resolve_knee(args.template)) if args.template else None
    built = build_knee(_read(args), template, args.side, args.plateau, args.name or Path(args.markups).name.split(".")[0])
    text = knee_toml(built.knee, built.provenance)
    knee = parse_knee(tomllib.loads(text), str(out))  # the file as the loader will read it
    lo, hi = check_assembly(knee)
    write_file(out, text)
    if args.json:
        print(json.dumps({"knee": knee.name, "side": built.side_detected, "scan_flexion_deg": math.degrees(built.scan_flexion),
                          "reachable_deg": [math.degrees(lo), math.degrees(hi)],
                          "fit_rms_mm": {k: v * 1e3 for k, v in built.fits.items()},
                          "from_template": list(built.from_template), "ignored_labels": list(built.unknown_labels),
                          "scan": {"coordinate_system": knee.scan["system"], "units": knee.scan["units"]},
                          "written": str(out)}, indent=2))
        return 0
    lines = [f"knee '{knee.name}': {built.side_detected} knee, scan flexion {math.degrees(built.scan_flexion):.2f} deg "
             f"(the reference flexion), reachable {math.degrees(lo):.1f}-{math.degrees(hi):.1f} deg",
             "fits (RMS): " + ", ".join(f"{k} {v * 1e3:.2f} mm" for k, v in built.fits.items())]
    if built.from_template:
        lines.append(f"from the template {template.name}: " + ", ".join(built.from_template))
    if built.unknown_labels:
        lines.append("ignored labels (not in the vocabulary): " + ", ".join(built.unknown_labels))
    lines.append(f"wrote {out}")
    print("\n".join(lines))
    return 0


def import_knee(model, extra: dict, name: str, joint=None, bundles=None, exclude=(), extra_source: str = ""):
    """(knee/1 text, knee, the import, the rigid version) of an OpenSim model's knee with the contacts (and
    optional landmarks, compliance, footprints) of ``extra``; the rigid links are ``extra``'s [[ligament]]
    tables, or derived by :func:`planner.model.isometric.isometric_links`."""
    from anatomy.knee_import import comments, document
    from anatomy.osim import read_osim
    from planner.model.isometric import isometric_links

    imp = read_osim(model, joint, bundles, tuple(exclude))
    given = extra.get("ligament")
    body = {k: v for k, v in extra.items() if k not in ("ligament", "comments")}
    knee = parse_knee(document(imp, body, name, given), name)
    rigid, note = None, "Rigid five-link version: the [[ligament]] tables of the contacts file."
    if given is None:
        rigid = isometric_links(knee)
        links = [{"name": lig.name, "femur": [round(float(v) * 1e3, 9) for v in lig.femur],
                  "tibia": [round(float(v) * 1e3, 9) for v in lig.tibia], "length": round(lig.length * 1e3, 9)}
                 for lig in rigid.ligaments]
        knee = parse_knee(document(imp, body, name, links), name)
        note = ("Rigid version chosen: " + "; ".join(f"{lig} {n} (length change {d * 1e3:.2f} mm)" for lig, n, d in
                                                    zip(("ACL", "PCL", "MCL"), rigid.names, rigid.length_change))
                + f"; reachable {math.degrees(rigid.reachable[0]):.1f} to {math.degrees(rigid.reachable[1]):.1f} deg, at most "
                f"{rigid.max_distance * 1e3:.2f} mm from the compliant passive motion.")
    text = knee_toml(knee, comments(imp, extra_source, note) + list(extra.get("comments", [])))
    return text, parse_knee(tomllib.loads(text), name), imp, rigid


def cmd_knee_import(args) -> int:
    """``aclplan knee import``: an OpenSim model's knee as a knee/1 file (see anatomy.osim, anatomy.knee_import)."""
    from anatomy.fields import read_toml
    from anatomy.knee_import import KneeImportError

    out = check_out_file(args.out)
    extra = read_toml(Path(args.contacts), "contacts file", KneeImportError)
    name = args.name or Path(args.model).name.split(".")[0]
    source = f"{Path(args.contacts).name}" + (f" ({extra['source']})" if "source" in extra else "")
    text, knee, imp, rigid = import_knee(args.model, extra, name, args.joint, args.bundles, args.exclude or (), source)
    lo, hi = check_assembly(knee)
    write_file(out, text)
    summary = {"knee": knee.name, "joint": imp.joint, "strands": len(imp.strands), "wraps": sorted(imp.wraps),
               "left_out": [n for n, _ in imp.left_out], "reachable_deg": [math.degrees(lo), math.degrees(hi)],
               "rigid_links": list(rigid.names) if rigid else "given",
               "rigid_vs_compliant_max_distance_mm": rigid.max_distance * 1e3 if rigid else None,
               "sha256": imp.source["sha256"], "written": str(out)}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"knee '{knee.name}' from {Path(args.model).name} (joint {imp.joint}): {len(imp.strands)} strands, wraps "
              f"{', '.join(sorted(imp.wraps)) or 'none'}; rigid five-link version reachable "
              f"{math.degrees(lo):.1f}-{math.degrees(hi):.1f} deg"
              + (f", {rigid.max_distance * 1e3:.1f} mm at most from the compliant passive motion" if rigid else "")
              + f"; left out: {', '.join(summary['left_out']) or 'none'}\nwrote {out}")
    return 0


def add_parser(sub) -> None:
    knee = sub.add_parser("knee", help="patient-specific knees")
    ksub = knee.add_subparsers(dest="knee_command", required=True, metavar="KNEE_COMMAND",
                               help="build: a knee/1 file from scan landmarks; import: from an OpenSim model")
    b = ksub.add_parser("build", help="a knee/1 file from 3D Slicer landmarks (.mrk.json) or a label,x,y,z CSV")
    b.add_argument("markups", help="Slicer markups file (.mrk.json) or CSV (label,x,y,z)")
    b.add_argument("--out", required=True, help="the knee/1 file to write")
    b.add_argument("--template", default=None, help="bundled knee or knee/1 file that fills missing elements")
    b.add_argument("--side", choices=["left", "right"], default=None, help="checked against the landmarks")
    b.add_argument("--plateau", choices=["plane", "sphere"], default="plane",
                   help="plateau surface points fit a plane (default) or a concave sphere")
    b.add_argument("--name", default=None, help="the knee's name (default: the markups file's)")
    b.add_argument("--csv-system", choices=["LPS", "RAS"], default="LPS", help="CSV coordinates (default LPS)")
    b.add_argument("--csv-units", choices=["mm", "um"], default="mm", help="CSV units (default mm)")
    b.add_argument("--json", action="store_true", help="print one JSON document instead of the summary")
    b.set_defaults(func=cmd_knee_build)
    m = ksub.add_parser("import", help="a knee/1 file from an OpenSim model (.osim): its knee joint's ligament strands and wraps")
    m.add_argument("model", help="OpenSim model file (.osim, XML)")
    m.add_argument("--contacts", required=True, help="TOML with the two [[contact]] tables (knee/1 fields, mm), optional "
                                                     "[landmarks], [compliance], [footprint.*]")
    m.add_argument("--out", required=True, help="the knee/1 file to write")
    m.add_argument("--joint", default=None, help="the knee's CustomJoint (default: the one the cruciates span)")
    m.add_argument("--bundles", default=None, help="regular expression with groups 'bundle' (and 'ligament') naming each "
                                                   "strand's bundle (default: the name without its trailing digits)")
    m.add_argument("--exclude", action="append", metavar="NAME",
                   help="leave out the strands of this name, bundle or ligament (repeatable)")
    m.add_argument("--name", default=None, help="the knee's name (default: the model file's)")
    m.add_argument("--json", action="store_true", help="print one JSON document instead of the summary")
    m.set_defaults(func=cmd_knee_import)
