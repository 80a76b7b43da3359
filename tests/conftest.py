import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import anatomy

DATA = Path(__file__).parent / "data"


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
