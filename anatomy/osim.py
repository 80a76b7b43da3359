"""OpenSim models in (``.osim``, XML; no OpenSim needed): the knee joint, its bodies and the frames welded
to them, every ``Blankevoort1991Ligament`` spanning the joint and the wrap objects of their paths.

What is read, for the joint (``--joint``, default the CustomJoint whose two bodies carry the most
ligament strands, i.e. the cruciates' joint):

* the joint's SpatialTransform must be the project's ZXY rotation + translation: rotation1 about z with
  coefficient -1 (flexion), rotation2 about x, rotation3 about y, translations along x, y, z, each a
  LinearFunction of one coordinate (x_parent = t + Rz(-flex) Rx(add) Ry(rot) x_child) -- anything else
  is an error naming the axis;
* the parent (femur) and child (tibia) frames, through PhysicalOffsetFrames of the joint and the bodies
  welded to them (WeldJoints), so that every point is expressed in the joint's femur and tibia frames;
* each ligament: ``linear_stiffness`` [N per unit strain], ``slack_length``, ``transition_strain``
  (OpenSim's default 0.06 where absent; the project's law has eps_t = 2 eps_l = 0.06, any other is an
  error), its two path points (one on each side of the joint; a path through a third body, or with
  more than two points, is an error naming the ligament) and its wrap objects (``WrapEllipsoid``,
  ``WrapCylinder`` with quadrant "all", fixed in either body; another type is an error);
* the model's length unit (meters) converted to the knee/1 file's millimetres at this edge.

Strands keep their names; a strand's bundle is its name without the trailing digits, its ligament the
bundle's leading capitals (ACLam, ACLpl -> ACL), or both from a ``--bundles`` regular expression with
groups ``bundle`` and ``ligament``.  Ligaments that do not span the joint (patellar, hip) are listed as
left out; ``exclude`` names more to leave out (strands, bundles or ligaments).
"""

from __future__ import annotations

import hashlib
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import AclplanError

UNITS = {"meters": 1.0, "m": 1.0, "millimeters": 1e-3, "mm": 1e-3}
DEFAULT_TRANSITION_STRAIN = 0.06
WRAPS = ("WrapEllipsoid", "WrapCylinder")
ROTATIONS = (("rotation1", (0, 0, 1), -1.0), ("rotation2", (1, 0, 0), 1.0), ("rotation3", (0, 1, 0), 1.0))
TRANSLATIONS = (("translation1", (1, 0, 0)), ("translation2", (0, 1, 0)), ("translation3", (0, 0, 1)))


class OsimError(AclplanError):
    """An OpenSim model the importer cannot represent; the message names the component."""


@dataclass(frozen=True)
class Wrap:
    name: str
    kind: str  # "ellipsoid" | "cylinder"
    side: str  # "femur" | "tibia": the joint frame it is fixed in
    centre: np.ndarray  # joint frame [m]
    axes: np.ndarray  # (3, 3) rows: the wrap object's x, y, z axes in the joint frame
    dimensions: tuple  # ellipsoid semi-axes, or (radius, length) [m]
    method: str = "hybrid"


@dataclass(frozen=True)
class Strand:
    name: str
    bundle: str
    ligament: str
    femur: np.ndarray  # joint femur frame [m]
    tibia: np.ndarray  # joint tibia frame [m]
    stiffness: float  # [N per unit strain]
    slack_length: float  # [m]
    wraps: tuple  # names


@dataclass(frozen=True)
class Imported:
    joint: str
    femur_body: str
    tibia_body: str
    strands: tuple
    wraps: dict
    left_out: tuple  # (name, why)
    source: dict = field(default_factory=dict)  # file, sha256, joint
    coordinates: tuple = ()  # the joint's coordinate names in its transform's order


def _vec(text, what) -> np.ndarray:
    try:
        v = np.array([float(x) for x in (text or "").split()])
    except ValueError:
        raise OsimError(f"{what}: not a list of numbers ({text!r})") from None
    return v


def _rot_xyz(angles) -> np.ndarray:
    """OpenSim's body-fixed X-Y-Z rotation (xyz_body_rotation / orientation): R = Rx(a) Ry(b) Rz(c)."""
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rx @ ry @ rz


