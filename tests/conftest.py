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
