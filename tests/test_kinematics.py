import math

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.optimize import fsolve

from planner.model.kinematics import (CLOSURE_TOL, KinematicsError, KneeMotion, angles_from_rotation, closure,
                                rotation, rotation_and_derivatives)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@given(st.floats(-3, 3), st.floats(-1.5, 1.5), st.floats(-3, 3))
def test_rotation_convention_and_round_trip(theta, beta, gamma):
    r = rotation(theta, beta, gamma)
    np.testing.assert_allclose(r, rz(-theta) @ rx(beta) @ ry(gamma), atol=1e-14)
    t, b, g = angles_from_rotation(r)
    np.testing.assert_allclose(rotation(t, b, g), r, atol=1e-12)


def test_flexion_positive_moves_tibia_posteriorly():
    # a point below the knee (distal, -Y) swings posteriorly (-X) when the knee flexes
    x = rotation(math.radians(30), 0, 0) @ np.array([0, -0.3, 0])
    assert x[0] < 0


def test_rotation_derivatives_by_finite_differences():
    q = np.array([0.4, -0.2, 0.3])
    _, d = rotation_and_derivatives(*q)
    h = 1e-7
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (rotation(*(q + e)) - rotation(*(q - e))) / (2 * h)
        np.testing.assert_allclose(d[j], fd, atol=1e-8)


@pytest.mark.parametrize("name", ["feikes2003", "sancisi2017"])
def test_closure_jacobian_by_finite_differences(name, request):
    knee = request.getfixturevalue(name.replace("2003", "").replace("2017", ""))
    theta, x = 0.7, np.array([0.05, 0.1, 0.004, -0.01, 0.002])
    _, jac = closure(knee, theta, x)
    y = np.concatenate([[theta], x])
    h = 1e-7
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fd = (closure(knee, y[0] + e[0], (y + e)[1:], False)[0] - closure(knee, y[0] - e[0], (y - e)[1:], False)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, atol=1e-8)


def test_feikes_range_and_closure(feikes):
    motion = KneeMotion(feikes)
    lo, hi = motion.reachable_range
    assert lo < 0.0 and hi > math.radians(120)
    poses = motion.poses(np.radians(np.arange(0, 121, 1.0)))
    assert max(p.closure_residual for p in poses) < CLOSURE_TOL  # 1e-9 mm
    for p in poses:  # independent: recompute the residual from the returned pose
        res, _ = closure(feikes, p.flexion, p.coordinates, False)
        assert np.max(np.abs(res)) * 1e3 < 1e-9
    # reference pose assembles exactly at 0 deg (the data define lengths there)
    assert np.max(np.abs(poses[0].coordinates)) < 1e-12


def test_sancisi_reference_pose_and_limit(sancisi):
    motion = KneeMotion(sancisi)
    x0 = motion.branch.reference_x
    # data-file caveat: "about 3 deg of internal rotation and 0.9 mm off the listed one"
    assert math.degrees(x0[1]) == pytest.approx(3.0, abs=0.5)
    assert np.linalg.norm(x0[2:]) * 1e3 == pytest.approx(0.9, abs=0.1)
    lo, hi = motion.reachable_range
    assert motion.branch.upper_kind == "turning point"
    assert 108.0 < math.degrees(hi) < 110.0  # "reachable flexion ends near 109 deg"
    # at the turning point the closure Jacobian wrt x is singular
    p = motion.pose(hi)
    _, jac = closure(sancisi, hi, p.coordinates)
    s = np.linalg.svd(jac[:, 1:], compute_uv=False)
    s_ok = np.linalg.svd(closure(sancisi, 0.5, motion.pose(0.5).coordinates)[1][:, 1:], compute_uv=False)
    assert s[-1] / s[0] < 1e-4 * s_ok[-1] / s_ok[0]


def test_past_the_limit_is_an_error_naming_the_range(sancisi):
    motion = KneeMotion(sancisi)
    with pytest.raises(KinematicsError, match=r"outside the reachable range.*109\.\d\d deg \(turning point\)"):
        motion.poses(np.radians([30.0, 115.0]))
    with pytest.raises(KinematicsError, match="finite"):
        motion.poses([float("nan")])


def test_no_branch_jump_near_the_limit(sancisi):
    motion = KneeMotion(sancisi)
    hi = motion.reachable_range[1]
    dense = motion.poses(np.linspace(0.0, hi, 400))
    # the path is continuous: neighbouring poses differ little
    xs = np.array([p.coordinates for p in dense])
    steps = np.abs(np.diff(xs, axis=0)).max(axis=0)
    assert steps[:2].max() < math.radians(2.0) and steps[2:].max() < 1e-3
    # a single angle asked alone lands on the same pose as within the sweep
    single = motion.pose(dense[-3].flexion)
    np.testing.assert_allclose(single.coordinates, dense[-3].coordinates, atol=1e-12)
    # det(dH/dx) keeps the branch's sign below the limit
    for p in dense[:-1]:
        _, jac = closure(sancisi, p.flexion, p.coordinates)
        assert np.sign(np.linalg.det(jac[:, 1:])) == motion.branch.det_sign


def test_poses_agree_with_an_independent_solver(feikes):
    motion = KneeMotion(feikes)
    for deg in (15.0, 45.0, 95.0):
        th = math.radians(deg)
        p = motion.pose(th)
        guess = p.coordinates + np.array([0.01, -0.01, 5e-4, -5e-4, 5e-4])
        x = fsolve(lambda z: closure(feikes, th, z, False)[0] * 1e3, guess, xtol=1e-13)
        np.testing.assert_allclose(x, p.coordinates, atol=1e-9)


def test_non_assembling_geometry_is_reported(feikes):
    from dataclasses import replace

    acl = feikes.element("ACL")
    broken = feikes.replace_element(replace(acl, length=0.2))  # far longer than any reachable distance
    with pytest.raises(KinematicsError, match="does not assemble.*ACL"):
        KneeMotion(broken).branch


def test_the_traced_branch_is_ordered_and_closed_and_its_guess_is_exact_on_quadratics(feikes):
    """The branch's samples run in increasing flexion and each closes; the Newton guess between them is quadratic
    interpolation: exact on a quadratic of theta (three samples, any point, either end), linear with two samples."""
    from planner.model.kinematics import _interpolate

    b = KneeMotion(feikes).branch
    assert np.all(np.diff(b.theta) > 0) and len(b.theta) > 10
    for th, x in zip(b.theta[::7], b.x[::7]):
        assert np.max(np.abs(closure(feikes, th, x)[0])) < CLOSURE_TOL
    rng = np.random.default_rng(3)
    thetas = np.sort(rng.uniform(-1.0, 2.0, 9))
    coef = rng.normal(size=(3, 5))
    quad = lambda t: coef[0] + coef[1] * t + coef[2] * t * t  # noqa: E731
    xs = np.array([quad(t) for t in thetas])
    for th in np.concatenate([rng.uniform(thetas[0], thetas[-1], 20), thetas[[0, -1]], [thetas[-1] + 0.1]]):
        np.testing.assert_allclose(_interpolate(thetas, xs, th), quad(th), rtol=1e-10, atol=1e-10)
    line = lambda t: coef[0] + coef[1] * t  # noqa: E731
    two = thetas[[2, 5]]
    np.testing.assert_allclose(_interpolate(two, np.array([line(t) for t in two]), 0.3), line(0.3), rtol=1e-12, atol=1e-12)
