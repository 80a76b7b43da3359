"""Planning case files (``schema = "aclplan-case/1"``), millimetres and degrees.

See the README (section "Case files") and ``planner/cases/demo.toml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from anatomy import AclplanError, KneeGeometry, load_knee
from anatomy.fields import read_toml

from ..model.mechanism import DrawerLoad
from ..plan.multistart import ObjectiveSpec, PlanProblem
from ..plan.regions import Ellipse, Plane, Polygon, Region, RegionError

SCHEMA = "aclplan-case/1"
MM = 1e-3
TOP = {"schema", "name", "knee", "mode", "flexion_deg", "fixation_deg", "load_N", "load_point_mm", "seed",
       "reference", "objective", "placement_error", "tibial_region", "femoral_region", "screening", "candidate"}
REGION_KEYS = {"plane", "origin_mm", "axis_u", "axis_v", "shape", "centre_mm", "axis", "semi_axes_mm",
               "vertices_mm", "exclude_native", "exclude"}
SHAPE_KEYS = {"shape", "centre_mm", "axis", "semi_axes_mm", "vertices_mm", "native_scale"}


class CaseError(AclplanError):
    """A case file that cannot be used; the message names the file and field."""


def demo_case_path() -> Path:
    return Path(str(resources.files("planner.app") / "cases" / "demo.toml"))


@dataclass(frozen=True)
class Candidate:
    name: str
    tibial: np.ndarray  # tibia frame [m]
    femoral: np.ndarray  # femur frame [m]
    tibial_uv: np.ndarray
    femoral_uv: np.ndarray


@dataclass(frozen=True)
class Case:
    name: str
    path: str
    problem: PlanProblem
    candidates: tuple = ()


def _num(table, key, where, default=None, positive=False, required=False):
    if key not in table:
        if required:
            raise CaseError(f"{where}: missing field '{key}'")
        return default
    v = table[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise CaseError(f"{where}: field '{key}' must be a finite number")
    if positive and v <= 0:
        raise CaseError(f"{where}: field '{key}' must be positive")
    return float(v)


def _vec(table, key, where, n, default=None, required=False):
    if key not in table:
        if required:
            raise CaseError(f"{where}: missing field '{key}'")
        return default
    v = table[key]
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise CaseError(f"{where}: field '{key}' must be a list of {n} finite numbers")
    return np.array(v, dtype=float)


def _keys(table, allowed, where):
    if not isinstance(table, dict):
        raise CaseError(f"{where}: must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise CaseError(f"{where}: unknown field '{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")


def flexion_grid_deg(value, where) -> np.ndarray:
    if isinstance(value, str):
        from .cli import UsageError, parse_flexion

        try:
            return parse_flexion(value)
        except UsageError as exc:
            raise CaseError(f"{where}: field 'flexion_deg': {str(exc).split(': ', 1)[-1]}") from None
    if isinstance(value, list) and value and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        arr = np.array(value, dtype=float)
        if np.all(np.isfinite(arr)) and np.all(np.diff(arr) > 0):
            return arr
    raise CaseError(f"{where}: field 'flexion_deg' must be \"START:STOP:STEP\" or an increasing list of angles")


def footprint_plane(knee: KneeGeometry, which: str) -> Plane:
    fp = knee.footprints.get(which)
    if fp is None:
        raise CaseError(f"knee '{knee.name}' has no native {which} footprint; give the region's plane (origin_mm, axis_u, axis_v)")
    return Plane(fp.centre, fp.axis_long, np.cross(fp.normal, fp.axis_long))


def native_footprint_shape(knee: KneeGeometry, which: str, plane: Plane, scale: float = 1.0) -> Ellipse:
    fp = knee.footprints.get(which)
    if fp is None:
        raise CaseError(f"knee '{knee.name}' has no native {which} footprint to exclude")
    if abs(plane.offset(fp.centre)) > 1e-6 or abs(fp.normal @ plane.normal) < 1 - 1e-9:
        raise CaseError(f"the native {which} footprint does not lie in the {which} region's plane")
    centre = plane.to_plane(fp.centre)
    axis = np.array([fp.axis_long @ plane.e_u, fp.axis_long @ plane.e_v])
    return Ellipse(centre, axis, (fp.semi_axes[0] * scale, fp.semi_axes[1] * scale))


def _shape(table, where, knee=None, which=None, plane=None):
    kind = table.get("shape")
    try:
        if kind == "ellipse":
            semi = _vec(table, "semi_axes_mm", where, 2, required=True)
            if np.any(semi <= 0):
                raise CaseError(f"{where}: field 'semi_axes_mm' must be two positive numbers")
            return Ellipse(_vec(table, "centre_mm", where, 2, np.zeros(2)) * MM, _vec(table, "axis", where, 2, np.array([1.0, 0.0])),
                           tuple(semi * MM))
        if kind == "polygon":
            verts = table.get("vertices_mm")
            if not isinstance(verts, list) or len(verts) < 3:
                raise CaseError(f"{where}: field 'vertices_mm' must list at least 3 [u, v] points")
            pts = [_vec({"v": v}, "v", f"{where}: vertices_mm", 2) for v in verts]
            return Polygon(np.array(pts) * MM)
        if kind == "native":
            scale = _num(table, "native_scale", where, 1.0, positive=True)
            return native_footprint_shape(knee, which, plane, scale)
    except RegionError as exc:
        raise CaseError(f"{where}: {exc}") from None
    raise CaseError(f"{where}: field 'shape' must be \"ellipse\", \"polygon\" or \"native\" (got {kind!r})")


def parse_region(table, where, knee: KneeGeometry, which: str) -> Region:
    _keys(table, REGION_KEYS, where)
    plane_kind = table.get("plane", "footprint")
    if plane_kind == "footprint":
        plane = footprint_plane(knee, which)
    elif plane_kind == "custom":
        try:
            plane = Plane(_vec(table, "origin_mm", where, 3, required=True) * MM, _vec(table, "axis_u", where, 3, required=True),
                          _vec(table, "axis_v", where, 3, required=True))
        except RegionError as exc:
            raise CaseError(f"{where}: {exc}") from None
    else:
        raise CaseError(f"{where}: field 'plane' must be \"footprint\" or \"custom\" (got {plane_kind!r})")
    base = _shape(table, where, knee, which, plane)
    exclusions = []
    if table.get("exclude_native", False) is True:
        exclusions.append(native_footprint_shape(knee, which, plane))
    elif "exclude_native" in table and not isinstance(table["exclude_native"], bool):
        raise CaseError(f"{where}: field 'exclude_native' must be true or false")
    extra = table.get("exclude", [])
    if not isinstance(extra, list):
        raise CaseError(f"{where}: 'exclude' must be an array of tables ([[{which}_region.exclude]])")
    for i, sub in enumerate(extra):
        loc = f"{where}.exclude[{i}]"
        _keys(sub, SHAPE_KEYS, loc)
        exclusions.append(_shape(sub, loc, knee, which, plane))
    region = Region(f"{which} region", "tibia" if which == "tibial" else "femur", plane, base, tuple(exclusions))
    probe = region.grid(200)
    if len(probe) == 0:
        raise CaseError(f"{where}: the region is empty (the exclusions cover the whole base shape)")
    return region


def _default_robust_samples(mode: str, samples) -> int:
    """Native mode: the placement-error disc itself (the robust plan is then never worse on the
    reported figure); reconstructed mode: 3 points per bone, as each costs a rootfinder chain."""
    return samples if mode == "native" and isinstance(samples, int) else 3


def load_case(path: str | Path | None = None) -> Case:
    path = demo_case_path() if path is None else Path(path)
    data = read_toml(path, "case file", CaseError)
    where = str(path)
    _keys(data, TOP, where)
    if data.get("schema") != SCHEMA:
        raise CaseError(f"{where}: field 'schema' must be \"{SCHEMA}\" (got {data.get('schema')!r})")
    knee_ref = data.get("knee", "feikes2003")
    if not isinstance(knee_ref, str):
        raise CaseError(f"{where}: field 'knee' must be a bundled knee name or a file path")
    from anatomy import bundled_knees

    if knee_ref not in bundled_knees() and not Path(knee_ref).is_absolute():
        knee_ref = str(path.parent / knee_ref)
    knee = load_knee(knee_ref)  # KneeDataError is a user error too
    mode = data.get("mode", "native")
    if mode not in ("native", "reconstructed"):
        raise CaseError(f"{where}: field 'mode' must be \"native\" or \"reconstructed\" (got {mode!r})")
    grid = flexion_grid_deg(data.get("flexion_deg", "0:90:5"), where)
    fixation = _num(data, "fixation_deg", where, 30.0)
    load = DrawerLoad(force=_num(data, "load_N", where, 110.0),
                      point_tibia=tuple(_vec(data, "load_point_mm", where, 3, np.zeros(3)) * MM))
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CaseError(f"{where}: field 'seed' must be a non-negative integer")

    reference, ref_label = None, "intact ACL (same model and load)"
    if "reference" in data:
        ref = data["reference"]
        loc = f"{where}: reference"
        _keys(ref, {"flexion_deg", "force_N", "source"}, loc)
        xs = ref.get("flexion_deg")
        ys = ref.get("force_N")
        if (not isinstance(xs, list) or not isinstance(ys, list) or len(xs) != len(ys) or len(xs) < 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs + ys)):
            raise CaseError(f"{loc}: 'flexion_deg' and 'force_N' must be lists of equal length (at least 2)")
        xs, ys = np.array(xs, float), np.array(ys, float)
        if not np.all(np.diff(xs) > 0) or not np.all(np.isfinite(ys)):
            raise CaseError(f"{loc}: 'flexion_deg' must increase and 'force_N' be finite")
        if grid[0] < xs[0] - 1e-9 or grid[-1] > xs[-1] + 1e-9:
            raise CaseError(f"{loc}: the curve covers {xs[0]:g}-{xs[-1]:g} deg but the grid runs {grid[0]:g}-{grid[-1]:g} deg")
        reference = tuple(np.interp(grid, xs, ys))
        ref_label = str(ref.get("source", "reference curve from the case file"))

    obj = data.get("objective", {})
    loc = f"{where}: objective"
    _keys(obj, {"kind", "weights", "isometry_weight", "tension_only"}, loc)
    kind = obj.get("kind", "least_squares")
    if kind not in ("least_squares", "minimax"):
        raise CaseError(f"{loc}: field 'kind' must be \"least_squares\" or \"minimax\" (got {kind!r})")
    weights = None
    if "weights" in obj:
        weights = _vec(obj, "weights", loc, len(grid))
        if np.any(weights < 0) or not np.any(weights > 0):
            raise CaseError(f"{loc}: field 'weights' must be non-negative and not all zero")
        weights = tuple(weights)
    iso = _num(obj, "isometry_weight", loc, 0.0)
    if iso < 0:
        raise CaseError(f"{loc}: field 'isometry_weight' must be non-negative")
    tension = obj.get("tension_only", False)
    if not isinstance(tension, bool):
        raise CaseError(f"{loc}: field 'tension_only' must be true or false")

    pe = data.get("placement_error", {})
    loc = f"{where}: placement_error"
    _keys(pe, {"radius_mm", "samples", "robust", "robust_samples"}, loc)
    radius = _num(pe, "radius_mm", loc, 2.0, positive=True) * MM
    samples = pe.get("samples", 24)
    robust = pe.get("robust", True)
    robust_samples = pe.get("robust_samples", _default_robust_samples(mode, samples))
    for key, v in (("samples", samples), ("robust_samples", robust_samples)):
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 400:
            raise CaseError(f"{loc}: field '{key}' must be an integer from 1 to 400")
    if not isinstance(robust, bool):
        raise CaseError(f"{loc}: field 'robust' must be true or false")

    scr = data.get("screening", {})
    loc = f"{where}: screening"
    _keys(scr, {"points_per_region", "max_starts"}, loc)
    n_scr = scr.get("points_per_region", 48)
    max_starts = scr.get("max_starts", 64)
    for key, v in (("points_per_region", n_scr), ("max_starts", max_starts)):
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 5000:
            raise CaseError(f"{loc}: field '{key}' must be an integer from 1 to 5000")

    for key in ("tibial_region", "femoral_region"):
        if key not in data:
            raise CaseError(f"{where}: missing table [{key}]")
    region_t = parse_region(data["tibial_region"], f"{where}: tibial_region", knee, "tibial")
    region_f = parse_region(data["femoral_region"], f"{where}: femoral_region", knee, "femoral")

    candidates = []
    raw = data.get("candidate", [])
    if not isinstance(raw, list):
        raise CaseError(f"{where}: 'candidate' must be an array of tables ([[candidate]])")
    for i, c in enumerate(raw):
        loc = f"{where}: candidate[{i}]"
        _keys(c, {"name", "tibial_mm", "femoral_mm"}, loc)
        t = _vec(c, "tibial_mm", loc, 3, required=True) * MM
        f = _vec(c, "femoral_mm", loc, 3, required=True) * MM
        for label, x, region in (("tibial", t, region_t), ("femoral", f, region_f)):
            off = float(region.plane.offset(x))
            if abs(off) > 0.05 * MM:
                raise CaseError(f"{loc}: {label} insertion is {off * 1e3:.2f} mm off the {label} region's plane")
            uv = region.plane.to_plane(x)
            if not region.contains(uv, tol=1e-12):
                raise CaseError(f"{loc}: {label} insertion lies {region.distance(uv) * 1e3:.2f} mm outside the {label} region")
        candidates.append(Candidate(str(c.get("name", f"candidate {i + 1}")), t, f, region_t.plane.to_plane(t),
                                    region_f.plane.to_plane(f)))

    problem = PlanProblem(knee=knee, tibial_region=region_t, femoral_region=region_f, mode=mode,
                          flexion=tuple(np.radians(grid)), fixation=math.radians(fixation), load=load,
                          reference=reference, reference_label=ref_label,
                          objective=ObjectiveSpec(kind, weights, iso, tension),
                          placement_radius=radius, placement_samples=samples, robust=robust,
                          robust_samples=robust_samples, seed=seed, screening_points=n_scr, max_starts=max_starts)
    return Case(str(data.get("name", path.stem)), where, problem, tuple(candidates))


def with_mode(case: Case, mode: str) -> Case:
    prob = case.problem
    rs = prob.robust_samples if mode == prob.mode else _default_robust_samples(mode, prob.placement_samples)
    return replace(case, problem=replace(prob, mode=mode, robust_samples=rs))
