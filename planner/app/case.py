"""Planning case files (``schema = "aclplan-case/1"``), millimetres and degrees.

See the README (section "Case files") and ``planner/app/cases/demo.toml``.  Points and
planes are given in the knee file's own frame; for a left knee they are mirrored here into
the computation frame, like the knee itself.  Region (u, v) coordinates are the same in
both frames: for a mirrored knee the plane's v axis is mirrored too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from anatomy import AclplanError, KneeGeometry, bundled_knees, load_knee
from anatomy.fields import Fields, read_toml
from anatomy.io import check_load_point, resolve_knee

from ..model.mechanism import DrawerLoad
from ..graft.compliant_graft import DEFAULT_PRETENSION, DEFAULT_STIFFNESS
from ..planning.problem import MAX_ANGLES, Candidate, GraftSpec, ObjectiveSpec, PlanProblem
from ..planning.regions import Ellipse, Plane, Polygon, Region, RegionError
from .case_clinical import KEYS as CLINICAL_KEYS
from .case_clinical import clinical_fields, clipped, graft_diameter
from .parsing import UsageError, check_grid, parse_flexion

SCHEMA = "aclplan-case/1"
MM = 1e-3
#: a region whose centre lies farther than this from the native ACL insertion on its bone is not on the
#: knee [m]; one wider than REGION_SPAN is larger than the plateau (about 50 x 76 mm) or the notch
REGION_REACH, REGION_SPAN = 40e-3, 80e-3
#: a region dimension below this is taken for metres written where millimetres are asked [m]
REGION_TINY = 0.5e-3
TOP = {"schema", "name", "knee", "mode", "flexion_deg", "fixation_deg", "load_N", "load_point_mm", "seed",
       "reference", "objective", "placement_error", "tibial_region", "femoral_region", "screening", "candidate",
       "length_change_warn_mm", "tunnel_diameter_mm", "graft", "markups", "roof_clearance_mm",
       "tunnel_apertures"} | CLINICAL_KEYS
SHAPE_KEYS = {"shape", "centre_mm", "axis", "semi_axes_mm", "vertices_mm", "native_scale", "curve"}
REGION_KEYS = SHAPE_KEYS | {"plane", "origin_mm", "axis_u", "axis_v", "exclude_native", "exclude"}
MODES = ("native", "reconstructed", "compliant")
GRAFT_KEYS = {"stiffness_N_per_mm", "pretension_N", "pretension_bounds_N", "fixation_bounds_deg", "source", "diameter_mm"}


class CaseError(AclplanError):
    """A case file that cannot be used; the message names the file and field."""


def demo_case_path() -> Path:
    return Path(str(resources.files("planner.app") / "cases" / "demo.toml"))


def compliant_demo_path() -> Path:
    """The compliant mode's demo case: the demo's situation on the measured lenhart2015 over 0-90 deg."""
    return Path(str(resources.files("planner.app") / "cases" / "demo_compliant.toml"))


def points_case_path() -> Path:
    """The original method's case: insertion points in the demo's first, smaller adjacent areas, no
    clinical limits (kept to reproduce the method)."""
    return Path(str(resources.files("planner.app") / "cases" / "points.toml"))


@dataclass(frozen=True)
class Case:
    name: str
    path: str
    problem: PlanProblem
    knee_path: str = ""


def flexion_grid_deg(f: Fields) -> np.ndarray:
    value = f.table.get("flexion_deg", "0:90:5")
    try:
        if isinstance(value, str):
            return parse_flexion(value, "flexion_deg", MAX_ANGLES)
        if isinstance(value, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            arr = np.array(value, dtype=float)
            check_grid(arr, "flexion_deg", MAX_ANGLES)
            return arr
    except UsageError as exc:
        f.fail(f"field {exc}")
    f.fail("field 'flexion_deg' must be \"START:STOP:STEP\" or an increasing list of angles")


def footprint_plane(knee: KneeGeometry, which: str) -> Plane:
    """The plane of the native footprint: u along its long axis, v = normal x u in the file frame."""
    fp = knee.footprints.get(which)
    if fp is None:
        raise CaseError(f"knee '{knee.name}' has no native {which} footprint; give the region's plane (origin_mm, axis_u, axis_v)")
    e_v = np.cross(fp.normal, fp.axis_long) * (-1.0 if knee.mirrored else 1.0)
    return Plane(fp.centre, fp.axis_long, e_v)


def native_footprint_shape(knee: KneeGeometry, which: str, plane: Plane, scale: float = 1.0) -> Ellipse:
    fp = knee.footprints.get(which)
    if fp is None:
        raise CaseError(f"knee '{knee.name}' has no native {which} footprint")
    if abs(plane.offset(fp.centre)) > 1e-6 or abs(fp.normal @ plane.normal) < 1 - 1e-9:
        raise CaseError(f"the native {which} footprint does not lie in the {which} region's plane")
    axis = np.array([fp.axis_long @ plane.e_u, fp.axis_long @ plane.e_v])
    return Ellipse(plane.to_plane(fp.centre), axis, (fp.semi_axes[0] * scale, fp.semi_axes[1] * scale))


def _curve(f: Fields, knee, plane, curves) -> Polygon:
    """A closed curve of the case's markups file, projected onto the region's plane: any simple polygon
    (drawn by hand it is seldom convex); one whose outline crosses itself is refused, naming the edges."""
    from .plan_markups import from_scan

    name = f.string("curve", required=True)
    if curves is None:
        f.fail("shape = \"curve\" needs the case's top-level 'markups' field (the markups file with the curves)")
    if knee.scan is None:
        f.fail(f"shape = \"curve\": knee '{knee.name}' has no [scan] table (build it with aclplan knee build)")
    key = name.lower()
    if key not in curves:
        f.fail(f"no closed curve named '{name}' in the markups file (it has: {', '.join(sorted(curves)) or 'none'})")
    uv = plane.to_plane(knee.from_file_frame(from_scan(knee.scan, curves[key])))
    try:
        return Polygon(uv)
    except RegionError as exc:
        f.fail(f"curve '{name}': {exc}")


def _shape(f: Fields, knee, which, plane, curves=None):
    kind = f.string("shape", required=True, choices=("ellipse", "polygon", "native", "curve"))
    try:
        if kind == "curve":
            return _curve(f, knee, plane, curves)
        if kind == "ellipse":
            semi = f.vector("semi_axes_mm", 2, required=True)
            if np.any(semi <= 0):
                f.fail("field 'semi_axes_mm' must be two positive numbers")
            if np.any(semi * MM < REGION_TINY):
                f.fail(f"field 'semi_axes_mm' = {semi.tolist()}: below {REGION_TINY / MM:g} mm, the values look like metres "
                       "(the field is in millimetres)")
            return Ellipse(f.vector("centre_mm", 2, np.zeros(2)) * MM, f.vector("axis", 2, np.array([1.0, 0.0])),
                           tuple(semi * MM))
        if kind == "polygon":
            verts = f.table.get("vertices_mm")
            if not isinstance(verts, list) or len(verts) < 3:
                f.fail("field 'vertices_mm' must list at least 3 [u, v] points")
            pts = [Fields({"v": v}, f"{f.where}.vertices_mm", CaseError).vector("v", 2) for v in verts]
            return Polygon(np.array(pts) * MM)
        return native_footprint_shape(knee, which, plane, f.number("native_scale", 1.0, positive=True))
    except RegionError as exc:
        f.fail(str(exc))


def _plane(f: Fields, knee, which) -> Plane:
    kind = f.string("plane", "footprint", choices=("footprint", "custom"))
    if kind == "footprint":
        return footprint_plane(knee, which)
    o, u, v = (knee.from_file_frame(f.vector(k, 3, required=True) * s) for k, s in
               (("origin_mm", MM), ("axis_u", 1.0), ("axis_v", 1.0)))
    try:
        return Plane(o, u, v)
    except RegionError as exc:
        f.fail(str(exc))


def parse_region(f: Fields, knee: KneeGeometry, which: str, curves=None) -> Region:
    f.check_keys(REGION_KEYS)
    plane = _plane(f, knee, which)
    exclusions = [native_footprint_shape(knee, which, plane)] if f.boolean("exclude_native") else []
    for i, sub in enumerate(f.tables("exclude")):
        exclusions.append(_shape(Fields(sub, f"{f.where}.exclude[{i}]", CaseError, SHAPE_KEYS), knee, which, plane, curves))
    region = Region(f"{which} region", "tibia" if which == "tibial" else "femur", plane,
                    _shape(f, knee, which, plane, curves), tuple(exclusions))
    _plausible(f, knee, which, region)
    if len(region.grid(200)) == 0:
        f.fail("the region is empty (the exclusions cover the whole base shape)")
    return region


def _plausible(f: Fields, knee, which, region) -> None:
    """A region on the knee: near the native insertion of its bone, no larger than the bone, not tiny."""
    lo, hi = region.base.bounding_box()
    span = float(np.max(hi - lo))
    if span < 2 * REGION_TINY:
        f.fail(f"the region is {span * 1e3:.3g} mm across: the values look like metres (the fields are in millimetres)")
    if span > REGION_SPAN:
        f.fail(f"the region is {span * 1e3:.0f} mm across, larger than the bone (more than {REGION_SPAN * 1e3:g} mm): "
               "a wrong unit or a wrong size?")
    if "ACL" not in knee.element_names:
        return
    acl = knee.element("ACL")
    native = acl.tibia if which == "tibial" else acl.femur
    d = float(np.linalg.norm(region.plane.to_bone(0.5 * (lo + hi)) - native))
    if d > REGION_REACH:
        f.fail(f"the region's centre lies {d * 1e3:.0f} mm from the native ACL insertion on the "
               f"{'tibia' if which == 'tibial' else 'femur'} (more than {REGION_REACH * 1e3:g} mm): not on this knee "
               "(a wrong centre, unit or frame?)")


def _reference(top: Fields, grid):
    if "reference" not in top:
        return None, "intact ACL (same model and load)"
    f = top.table_of("reference", allowed={"flexion_deg", "force_N", "source"})
    xs, ys = f.numbers("flexion_deg", required=True, min_length=2), f.numbers("force_N", required=True, min_length=2)
    if len(xs) != len(ys) or not np.all(np.diff(xs) > 0):
        f.fail("'flexion_deg' (increasing) and 'force_N' must be lists of equal length")
    if grid[0] < xs[0] - 1e-9 or grid[-1] > xs[-1] + 1e-9:
        f.fail(f"the curve covers {xs[0]:g}-{xs[-1]:g} deg but the grid runs {grid[0]:g}-{grid[-1]:g} deg")
    return tuple(np.interp(grid, xs, ys)), f.string("source", "reference curve from the case file")


def _objective(top: Fields, n) -> ObjectiveSpec:
    f = top.table_of("objective", allowed={"kind", "weights", "isometry_weight", "tension_only", "att_weight"})
    weights = f.vector("weights", n)
    if weights is not None and (np.any(weights < 0) or not np.any(weights > 0)):
        f.fail("field 'weights' must be non-negative and not all zero")
    return ObjectiveSpec(f.string("kind", "least_squares", choices=("least_squares", "minimax")),
                         None if weights is None else tuple(weights), f.number("isometry_weight", 0.0, minimum=0.0,
                                                                               maximum=1e12),
                         f.boolean("tension_only"), f.number("att_weight", 0.0, minimum=0.0, maximum=1e12))


def _candidates(top: Fields, knee, region_t, region_f) -> tuple:
    out = []
    for i, c in enumerate(top.tables("candidate")):
        f = Fields(c, f"{top.where}: candidate[{i}]", CaseError, {"name", "tibial_mm", "femoral_mm"})
        pts = {lab: knee.from_file_frame(f.vector(f"{lab}_mm", 3, required=True) * MM) for lab in ("tibial", "femoral")}
        for label, region in (("tibial", region_t), ("femoral", region_f)):
            off = float(region.plane.offset(pts[label]))
            if abs(off) > 0.05 * MM:
                f.fail(f"{label} insertion is {off * 1e3:.2f} mm off the {label} region's plane")
            uv = region.plane.to_plane(pts[label])
            if not region.contains(uv, tol=1e-12) and region.distance(uv) > 1e-6:  # 1 um: the file's rounding
                f.fail(f"{label} insertion lies {region.distance(uv) * 1e3:.3f} mm outside the {label} region")
        out.append(Candidate(f.string("name", f"candidate {i + 1}"), pts["tibial"], pts["femoral"]))
    return tuple(out)


def _bounds(f: Fields, key, scale, minimum, maximum):
    if key not in f.table:
        return None
    b = f.numbers(key, required=True, min_length=2)
    if len(b) != 2:
        f.fail(f"field '{key}' must be [lower, upper]")
    if not b[0] <= b[1]:
        f.fail(f"field '{key}': the bounds [{b[0]:g}, {b[1]:g}] are empty (lower > upper)")
    if b[0] < minimum or b[1] > maximum:
        f.fail(f"field '{key}' must lie within [{minimum:g}, {maximum:g}]")
    return (b[0] * scale, b[1] * scale)


def _graft(top: Fields, fixation_deg) -> GraftSpec:
    """[graft]: the graft's mechanics for compliant mode (defaults: planner.graft.compliant_graft)."""
    f = top.table_of("graft", allowed=GRAFT_KEYS)
    spec = GraftSpec(f.number("stiffness_N_per_mm", DEFAULT_STIFFNESS * MM, positive=True, minimum=0.0, maximum=1e5,
                              scale=1.0 / MM),
                     f.number("pretension_N", DEFAULT_PRETENSION, minimum=0.0, maximum=2000.0),
                     _bounds(f, "pretension_bounds_N", 1.0, 0.0, 2000.0),
                     _bounds(f, "fixation_bounds_deg", math.pi / 180.0, -90.0, 180.0))
    if spec.pretension_bounds and not spec.pretension_bounds[0] <= spec.pretension <= spec.pretension_bounds[1]:
        f.fail(f"field 'pretension_N' = {spec.pretension:g} lies outside pretension_bounds_N")
    if spec.fixation_bounds and not spec.fixation_bounds[0] - 1e-12 <= math.radians(fixation_deg) <= spec.fixation_bounds[1] + 1e-12:
        f.fail(f"fixation_deg = {fixation_deg:g} lies outside fixation_bounds_deg")
    return spec


