import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import anatomy

DATA = Path(__file__).parent / "data"


def lateral_by_hand(knee):
    """The lateral view by hand from the landmarks: (deep end, unit line, unit normal to the floor, L, H)."""
    lm = knee.landmarks
    deep, shallow, floor = (lm[k][:2] for k in ("blumensaat_deep_femur", "blumensaat_shallow_femur", "notch_floor_femur"))
    line = (shallow - deep) / np.linalg.norm(shallow - deep)
    n = np.array([-line[1], line[0]])
    if n @ (floor - deep) < 0:
        n = -n
    return deep, line, n, np.linalg.norm(shallow - deep), (floor - deep) @ n


def random_rotation(rng):
    """A random proper rotation (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def load_quiet(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return anatomy.load_knee(name)


@pytest.fixture(scope="session")
def feikes():
    return load_quiet("feikes2003")


@pytest.fixture(scope="session")
def sancisi():
    return load_quiet("sancisi2017")


def aclplan_command():
    exe = Path(sys.executable).with_name("aclplan")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("aclplan")
    return [found] if found else [sys.executable, "-m", "planner.cli"]


def run_cli(*args, cwd=None):
    return subprocess.run(aclplan_command() + list(args), capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def sphere_on_sphere_knee(knee, tibial_radius):
    """The plane contacts of ``knee`` as concave spheres whose centres sit tibial_radius above the plateau."""
    cons = []
    for c in knee.contacts:
        contact = c.sphere_centre_femur - c.radius * c.plane_normal_tibia
        cons.append(anatomy.SphereOnSphere(c.name, c.sphere_centre_femur, c.radius,
                                           contact + tibial_radius * c.plane_normal_tibia, tibial_radius))
    return anatomy.KneeGeometry(knee.name + "_spheres", "right", knee.reference_flexion, knee.ligaments,
                                tuple(cons))


def _fmt(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def knee_toml(knee, side="right", reference_flexion_deg=None, scale=1e3):
    """A knee/1 document (text) of a knee, in mm; a left knee gets z -> -z (its own frame)."""
    m = (lambda v: v * [1.0, 1.0, -1.0]) if side == "left" else (lambda v: v)
    ref = knee.reference_flexion * 180 / 3.141592653589793 if reference_flexion_deg is None else reference_flexion_deg
    lines = ['schema = "knee/1"', f'name = "{knee.name}"', f'side = "{side}"', f"reference_flexion_deg = {ref!r}"]
    for lig in knee.ligaments:
        lines += ["[[ligament]]", f'name = "{lig.name}"', f"femur = {_fmt(m(lig.femur) * scale)}",
                  f"tibia = {_fmt(m(lig.tibia) * scale)}", f"length = {lig.length * scale!r}"]
    for c in knee.contacts:
        lines += ["[[contact]]", f'name = "{c.name}"', f'kind = "{c.kind}"',
                  f"sphere_centre_femur = {_fmt(m(c.sphere_centre_femur) * scale)}", f"radius = {c.radius * scale!r}"]
        if c.kind == "sphere_on_plane":
            lines += [f"plane_point_tibia = {_fmt(m(c.plane_point_tibia) * scale)}",
                      f"plane_normal_tibia = {_fmt(m(c.plane_normal_tibia))}"]
        else:
            lines += [f"tibial_centre_tibia = {_fmt(m(c.tibial_centre_tibia) * scale)}",
                      f"tibial_radius = {c.tibial_radius * scale!r}"]
    return "\n".join(lines) + "\n"


#: trial contacts for the imported Lenhart knee until the bundled knee carries its own fits (mm, frames F and T)
LENHART_TRIAL_CONTACTS = {"contact": [
    {"name": "medial", "kind": "sphere_on_sphere", "sphere_centre_femur": [5.86, 4.33, -22.41], "radius": 27.26,
     "tibial_centre_tibia": [-4.8, 28.5, -31.5], "tibial_radius": 54.1},
    {"name": "lateral", "kind": "sphere_on_plane", "sphere_centre_femur": [5.14, 4.77, 24.35], "radius": 27.02,
     "plane_point_tibia": [0.6, -20.52, 20.08], "plane_normal_tibia": [-0.0650, 0.9700, 0.2350]}]}


@pytest.fixture(scope="session")
def lenhart_imported():
    """The knee of the vendored lenhart2015.osim as the importer makes it (55 strands, 3 wrap objects)."""
    from anatomy.io import parse_knee
    from anatomy.knee_import import document
    from anatomy.osim import read_osim

    imp = read_osim(Path(__file__).parents[1] / "anatomy" / "sources" / "lenhart2015" / "lenhart2015.osim", exclude=("ITB1",))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_knee(document(imp, LENHART_TRIAL_CONTACTS, "lenhart2015"), "lenhart2015 (imported)")