class _Frames:
    """Every frame of the model as (body, R, t): x_body = t + R x_frame (bodies, offset frames, welds)."""

    def __init__(self, model):
        self.frames = {"/ground": ("ground", np.eye(3), np.zeros(3))}
        for body in model.findall("BodySet/objects/Body"):
            self.frames[f"/bodyset/{body.get('name')}"] = (body.get("name"), np.eye(3), np.zeros(3))
        self.welds = {}
        for joint in model.findall("JointSet/objects/*"):
            offsets = {}
            for fr in joint.findall("frames/PhysicalOffsetFrame"):
                parent = fr.findtext("socket_parent", "").strip()
                r = _rot_xyz(_vec(fr.findtext("orientation", "0 0 0"), f"frame {fr.get('name')}"))
                t = _vec(fr.findtext("translation", "0 0 0"), f"frame {fr.get('name')}")
                offsets[fr.get("name")] = (parent, r, t)
            self._joint_frames(joint, offsets)

    def _joint_frames(self, joint, offsets):
        name = joint.get("name")
        for key in ("socket_parent_frame", "socket_child_frame"):
            ref = joint.findtext(key, "").strip()
            if ref in offsets:
                parent, r, t = offsets[ref]
                body = self.frames.get(parent if parent.startswith("/") else f"/bodyset/{parent}")
                if body is None:
                    raise OsimError(f"joint '{name}': frame '{ref}' hangs on '{parent}', which is not a body")
                self.frames[f"/jointset/{name}/{ref}"] = (body[0], r, t)
        if joint.tag == "WeldJoint":
            self.welds[name] = tuple(self.resolve(joint.findtext(k, "").strip(), joint) for k in ("socket_parent_frame",
                                                                                                 "socket_child_frame"))

    def resolve(self, ref, joint=None):
        if ref in self.frames:
            return self.frames[ref]
        if joint is not None and f"/jointset/{joint.get('name')}/{ref}" in self.frames:
            return self.frames[f"/jointset/{joint.get('name')}/{ref}"]
        raise OsimError(f"frame '{ref}'" + (f" of joint '{joint.get('name')}'" if joint is not None else "") + " is not in the model")


def _check_transform(joint) -> tuple:
    """The joint's coordinates (flex, add, rot, tx, ty, tz) if its transform is the project's ZXY + translation."""
    name = joint.get("name")
    st = joint.find("SpatialTransform")
    if st is None:
        raise OsimError(f"joint '{name}' ({joint.tag}): not a CustomJoint with a SpatialTransform")
    coords = []
    for axis_name, axis, coef in [(a, x, c) for a, x, c in ROTATIONS] + [(a, x, 1.0) for a, x in TRANSLATIONS]:
        ta = st.find(f"TransformAxis[@name='{axis_name}']")
        what = f"joint '{name}' {axis_name}"
        if ta is None:
            raise OsimError(f"{what}: missing")
        if not np.allclose(_vec(ta.findtext("axis"), what), axis, atol=1e-12):
            raise OsimError(f"{what}: axis {ta.findtext('axis').strip()} is not {' '.join(map(str, axis))} (the project's "
                            "joint is Rz(-flexion) Rx(adduction) Ry(rotation), then translations along x, y, z)")
        fn = ta.find("LinearFunction")
        c = _vec(fn.findtext("coefficients") if fn is not None else "", what) if fn is not None else None
        if c is None or len(c) != 2 or not math.isclose(c[0], coef) or c[1] != 0.0:
            raise OsimError(f"{what}: its function must be LinearFunction with coefficients {coef:g} 0")
        cn = (ta.findtext("coordinates") or "").split()
        if len(cn) != 1:
            raise OsimError(f"{what}: must depend on exactly one coordinate")
        coords.append(cn[0])
    return tuple(coords)


def _side_of(body, weld_map, femur, tibia):
    b = weld_map.get(body, body)
    return "femur" if b == femur else "tibia" if b == tibia else None


def _weld_map(frames, femur, tibia):
    """body -> the joint body it is welded to (directly or through other welds), with x_joint = t + R x_body."""
    out = {femur: (femur, np.eye(3), np.zeros(3)), tibia: (tibia, np.eye(3), np.zeros(3))}
    changed = True
    while changed:
        changed = False
        for a, b in frames.welds.values():  # (parent frame, child frame): both frames coincide
            (ba, ra, ta), (bb, rb, tb) = a, b
            for known, other, rk, tk, ro, to in ((ba, bb, ra, ta, rb, tb), (bb, ba, rb, tb, ra, ta)):
                if known in out and other not in out:
                    jb, rj, tj = out[known]
                    # x_known = tk + rk x_f, x_other = to + ro x_f  =>  x_other -> x_f -> x_known -> x_joint
                    r = rj @ rk @ ro.T
                    out[other] = (jb, r, tj + rj @ (tk - rk @ ro.T @ to))
                    changed = True
    return out


def _wraps(model, frames, welds, femur, tibia, unit) -> dict:
    out = {}
    for body in model.findall("BodySet/objects/Body"):
        for w in body.findall("WrapObjectSet/objects/*"):
            out[w.get("name")] = (body.get("name"), w)
    return out