def _tunnels(top: Fields) -> dict:
    """tunnel_diameter_mm: one number (both bones) or [tibial, femoral]; default 9 mm, a single-bundle
    tunnel of about the native ACL's midsubstance width (9.9 mm, Siebold et al., KSSTA 2015, doi
    10.1007/s00167-014-3058-6); tunnel_apertures (default true): the whole tunnel must fit the
    regions -- tunnels, not points."""
    v = top.table.get("tunnel_diameter_mm", 9.0)
    if isinstance(v, list):
        d = top.vector("tunnel_diameter_mm", 2)
    else:
        d = np.array([top.number("tunnel_diameter_mm", 9.0)] * 2)
    if np.any(d < 3.0) or np.any(d > 15.0):
        top.fail(f"field 'tunnel_diameter_mm' must lie in [3, 15] mm (got {', '.join(f'{x:g}' for x in d)})")
    return {"tunnel_diameter": d[0] * MM, "femoral_tunnel_diameter": d[1] * MM,
            "tunnel_apertures": top.boolean("tunnel_apertures", True)}


def _curves(top: Fields, path: Path):
    """The closed curves of the case's markups file (name -> LPS points), or None without one."""
    if "markups" not in top:
        return None
    from anatomy.markups import read_markups

    return read_markups(path.parent / top.string("markups")).curves()


