"""Reading and validating knee data files (``schema = "knee/1"``).

Units are converted to SI at this boundary; everything returned is in metres and radians.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from .geometry import Footprint, KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere

SCHEMA = "knee/1"
LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: below this a distance counts as zero [m]
MIN_DISTANCE = 1e-6
#: a normal whose norm is off 1 by more than this is normalised with a warning
NORMAL_TOLERANCE = 1e-6


class KneeDataError(ValueError):
    """A knee data file that cannot be used; the message names the file and field."""


def bundled_knees() -> list[str]:
    """Names of the knee data sets shipped with the package."""
    folder = resources.files("anatomy") / "data"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def bundled_path(name: str) -> Path:
    return Path(str(resources.files("anatomy") / "data" / f"{name}.toml"))


def read_toml(path: Path, what: str = "file") -> dict:
    """Parse a TOML file, turning every failure into a one-line :class:`KneeDataError`."""
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise KneeDataError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise KneeDataError(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise KneeDataError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise KneeDataError(f"{path}: malformed TOML: {exc}") from None


def load_knee(name_or_path: str | Path = "feikes2003") -> KneeGeometry:
    """Load a bundled knee by name (``feikes2003``, ``sancisi2017``) or any knee/1 file."""
    text = str(name_or_path)
    if text in bundled_knees():
        path = bundled_path(text)
    else:
        path = Path(text)
        if not path.exists() and path.suffix == "":
            raise KneeDataError(
                f"{text}: not a bundled knee ({', '.join(bundled_knees())}) nor an existing file")
    data = read_toml(path, "knee file")
    return parse_knee(data, where=str(path))


def _vector(table: dict, key: str, where: str, scale: float, required: bool = True):
    if key not in table:
        if required:
            raise KneeDataError(f"{where}: missing field '{key}'")
        return None
    value = table[key]
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise KneeDataError(f"{where}: field '{key}' must be a list of 3 numbers")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise KneeDataError(f"{where}: field '{key}' has a non-finite value")
    return arr * scale


def _scalar(table: dict, key: str, where: str, scale: float = 1.0, required: bool = False):
    if key not in table:
        if required:
            raise KneeDataError(f"{where}: missing field '{key}'")
        return None
    value = table[key]
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise KneeDataError(f"{where}: field '{key}' must be a number")
    if not math.isfinite(value):
        raise KneeDataError(f"{where}: field '{key}' is not finite")
    return float(value) * scale


def _check_keys(table: dict, allowed: set, where: str):
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise KneeDataError(f"{where}: unknown field '{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")


def _positive(value: float, key: str, where: str):
    if value <= MIN_DISTANCE:
        raise KneeDataError(f"{where}: field '{key}' must be positive (got {value * 1e3:g} mm)")


def _mirror(v):
    return None if v is None else v * np.array([1.0, 1.0, -1.0])


TOP_KEYS = {"schema", "name", "side", "length_unit", "reference_flexion_deg", "ligament",
            "contact", "landmarks", "footprint", "source"}
FOOTPRINT_KEYS = {"centre", "axis_long", "normal", "semi_axes"}
FOOTPRINT_FRAMES = {"tibial": "tibia", "femoral": "femur"}
LIGAMENT_KEYS = {"name", "femur", "tibia", "length"}
PLANE_KEYS = {"name", "kind", "sphere_centre_femur", "plane_point_tibia", "plane_normal_tibia",
              "radius"}
SPHERE_KEYS = {"name", "kind", "sphere_centre_femur", "radius", "tibial_centre_tibia",
               "tibial_radius"}


def parse_knee(data: dict, where: str = "<knee>") -> KneeGeometry:
    """Validate a parsed knee/1 document and return it in SI units."""
    _check_keys(data, TOP_KEYS, where)
    schema = data.get("schema")
    if schema != SCHEMA:
        raise KneeDataError(f"{where}: field 'schema' must be \"{SCHEMA}\" (got {schema!r})")
    unit = data.get("length_unit", "mm")
    if unit not in LENGTH_UNITS:
        raise KneeDataError(f"{where}: field 'length_unit' must be one of {', '.join(LENGTH_UNITS)} (got {unit!r})")
    scale = LENGTH_UNITS[unit]
    side = data.get("side", "right")
    if side not in ("right", "left"):
        raise KneeDataError(f"{where}: field 'side' must be \"right\" or \"left\" (got {side!r})")
    mirror = side == "left"
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise KneeDataError(f"{where}: field 'name' must be a non-empty string")
    ref_deg = _scalar(data, "reference_flexion_deg", where)
    ref = math.radians(ref_deg or 0.0)

    def mvec(table, key, loc, required=True):
        v = _vector(table, key, loc, scale, required)
        return _mirror(v) if mirror else v

    names: set[str] = set()
    ligaments = []
    raw_ligs = data.get("ligament", [])
    raw_cons = data.get("contact", [])
    if not isinstance(raw_ligs, list) or not all(isinstance(t, dict) for t in raw_ligs):
        raise KneeDataError(f"{where}: 'ligament' must be an array of tables ([[ligament]])")
    if not isinstance(raw_cons, list) or not all(isinstance(t, dict) for t in raw_cons):
        raise KneeDataError(f"{where}: 'contact' must be an array of tables ([[contact]])")

    def element_name(table, loc):
        nm = table.get("name")
        if not isinstance(nm, str) or not nm:
            raise KneeDataError(f"{loc}: missing field 'name'")
        if nm in names:
            raise KneeDataError(f"{loc}: duplicate element name '{nm}'")
        names.add(nm)
        return nm

    for i, table in enumerate(raw_ligs):
        loc = f"{where}: ligament[{i}]"
        nm = element_name(table, loc)
        loc = f"{where}: ligament '{nm}'"
        _check_keys(table, LIGAMENT_KEYS, loc)
        f = mvec(table, "femur", loc)
        t = mvec(table, "tibia", loc)
        dist = float(np.linalg.norm(f - t))
        if dist <= MIN_DISTANCE:
            raise KneeDataError(f"{loc}: femur and tibia points coincide")
        length = _scalar(table, "length", loc, scale)
        if length is None:
            length = dist
        _positive(length, "length", loc)
        ligaments.append(Ligament(nm, f, t, length))

    contacts = []
    for i, table in enumerate(raw_cons):
        loc = f"{where}: contact[{i}]"
        nm = element_name(table, loc)
        loc = f"{where}: contact '{nm}'"
        kind = table.get("kind")
        if kind == "sphere_on_plane":
            _check_keys(table, PLANE_KEYS, loc)
            c = mvec(table, "sphere_centre_femur", loc)
            q = mvec(table, "plane_point_tibia", loc)
            n = _vector(table, "plane_normal_tibia", loc, 1.0)  # a direction: no unit
            n = _mirror(n) if mirror else n
            norm = float(np.linalg.norm(n))
            if norm <= 1e-12:
                raise KneeDataError(f"{loc}: field 'plane_normal_tibia' is the zero vector")
            if abs(norm - 1.0) > NORMAL_TOLERANCE:
                warnings.warn(f"{loc}: plane_normal_tibia has norm {norm:.9g}, not 1; normalised",
                              stacklevel=2)
            n = n / norm
            radius = _scalar(table, "radius", loc, scale)
            if radius is None:
                radius = float(n @ (c - q))
                if radius <= MIN_DISTANCE:
                    raise KneeDataError(
                        f"{loc}: sphere centre is not above the plane at the reference pose; give 'radius'")
            _positive(radius, "radius", loc)
            contacts.append(SphereOnPlane(nm, c, q, n, radius))
        elif kind == "sphere_on_sphere":
            _check_keys(table, SPHERE_KEYS, loc)
            c = mvec(table, "sphere_centre_femur", loc)
            s = mvec(table, "tibial_centre_tibia", loc)
            dist = float(np.linalg.norm(c - s))
            r = _scalar(table, "radius", loc, scale)
            rt = _scalar(table, "tibial_radius", loc, scale)
            if r is None and rt is None:
                raise KneeDataError(f"{loc}: give at least one of 'radius' and 'tibial_radius'")
            if r is None:
                r = rt - dist
            if rt is None:
                rt = r + dist
            _positive(r, "radius", loc)
            if rt - r <= MIN_DISTANCE:
                raise KneeDataError(f"{loc}: 'tibial_radius' must exceed 'radius' (concave tibial condyle)")
            contacts.append(SphereOnSphere(nm, c, r, s, rt))
        else:
            raise KneeDataError(
                f"{loc}: field 'kind' must be \"sphere_on_plane\" or \"sphere_on_sphere\" (got {kind!r})")

    n_constraints = len(ligaments) + len(contacts)
    if n_constraints != 5:
        raise KneeDataError(
            f"{where}: the knee mechanism needs exactly 5 constraints (ligaments + contacts), got {n_constraints}")

    landmarks = {}
    raw_marks = data.get("landmarks", {})
    if not isinstance(raw_marks, dict):
        raise KneeDataError(f"{where}: 'landmarks' must be a table")
    for key in raw_marks:
        if not (key.endswith("_femur") or key.endswith("_tibia")):
            raise KneeDataError(f"{where}: landmark '{key}' must name its frame (end in _femur or _tibia)")
        landmarks[key] = mvec(raw_marks, key, f"{where}: landmarks")
        landmarks[key].setflags(write=False)

    footprints = {}
    raw_fp = data.get("footprint", {})
    if not isinstance(raw_fp, dict):
        raise KneeDataError(f"{where}: 'footprint' must be a table of [footprint.tibial] / [footprint.femoral]")
    for key, table in raw_fp.items():
        loc = f"{where}: footprint.{key}"
        if key not in FOOTPRINT_FRAMES or not isinstance(table, dict):
            raise KneeDataError(f"{loc}: unknown footprint (allowed: tibial, femoral)")
        _check_keys(table, FOOTPRINT_KEYS, loc)
        centre = mvec(table, "centre", loc)
        axis = _vector(table, "axis_long", loc, 1.0)
        normal = _vector(table, "normal", loc, 1.0)
        if mirror:
            axis, normal = _mirror(axis), _mirror(normal)
        if np.linalg.norm(axis) < 1e-12 or np.linalg.norm(normal) < 1e-12:
            raise KneeDataError(f"{loc}: 'axis_long' and 'normal' must be non-zero")
        normal = normal / np.linalg.norm(normal)
        axis = axis - (axis @ normal) * normal
        if np.linalg.norm(axis) < 1e-9:
            raise KneeDataError(f"{loc}: 'axis_long' is parallel to 'normal'")
        semi = table.get("semi_axes")
        if (not isinstance(semi, list) or len(semi) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in semi)):
            raise KneeDataError(f"{loc}: field 'semi_axes' must be two positive numbers (long, short)")
        footprints[key] = Footprint(key, FOOTPRINT_FRAMES[key], centre, axis / np.linalg.norm(axis), normal,
                                    (float(semi[0]) * scale, float(semi[1]) * scale))
    source = data.get("source", "")
    if not isinstance(source, str):
        raise KneeDataError(f"{where}: field 'source' must be a string")
    return KneeGeometry(name, side, ref, tuple(ligaments), tuple(contacts), source, mirror, landmarks, footprints)