def _wrap(name, body, w, welds, femur, tibia, unit) -> Wrap:
    if w.tag not in WRAPS:
        raise OsimError(f"wrap object '{name}' is a {w.tag}: only WrapEllipsoid and WrapCylinder are supported")
    if body not in welds:
        raise OsimError(f"wrap object '{name}' is fixed in '{body}', neither the knee's femur nor its tibia")
    quadrant = (w.findtext("quadrant") or "all").strip()
    if quadrant not in ("all", ""):
        raise OsimError(f"wrap object '{name}': quadrant '{quadrant}' is not supported (only 'all')")
    jb, r, t = welds[body]
    rot = _rot_xyz(_vec(w.findtext("xyz_body_rotation", "0 0 0"), f"wrap object '{name}'"))
    centre = t + r @ (_vec(w.findtext("translation", "0 0 0"), f"wrap object '{name}'") * unit)
    axes = (r @ rot).T
    if w.tag == "WrapEllipsoid":
        dims = tuple(_vec(w.findtext("dimensions"), f"wrap object '{name}' dimensions") * unit)
        if len(dims) != 3 or min(dims) <= 0:
            raise OsimError(f"wrap object '{name}': dimensions must be three positive semi-axes")
        kind = "ellipsoid"
    else:
        rad, length = (float(w.findtext(k) or "nan") * unit for k in ("radius", "length"))
        if not (rad > 0 and length > 0):
            raise OsimError(f"wrap object '{name}': radius and length must be positive")
        dims, kind = (rad, length), "cylinder"
    return Wrap(name, kind, "femur" if jb == femur else "tibia", centre, axes, dims)


def _bundle_rule(rule):
    if rule:
        try:
            rx = re.compile(rule)
        except re.error as exc:
            raise OsimError(f"--bundles {rule!r}: not a regular expression ({exc})") from None
        if "bundle" not in rx.groupindex:
            raise OsimError(f"--bundles {rule!r}: needs a group named 'bundle' (and optionally 'ligament')")

        def named(n):
            m = rx.match(n)
            if m is None:
                raise OsimError(f"--bundles {rule!r} does not match ligament '{n}'")
            b = m.group("bundle")
            return b, m.group("ligament") if "ligament" in rx.groupindex and m.group("ligament") else b
        return named

    def default(n):
        b = n.rstrip("0123456789") or n
        caps = re.match(r"[A-Z]{2,}", b)
        return b, caps.group(0) if caps else b
    return default


def _excluded(name, named, exclude) -> set:
    """The names of ``exclude`` that leave the strand ``name`` out: its own, its bundle's or its ligament's (by the
    bundle rule; a strand the rule does not match is named by itself only)."""
    try:
        bundle, ligament = named(name)
    except OsimError:
        bundle = ligament = name
    return {name, bundle, ligament} & set(exclude)


def _strand(lig, frames, welds, femur, tibia, unit, named, wrap_objects, used) -> Strand | tuple:
    name = lig.get("name")
    ts = lig.findtext("transition_strain")
    if ts is not None and not math.isclose(float(ts), DEFAULT_TRANSITION_STRAIN, rel_tol=1e-12):
        raise OsimError(f"ligament '{name}': transition_strain {float(ts):g} is not supported (the project's law has 0.06)")
    pts = lig.findall("GeometryPath/PathPointSet/objects/*")
    sides = []
    for p in pts:
        if p.tag != "PathPoint":
            raise OsimError(f"ligament '{name}': path point '{p.get('name')}' is a {p.tag} (only fixed PathPoints)")
        body, r, t = frames.resolve(p.findtext("socket_parent_frame", "").strip())
        sides.append((body, r, t, _vec(p.findtext("location"), f"ligament '{name}' point") * unit))
    on = [_side_of(b, {k: v[0] for k, v in welds.items()}, femur, tibia) for b, *_ in sides]
    if set(on) <= {None, "femur"} or set(on) <= {None, "tibia"}:
        return (name, "does not span the knee joint")
    if None in on:
        third = next(b for (b, *_), s in zip(sides, on) if s is None)
        raise OsimError(f"ligament '{name}' passes through a third body ('{third}'): not a two-point strand of the knee "
                        "(leave it out with --exclude)")
    if len(sides) != 2 or on.count("femur") != 1:
        raise OsimError(f"ligament '{name}': {len(sides)} path points; only two-point strands (femur to tibia) are supported")
    xs = {}
    for (body, r, t, loc), side in zip(sides, on):
        jb, rj, tj = welds[body]
        xs[side] = tj + rj @ (t * unit + r @ loc)
    wraps = tuple(pw.findtext("wrap_object", "").strip() for pw in lig.findall("GeometryPath/PathWrapSet/objects/PathWrap"))
    for w in wraps:
        if w not in wrap_objects:
            raise OsimError(f"ligament '{name}': wrap object '{w}' is not in the model")
        used.add(w)
    k = float(lig.findtext("linear_stiffness") or "nan")
    l0 = float(lig.findtext("slack_length") or "nan") * unit
    if not (k > 0 and l0 > 0):
        raise OsimError(f"ligament '{name}': linear_stiffness and slack_length must be positive")
    bundle, ligament = named(name)
    return Strand(name, bundle, ligament, xs["femur"], xs["tibia"], k, l0, wraps)


