import math

import numpy as np
import pytest
import scipy.linalg

from anatomy import Ligament
from planner.model.convex import MinimumEnergyStatics
from planner.model.kinematics import KneeMotion
from planner.model.mechanism import knee_network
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


def test_two_bundles_minimum_energy_by_kkt(feikes):
    """Independent check: the equality-constrained minimum of sum f^2/k from the KKT linear system."""
    motion = KneeMotion(feikes)
    els = bundles(feikes)
    solver = MinimumEnergyStatics(feikes, els, STIFF, sign_constraints=False)
    assert solver.n_primary == 2
    pose = motion.pose(math.radians(20))
    r = solver.solve(pose)
    net = knee_network(feikes, pose, elements=els)
    a_n = net.network.unit_action_matrix()
    e = net.extraction
    cols = a_n.shape[1]
    row_fx = np.zeros(cols)
    row_fx[net.network.column("Fx")] = 1.0
    u, s, vt = np.linalg.svd(a_n)
    a_eq = np.vstack([vt[:solver.rank], row_fx])
    b_eq = np.zeros(len(a_eq))
    b_eq[-1] = 110.0
    w = np.diag(1.0 / np.array([STIFF[x.name] for x in els]))
    q = e.T @ w @ e
    # minimise psi^T Q psi s.t. A psi = b: Q is singular along secondary directions free of energy,
    # so solve in the null space of A: psi = psi0 + N z
    psi0 = np.linalg.lstsq(a_eq, b_eq, rcond=None)[0]
    n = scipy.linalg.null_space(a_eq)
    z = np.linalg.lstsq(n.T @ q @ n, -n.T @ q @ psi0, rcond=None)[0]
    f_kkt = e @ (psi0 + n @ z)
    np.testing.assert_allclose(r.forces, f_kkt, atol=1e-5)
    assert r.residual < 1e-7


def test_sign_constraints_and_infeasibility(feikes):
    motion = KneeMotion(feikes)
    solver = MinimumEnergyStatics(feikes, bundles(feikes), STIFF, sign_constraints=True)
    r0 = solver.solve(motion.pose(0.0))
    assert r0.feasible and np.all(r0.forces >= -1e-6)
    r60 = solver.solve(motion.pose(math.radians(60)))  # the rigid model needs the PCL to push here
    assert r60.status == "infeasible" and r60.forces is None and not r60.feasible
