"""Reading and validating knee data files (``schema = "knee/1"``).

Units are converted to SI at this boundary; everything returned is in metres and radians.
A left knee (``side = "left"``) is mirrored in Z here, so that the model always runs in a
right-knee frame; :attr:`KneeGeometry.mirrored` records it and the outputs mirror back.
"""

from __future__ import annotations

import math
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import AclplanError
from .fields import Fields, read_toml
from .geometry import (REST_REFERENCES, Compliance, Fibre, Footprint, KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere,
                       Wrap, mirror)

SCHEMA = "knee/1"
LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: below this a distance counts as zero [m]
MIN_DISTANCE = 1e-6
#: a normal whose norm is off 1 by more than this is normalised with a warning
NORMAL_TOLERANCE = 1e-6
#: plausible ligament lengths [m]: outside this a unit is probably wrong
LIGAMENT_LENGTH_RANGE = (5e-3, 0.2)
#: a drawer load point farther than this from the tibia-frame origin is off the leg [m] (a tibia is
#: about 0.4 m long; the robotic drawer loads within 0.1 m of the joint)
LOAD_POINT_RANGE = 0.5


def check_load_point(point_m, what: str, error=AclplanError) -> None:
    """A drawer load point [m] within LOAD_POINT_RANGE of the tibia-frame origin, else a one-line error."""
    d = float(np.linalg.norm(point_m))
    if d > LOAD_POINT_RANGE:
        raise error(f"{what}: the load point lies {d * 1e3:.4g} mm from the tibia-frame origin (more than "
                    f"{LOAD_POINT_RANGE * 1e3:g} mm: off the leg; the value is in mm)")


class KneeDataError(AclplanError):
    """A knee data file that cannot be used; the message names the file and field."""


def bundled_knees() -> list[str]:
    """Names of the knee data sets shipped with the package."""
    folder = resources.files("anatomy") / "data"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def bundled_path(name: str) -> Path:
    return Path(str(resources.files("anatomy") / "data" / f"{name}.toml"))