def _choose_joint(model, frames, joint_name):
    joints = [j for j in model.findall("JointSet/objects/CustomJoint")]
    if joint_name:
        found = [j for j in joints if j.get("name") == joint_name]
        if not found:
            raise OsimError(f"--joint {joint_name}: no CustomJoint of that name (the model has: "
                            f"{', '.join(j.get('name') for j in joints)})")
        return found[0]
    counts = []
    ligs = model.findall("ForceSet/objects/Blankevoort1991Ligament")
    for j in joints:
        pb = frames.resolve(j.findtext("socket_parent_frame", "").strip(), j)[0]
        cb = frames.resolve(j.findtext("socket_child_frame", "").strip(), j)[0]
        n = 0
        for lig in ligs:
            bodies = {frames.resolve(p.findtext("socket_parent_frame", "").strip())[0]
                      for p in lig.findall("GeometryPath/PathPointSet/objects/*")}
            n += int(pb in bodies and cb in bodies and re.match(r"[AP]CL", lig.get("name") or "") is not None)
        counts.append(n)
    if not counts or max(counts) == 0:
        raise OsimError("no CustomJoint has cruciate ligaments (ACL*/PCL* Blankevoort1991Ligament) across it; give --joint")
    return joints[int(np.argmax(counts))]


def read_osim(path, joint: str | None = None, bundles: str | None = None, exclude=()) -> Imported:
    """The knee of an OpenSim model (SI, the joint's femur and tibia frames)."""
    path = Path(path)
    try:
        data = path.read_bytes()
        root = ET.fromstring(data)
    except OSError as exc:
        raise OsimError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except ET.ParseError as exc:
        raise OsimError(f"{path}: not an OpenSim model (malformed XML: {exc})") from None
    model = root.find("Model")
    if root.tag != "OpenSimDocument" or model is None:
        raise OsimError(f"{path}: not an OpenSim model (no OpenSimDocument/Model)")
    unit = UNITS.get((model.findtext("length_units") or "meters").strip())
    if unit is None:
        raise OsimError(f"{path}: length_units '{model.findtext('length_units')}' is not supported")
    frames = _Frames(model)
    j = _choose_joint(model, frames, joint)
    coords = _check_transform(j)
    femur = frames.resolve(j.findtext("socket_parent_frame", "").strip(), j)
    tibia = frames.resolve(j.findtext("socket_child_frame", "").strip(), j)
    if not (np.allclose(femur[1], np.eye(3)) and np.allclose(femur[2], 0) and np.allclose(tibia[1], np.eye(3))
            and np.allclose(tibia[2], 0)):
        raise OsimError(f"joint '{j.get('name')}': offset joint frames are not supported yet (the parent and child frames "
                        "must be the bodies' own)")
    welds = _weld_map(frames, femur[0], tibia[0])
    welds = {b: (jb, r, t * unit) for b, (jb, r, t) in welds.items()}
    named, objects, used = _bundle_rule(bundles), _wraps(model, frames, welds, femur[0], tibia[0], unit), set()
    ligs = model.findall("ForceSet/objects/Blankevoort1991Ligament")
    hits = [_excluded(lig.get("name") or "", named, exclude) for lig in ligs]
    if set(exclude) - set().union(*hits):
        raise OsimError(f"--exclude {sorted(set(exclude) - set().union(*hits))[0]!r}: no Blankevoort1991Ligament, bundle "
                        f"or ligament of that name in {path.name}")
    strands, left = [], []
    for lig, hit in zip(ligs, hits):
        if hit:
            left.append((lig.get("name"), "excluded (--exclude)"))
            continue
        s = _strand(lig, frames, welds, femur[0], tibia[0], unit, named, objects, used)
        (left if isinstance(s, tuple) else strands).append(s)
    if not strands:
        raise OsimError(f"{path}: no Blankevoort1991Ligament spans joint '{j.get('name')}'")
    wraps = {w: _wrap(w, *objects[w], welds, femur[0], tibia[0], unit) for w in sorted(used)}
    return Imported(j.get("name"), femur[0], tibia[0], tuple(strands), wraps, tuple(left),
                    {"file": path.name, "sha256": hashlib.sha256(data).hexdigest(), "joint": j.get("name")}, coords)