def _knee(top: Fields, path: Path, mode: str) -> tuple[KneeGeometry, Path]:
    ref = top.string("knee", "lenhart2015" if mode == "compliant" else "feikes2003")
    resolved = resolve_knee(ref, path.parent)
    if ref not in bundled_knees() and not resolved.is_file():
        top.fail(f"field 'knee': {resolved}: no such knee file (nor a bundled knee: {', '.join(bundled_knees())})")
    return load_knee(resolved), resolved


def _placement(top: Fields, mode):
    f = top.table_of("placement_error", allowed={"radius_mm", "samples", "robust", "robust_samples", "robust_tunnel_inside"})
    samples = f.integer("samples", 24, 1, 400)
    return {"placement_radius": f.number("radius_mm", 2.0, positive=True, scale=MM), "placement_samples": samples,
            "robust": f.boolean("robust", False), "robust_tunnel_inside": f.boolean("robust_tunnel_inside", False),
            "robust_samples": f.integer("robust_samples", samples if mode == "native" else 3, 1, 400)}


#: multistart starts by default: every piece pair in the fast modes, the best few in compliant mode (an
#: IPOPT search there solves the compliant knee at every iterate)
DEFAULT_STARTS = {"native": 64, "reconstructed": 64, "compliant": 6}


def load_case(path: str | Path | None = None, mode: str | None = None) -> Case:
    """Read and validate a case file (default: the bundled demo case) into a :class:`PlanProblem`."""
    path = demo_case_path() if path is None else Path(path)
    top = Fields(read_toml(path, "case file", CaseError), str(path), CaseError, TOP)
    if top.table.get("schema") != SCHEMA:
        top.fail(f"field 'schema' must be \"{SCHEMA}\" (got {top.table.get('schema')!r})")
    mode = mode or top.string("mode", "native", choices=MODES)
    knee, knee_path = _knee(top, path, mode)
    grid = flexion_grid_deg(top)
    reference, ref_label = _reference(top, grid)
    for key in ("tibial_region", "femoral_region"):
        if key not in top:
            top.fail(f"missing table [{key}]")
    curves = _curves(top, path)
    clinical = clinical_fields(top)
    region_t, region_f = (clipped(parse_region(top.table_of(f"{w}_region"), knee, w, curves), knee, w, clinical["back_wall"],
                                  clinical["clinical_constraints"]) for w in ("tibial", "femoral"))
    scr = top.table_of("screening", allowed={"points_per_region", "max_starts"})
    fixation = math.radians(top.number("fixation_deg", 30.0, minimum=-90.0, maximum=180.0))
    load_point = top.vector("load_point_mm", 3, np.zeros(3)) * MM
    check_load_point(load_point, f"{path}: field 'load_point_mm'", CaseError)
    load = DrawerLoad(force=top.number("load_N", 110.0), point_tibia=tuple(knee.from_file_frame(load_point)))
    problem = PlanProblem(
        knee=knee, tibial_region=region_t, femoral_region=region_f, mode=mode, flexion=tuple(np.radians(grid)),
        fixation=fixation, load=load,
        reference=reference, reference_label=ref_label, objective=_objective(top, len(grid)),
        seed=top.integer("seed", 0, 0, 2 ** 32 - 1), screening_points=scr.integer("points_per_region", 48, 1, 5000),
        max_starts=scr.integer("max_starts", DEFAULT_STARTS[mode], 1, 5000),
        candidates=_candidates(top, knee, region_t, region_f),
        length_change_limit=top.number("length_change_warn_mm", 1.0, positive=True, scale=MM),
        **_tunnels(top),
        graft=_graft(top, math.degrees(fixation)),
        roof_clearance=top.number("roof_clearance_mm", 0.0, minimum=-20.0, maximum=20.0, scale=MM),
        name=top.string("name", path.stem), **_placement(top, mode), **clinical, graft_diameter=graft_diameter(top))
    return Case(problem.name, str(path), problem, str(knee_path))


def with_mode(case: Case, mode: str) -> Case:
    """The case in another mode (the robust disc default follows the mode, as when read)."""
    return load_case(case.path, mode) if mode != case.problem.mode else case


__all__ = ["Case", "CaseError", "demo_case_path", "points_case_path", "footprint_plane", "load_case", "native_footprint_shape", "with_mode"]