def resolve_knee(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """The file of a bundled knee name, or a path (relative paths taken from ``relative_to``)."""
    text = str(name_or_path)
    if text in bundled_knees():
        return bundled_path(text)
    path = Path(text)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    return path


def load_knee(name_or_path: str | Path = "feikes2003") -> KneeGeometry:
    """Load a knee: a bundled name (``feikes2003``, ``sancisi2017``) or a knee/1 file path.

    Returns the geometry in SI units (metres, radians), mirrored to a right-knee frame if the
    file describes a left knee.  Raises :class:`KneeDataError` naming the file and field.
    """
    path = resolve_knee(name_or_path)
    if not path.exists() and path.suffix == "":
        raise KneeDataError(f"{name_or_path}: not a bundled knee ({', '.join(bundled_knees())}) nor an existing file")
    return parse_knee(read_toml(path, "knee file", KneeDataError), where=str(path))


TOP_KEYS = {"schema", "name", "side", "length_unit", "reference_flexion_deg", "ligament",
            "contact", "landmarks", "footprint", "source", "fibre", "compliance", "scan", "wrap"}
FIBRE_KEYS = {"name", "ligament", "femur", "tibia", "stiffness_N", "reference_strain", "slack_length", "source", "bundle",
              "wrap"}
WRAP_KEYS = {"name", "kind", "side", "centre", "axes", "semi_axes", "radius", "length", "source"}
FOOTPRINT_FRAMES = {"tibial": "tibia", "femoral": "femur"}


class _Reader:
    """The file-wide settings every element needs: unit scale, mirroring, used names."""

    def __init__(self, fields: Fields, scale: float, mirrored: bool):
        self.where, self.scale, self.mirrored = fields.where, scale, mirrored
        self.names: set[str] = set()

    def point(self, f: Fields, key, required=True):
        v = f.vector(key, required=required, scale=self.scale)
        return mirror(v) if self.mirrored and v is not None else v

    def direction(self, f: Fields, key):
        v = f.vector(key, required=True)
        if np.linalg.norm(v) <= 1e-12:
            f.fail(f"field '{key}' is the zero vector")
        return mirror(v) if self.mirrored else v

    def element_fields(self, table, group, i, allowed) -> tuple[str, Fields]:
        name = table.get("name")
        if not isinstance(name, str) or not name:
            raise KneeDataError(f"{self.where}: {group}[{i}]: missing field 'name'")
        if name in self.names:
            raise KneeDataError(f"{self.where}: {group}[{i}]: duplicate element name '{name}'")
        self.names.add(name)
        return name, Fields(table, f"{self.where}: {group} '{name}'", KneeDataError, allowed)


def _length(f: Fields, rd: _Reader, key, default):
    value = f.number(key, scale=rd.scale)
    value = default if value is None else value
    if value <= MIN_DISTANCE:
        f.fail(f"field '{key}' must be positive (got {value * 1e3:g} mm)")
    return value


def _ligament(rd: _Reader, table, i) -> Ligament:
    name, f = rd.element_fields(table, "ligament", i, {"name", "femur", "tibia", "length"})
    fem, tib = rd.point(f, "femur"), rd.point(f, "tibia")
    dist = float(np.linalg.norm(fem - tib))
    if dist <= MIN_DISTANCE:
        f.fail("femur and tibia points coincide")
    length = _length(f, rd, "length", dist)
    lo, hi = LIGAMENT_LENGTH_RANGE
    if not lo <= length <= hi:
        hint = " (lengths look like metres? set length_unit)" if length < lo else " (lengths look like micrometres or a wrong unit?)"
        f.fail(f"length {length * 1e3:.4g} mm is outside the plausible {lo * 1e3:g}-{hi * 1e3:g} mm{hint}")
    return Ligament(name, fem, tib, length)


def _sphere_on_plane(rd: _Reader, name, f: Fields) -> SphereOnPlane:
    c, q = rd.point(f, "sphere_centre_femur"), rd.point(f, "plane_point_tibia")
    n = rd.direction(f, "plane_normal_tibia")  # a direction: no unit
    norm = float(np.linalg.norm(n))
    if abs(norm - 1.0) > NORMAL_TOLERANCE:
        warnings.warn(f"{f.where}: plane_normal_tibia has norm {norm:.9g}, not 1; normalised", stacklevel=4)
    n = n / norm
    height = float(n @ (c - q))
    if "radius" not in f and height <= MIN_DISTANCE:
        f.fail("sphere centre is not above the plane at the reference pose; give 'radius'")
    return SphereOnPlane(name, c, q, n, _length(f, rd, "radius", height))


def _sphere_on_sphere(rd: _Reader, name, f: Fields) -> SphereOnSphere:
    c, s = rd.point(f, "sphere_centre_femur"), rd.point(f, "tibial_centre_tibia")
    dist = float(np.linalg.norm(c - s))
    r, rt = f.number("radius", scale=rd.scale), f.number("tibial_radius", scale=rd.scale)
    if r is None and rt is None:
        f.fail("give at least one of 'radius' and 'tibial_radius'")
    r = rt - dist if r is None else r
    rt = r + dist if rt is None else rt
    if r <= MIN_DISTANCE:
        f.fail(f"field 'radius' must be positive (got {r * 1e3:g} mm)")
    if rt - r <= MIN_DISTANCE:
        f.fail("'tibial_radius' must exceed 'radius' (concave tibial condyle)")
    return SphereOnSphere(name, c, r, s, rt)


CONTACT_PARSERS = {
    "sphere_on_plane": (_sphere_on_plane, {"name", "kind", "sphere_centre_femur", "plane_point_tibia",
                                           "plane_normal_tibia", "radius"}),
    "sphere_on_sphere": (_sphere_on_sphere, {"name", "kind", "sphere_centre_femur", "radius",
                                             "tibial_centre_tibia", "tibial_radius"}),
}


def _contact(rd: _Reader, table, i):
    kind = table.get("kind")
    if not isinstance(kind, str) or kind not in CONTACT_PARSERS:
        loc = f"{rd.where}: contact '{table.get('name', i)}'"
        raise KneeDataError(f"{loc}: field 'kind' must be one of {', '.join(map(repr, CONTACT_PARSERS))} (got {kind!r})")
    parse, allowed = CONTACT_PARSERS[kind]
    name, f = rd.element_fields(table, "contact", i, allowed)
    return parse(rd, name, f)


def _landmarks(rd: _Reader, top: Fields) -> dict:
    lm = top.table_of("landmarks")
    out = {}
    for key in lm.table:
        if not (key.endswith("_femur") or key.endswith("_tibia")):
            lm.fail(f"landmark '{key}' must name its frame (end in _femur or _tibia)")
        out[key] = rd.point(lm, key)
        out[key].setflags(write=False)
    return out


def _footprints(rd: _Reader, top: Fields) -> dict:
    raw = top.table_of("footprint")
    out = {}
    for key in raw.table:
        if key not in FOOTPRINT_FRAMES:
            raw.fail(f"unknown footprint '{key}' (allowed: tibial, femoral)")
        f = raw.table_of(key, allowed={"centre", "axis_long", "normal", "semi_axes"})
        centre = rd.point(f, "centre")
        axis, normal = rd.direction(f, "axis_long"), rd.direction(f, "normal")
        normal = normal / np.linalg.norm(normal)
        axis = axis - (axis @ normal) * normal
        if np.linalg.norm(axis) < 1e-9:
            f.fail("'axis_long' is parallel to 'normal'")
        semi = f.numbers("semi_axes", required=True, min_length=2)
        if len(semi) != 2 or np.any(semi <= 0):
            f.fail("field 'semi_axes' must be two positive numbers (long, short)")
        out[key] = Footprint(key, FOOTPRINT_FRAMES[key], centre, axis / np.linalg.norm(axis), normal,
                             (float(semi[0]) * rd.scale, float(semi[1]) * rd.scale))
    return out


def _fibre(rd: _Reader, table, i) -> Fibre:
    """An elastic fibre; L0 from ``slack_length``, else the listed distance / (1 + eps_r)."""
    name, f = rd.element_fields(table, "fibre", i, FIBRE_KEYS)
    fem, tib = rd.point(f, "femur"), rd.point(f, "tibia")
    dist = float(np.linalg.norm(fem - tib))
    if dist <= MIN_DISTANCE:
        f.fail("femur and tibia points coincide (a fibre of zero length)")
    k = f.number("stiffness_N", required=True)
    if k <= 0:
        f.fail(f"field 'stiffness_N' must be positive (got {k:g})")
    eps = f.number("reference_strain", 0.0)
    if abs(eps) >= 0.5:
        f.fail(f"field 'reference_strain' must lie in (-0.5, 0.5) (got {eps:g})")
    slack = _length(f, rd, "slack_length", dist / (1.0 + eps))
    lo, hi = LIGAMENT_LENGTH_RANGE
    if not lo <= dist <= hi:
        f.fail(f"length {dist * 1e3:.4g} mm is outside the plausible {lo * 1e3:g}-{hi * 1e3:g} mm (a wrong unit?)")
    if "slack_length" in f and "reference_strain" not in f:
        eps = dist / slack - 1.0
    return Fibre(name, f.string("ligament", name), fem, tib, k, eps, slack, f.string("source", ""), f.string("bundle", ""),
                 f.string("wrap", ""))


def _wrap(rd: _Reader, table, i) -> Wrap:
    """[[wrap]]: a wrap object of fibre paths, fixed in the femur or the tibia."""
    name, f = rd.element_fields(table, "wrap", i, WRAP_KEYS)
    kind = f.string("kind", required=True, choices=("ellipsoid", "cylinder"))
    side = f.string("side", required=True, choices=("femur", "tibia"))
    centre = rd.point(f, "centre")
    axes = f.table.get("axes")
    try:
        axes = np.array(axes, dtype=float)
    except (TypeError, ValueError):
        axes = None
    if axes is None or axes.shape != (3, 3) or not np.all(np.isfinite(axes)) or np.abs(axes @ axes.T - np.eye(3)).max() > 1e-3:
        f.fail("field 'axes' must be three orthonormal rows (the object's x, y, z axes in its bone's frame)")
    off = float(np.abs(axes @ axes.T - np.eye(3)).max())
    if off > 1e-9:  # rounded by hand: the nearest orthonormal rows (polar decomposition), said
        u, _, vt = np.linalg.svd(axes)
        axes = u @ vt
        warnings.warn(f"{f.where}: wrap '{name}' axes are {off:.2g} off orthonormal; orthonormalised", stacklevel=4)
    if rd.mirrored:
        axes = axes * np.array([1.0, 1.0, -1.0])
    if kind == "ellipsoid":
        semi = f.numbers("semi_axes", required=True, min_length=3)
        if len(semi) != 3 or np.any(semi <= 0):
            f.fail("field 'semi_axes' must be three positive numbers")
        dims = tuple(float(v) * rd.scale for v in semi)
    else:
        dims = (_length(f, rd, "radius", None), _length(f, rd, "length", None))
    return Wrap(name, kind, side, centre, axes, dims, f.string("source", ""))


def _compliance(rd: _Reader, top: Fields) -> Compliance:
    f = top.table_of("compliance", allowed={"joint_compression_N", "contact_stiffness_N_per_mm", "load_point_mm", "source",
                                              "rest_reference"})
    point = rd.point(f, "load_point_mm", required=False)
    if point is not None:
        check_load_point(point / rd.scale * 1e-3, f"{f.where}: field 'load_point_mm'", KneeDataError)
    return Compliance(f.number("joint_compression_N", 10.0, minimum=0.0, maximum=1e4),
                      f.number("contact_stiffness_N_per_mm", 0.0, minimum=0.0, maximum=1e9, scale=1e3),
                      tuple(float(v) for v in (np.zeros(3) if point is None else point / rd.scale * 1e-3)),
                      f.string("source", ""), f.string("rest_reference", "rigid", choices=REST_REFERENCES))


def _scan(top: Fields) -> dict | None:
    """[scan]: where the knee file's frame sits in the scan it was built from (``aclplan knee build``):
    x_scan = origin + axes^T x_file, in the scan's coordinate system and units."""
    if "scan" not in top:
        return None
    f = top.table_of("scan", allowed={"coordinate_system", "units", "origin", "axes", "source"})
    system = f.string("coordinate_system", "LPS", choices=("LPS", "RAS"))
    units = f.string("units", "mm", choices=("mm", "um"))
    origin = f.vector("origin", 3, required=True)
    try:
        axes = np.array(f.table.get("axes", []), dtype=float) if isinstance(f.table.get("axes"), list) else None
    except (TypeError, ValueError):
        axes = None
    if axes is None or axes.shape != (3, 3) or not np.all(np.isfinite(axes)) or axes.shape != (3, 3) or not np.allclose(axes @ axes.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(axes) < 0:
        f.fail("field 'axes' must be three orthonormal rows (the file frame's X, Y, Z in scan coordinates), right-handed")
    return {"system": system, "units": units, "origin": origin, "axes": axes}


def parse_knee(data: dict, where: str = "<knee>") -> KneeGeometry:
    """Validate a parsed knee/1 document and return it in SI units."""
    top = Fields(data, where, KneeDataError, TOP_KEYS)
    schema = data.get("schema")
    if schema != SCHEMA:
        top.fail(f"field 'schema' must be \"{SCHEMA}\" (got {schema!r})")
    unit = top.string("length_unit", "mm", choices=tuple(LENGTH_UNITS))
    side = top.string("side", "right", choices=("right", "left"))
    name = top.string("name", Path(where).stem)
    ref = math.radians(top.number("reference_flexion_deg", 0.0, minimum=-90.0, maximum=180.0))
    rd = _Reader(top, LENGTH_UNITS[unit], side == "left")
    ligaments = tuple(_ligament(rd, t, i) for i, t in enumerate(top.tables("ligament")))
    contacts = tuple(_contact(rd, t, i) for i, t in enumerate(top.tables("contact")))
    n_constraints = len(ligaments) + len(contacts)
    if n_constraints != 5:
        top.fail(f"the knee mechanism needs exactly 5 constraints (ligaments + contacts), got {n_constraints}")
    source = top.string("source", "") if data.get("source", "") != "" else ""
    fibres = tuple(_fibre(rd, t, i) for i, t in enumerate(top.tables("fibre")))
    wraps = {w.name: w for w in (_wrap(rd, t, i) for i, t in enumerate(top.tables("wrap")))}
    for fb in fibres:
        if fb.wrap and fb.wrap not in wraps:
            raise KneeDataError(f"{where}: fibre '{fb.name}': field 'wrap' names '{fb.wrap}', which is no [[wrap]] of the file")
    return KneeGeometry(name, side, ref, ligaments, contacts, source, rd.mirrored, _landmarks(rd, top),
                        _footprints(rd, top), fibres, _compliance(rd, top), _scan(top), wraps)
