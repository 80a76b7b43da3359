import math

import numpy as np
import pytest

from anatomy import Ligament
from planner.model.convex import MinimumEnergyStatics
from planner.model.kinematics import KneeMotion
from planner.model.simulate import simulate

STIFF = {"ACL": 1.0, "AM": 1.0, "PL": 1.0, "PCL": 1.0, "MCL": 1.0, "medial": 10.0, "lateral": 10.0}


def bundles(knee):
    acl = knee.element("ACL")
    am = Ligament("AM", acl.femur + [0.002, 0.001, 0.0], acl.tibia + [0.004, 0.0, -0.001], 0.04)
    pl = Ligament("PL", acl.femur - [0.002, 0.001, 0.0], acl.tibia - [0.004, 0.0, -0.001], 0.04)
    return (am, pl) + knee.elements[1:]


def test_determinate_case_equals_davies(feikes):
    motion = KneeMotion(feikes)
    thetas = np.radians([0.0, 45.0, 90.0])
    sim = simulate(feikes, thetas, motion=motion)
    solver = MinimumEnergyStatics(feikes, feikes.elements, STIFF, sign_constraints=False)
    assert solver.n_primary == 1
    for i, p in enumerate(motion.poses(thetas)):
        r = solver.solve(p)
        assert r.status == "optimal"
        np.testing.assert_allclose(r.forces, sim.forces[i], atol=1e-6)
        assert r.moment == pytest.approx(sim.moment[i], abs=1e-7)


def line_wrench(e, pose):
    """Unit wrench on the tibia of a positive force in e, from the geometry alone."""
    if isinstance(e, Ligament):
        t = pose.tibia2femur(e.tibia)
        u = (e.femur - t) / np.linalg.norm(e.femur - t)
        return np.concatenate([np.cross(t, u), u])
    n = pose.R @ e.plane_normal_tibia
    x = e.sphere_centre_femur - e.radius * n
    return np.concatenate([np.cross(x, -n), -n])


def test_two_bundles_minimum_energy_by_kkt(feikes):
    """Independent check: minimise sum f^2/k over the element forces subject to the tibia's six
    equilibrium equations written directly from the lines of the forces (no A_N, no extraction
    matrix): a KKT linear system in (f, Mz, multipliers)."""
    motion = KneeMotion(feikes)
    els = bundles(feikes)
    solver = MinimumEnergyStatics(feikes, els, STIFF, sign_constraints=False)
    assert solver.n_primary == 2
    for deg in (0.0, 20.0, 70.0):
        pose = motion.pose(math.radians(deg))
        r = solver.solve(pose)
        w = np.stack([line_wrench(e, pose) for e in els], axis=1)  # (6, n) unit wrenches on the tibia
        d = pose.R @ np.array([1.0, 0.0, 0.0])
        w_fx = np.concatenate([np.cross(pose.p, d), d])
        a = np.column_stack([w, [0, 0, 1, 0, 0, 0]])  # unknowns: n forces and Mz
        h = np.diag([1.0 / STIFF[e.name] for e in els] + [0.0])
        kkt = np.block([[2 * h, a.T], [a, np.zeros((6, 6))]])
        n = len(els)
        sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros(n + 1), -110.0 * w_fx]), rcond=None)[0]
        np.testing.assert_allclose(r.forces, sol[:n], atol=1e-5)
        assert r.moment == pytest.approx(sol[n], abs=1e-6)
        assert r.residual < 1e-7


def test_sign_constraints_and_infeasibility(feikes):
    motion = KneeMotion(feikes)
    solver = MinimumEnergyStatics(feikes, bundles(feikes), STIFF, sign_constraints=True)
    r0 = solver.solve(motion.pose(0.0))
    assert r0.feasible and np.all(r0.forces >= -1e-6)
    r60 = solver.solve(motion.pose(math.radians(60)))  # the rigid model needs the PCL to push here
    assert r60.status == "infeasible" and r60.forces is None and not r60.feasible
