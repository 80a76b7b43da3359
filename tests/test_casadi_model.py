import math

import casadi as ca
import numpy as np
import pytest

from planner.graft import functions as cm
from planner.graft.exact import native_insertions, solve_graft
from planner.graft.native import NativeBatch
from planner.model.kinematics import KneeMotion
from planner.model.mechanism import DrawerLoad, tibia_equilibrium
from planner.model.simulate import simulate

GRID = np.radians(np.arange(0.0, 90.0 + 1e-9, 10.0))
FIX = math.radians(30.0)


def call(knee, motion, fns, t, f, geometry=None, load=DrawerLoad()):
    poses = motion.poses(GRID)
    return fns.kinetostatic(
        tibial_insertion_tibia=t, femoral_insertion_femur=f,
        geometry=cm.geometry_vector(knee) if geometry is None else geometry,
        flexion=GRID[None, :], fixation=FIX, load=cm.load_vector(load),
        pose_guess=np.array([p.coordinates for p in poses]).T, fixation_guess=motion.pose(FIX).coordinates)


@pytest.mark.parametrize("mode", ["native", "reconstructed"])
def test_function_agrees_with_numpy_davies(feikes, mode):
    motion = KneeMotion(feikes)
    fns = cm.functions_for(feikes, len(GRID), mode)
    rng = np.random.default_rng(2)
    t0, f0 = native_insertions(feikes)
    for _ in range(2):
        t, f = t0 + rng.normal(0, 2e-3, 3), f0 + rng.normal(0, 2e-3, 3)
        out = call(feikes, motion, fns, t, f)
        ref = solve_graft(feikes, t, f, GRID, mode=mode, intact=motion)
        np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), ref.graft_force, atol=1e-8)
        np.testing.assert_allclose(np.array(out["element_forces"]).T, ref.forces, atol=1e-8)
        np.testing.assert_allclose(np.array(out["graft_length"]).ravel(), ref.graft_length, atol=1e-13)
        np.testing.assert_allclose(np.array(out["pose"]).T, [p.coordinates for p in ref.poses], atol=1e-11)


@pytest.mark.parametrize("mode", ["native", "reconstructed"])
def test_a_load_away_from_the_tibial_origin_agrees_with_numpy_davies(feikes, mode):
    """The drawer force applied 30 mm distal, 5 mm anterior and 2 mm lateral of the tibial origin, tilted, with
    the flexion-locking moment about a tilted axis: the CasADi Function against the numpy Davies path."""
    motion = KneeMotion(feikes)
    fns = cm.functions_for(feikes, len(GRID), mode)
    load = DrawerLoad(force=80.0, point_tibia=(0.005, -0.030, 0.002), direction_tibia=(1.0, 0.1, 0.05),
                      moment_axis_femur=(0.05, 0.0, 1.0))
    t0, f0 = native_insertions(feikes)
    t, f = t0 + [1e-3, 0.0, -1e-3], f0 + [0.0, 1e-3, 1e-3]
    out = call(feikes, motion, fns, t, f, load=load)
    ref = solve_graft(feikes, t, f, GRID, mode=mode, load=load, intact=motion)
    base = solve_graft(feikes, t, f, GRID, mode=mode, intact=motion)
    assert np.max(np.abs(ref.graft_force * 110.0 / 80.0 - base.graft_force)) > 1.0  # the point and tilts matter
    np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), ref.graft_force, atol=1e-8)
    np.testing.assert_allclose(np.array(out["element_forces"]).T, ref.forces, atol=1e-8)
    np.testing.assert_allclose(np.array(out["Mz"]).ravel(), ref.moment, atol=1e-9)  # about the unit axis [N m]


@pytest.mark.parametrize("mode", ["native", "reconstructed"])
def test_native_insertions_give_the_intact_acl_force(feikes, mode):
    motion = KneeMotion(feikes)
    out = call(feikes, motion, cm.functions_for(feikes, len(GRID), mode), *native_insertions(feikes))
    intact = simulate(feikes, GRID, motion=motion).force("ACL")
    np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), intact, atol=1e-9)


def test_one_function_serves_every_knee(feikes, sancisi):
    """Same topology: the Function built for feikes2003 evaluates sancisi2017 from its geometry vector."""
    assert cm.topology(feikes) == cm.topology(sancisi)
    fns = cm.functions_for(feikes, len(GRID), "native")
    assert fns is cm.functions_for(sancisi, len(GRID), "native")
    motion = KneeMotion(sancisi)
    out = call(sancisi, motion, fns, *native_insertions(sancisi))
    np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), simulate(sancisi, GRID, motion=motion).force("ACL"),
                               atol=1e-8)


@pytest.mark.parametrize("mode", ["native", "reconstructed"])
def test_derivatives_against_finite_differences(feikes, mode):
    motion = KneeMotion(feikes)
    fns = cm.functions_for(feikes, len(GRID), mode)
    t0, f0 = native_insertions(feikes)
    t, f = t0 + np.array([1e-3, 0.0, -1e-3]), f0 + np.array([0.0, 1e-3, 0.0])
    geom = cm.geometry_vector(feikes)
    poses = motion.poses(GRID)
    guess = np.array([p.coordinates for p in poses]).T
    ts, fs, gs = ca.MX.sym("t", 3), ca.MX.sym("f", 3), ca.MX.sym("g", len(geom))
    expr = fns.kinetostatic(ts, fs, gs, GRID[None, :], FIX, cm.load_vector(DrawerLoad()), guess,
                            motion.pose(FIX).coordinates)[0]
    jac = ca.Function("jacobian_fn", [ts, fs, gs], [ca.jacobian(expr, ca.vertcat(ts, fs, gs))])
    j = np.array(jac(t, f, geom))
    val = ca.Function("val", [ts, fs, gs], [expr])
    z0 = np.concatenate([t, f, geom])
    # insertions (6) and the PCL length (a geometry parameter: index 7 + 6 of the layout)
    layout = cm.geometry_layout(feikes)
    pcl_len = 6 + sum(size for _, _, size in layout[:layout.index(("PCL", "length", 1))])
    for k in list(range(6)) + [pcl_len]:
        h = 1e-7
        zp, zm = z0.copy(), z0.copy()
        zp[k] += h
        zm[k] -= h
        fd = (np.array(val(zp[:3], zp[3:6], zp[6:])) - np.array(val(zm[:3], zm[3:6], zm[6:]))).ravel() / (2 * h)
        scale = max(1.0, np.max(np.abs(fd)))
        np.testing.assert_allclose(j[:, k], fd, atol=2e-6 * scale)


def test_statics_function_and_closed_form(feikes):
    motion = KneeMotion(feikes)
    poses = motion.poses(GRID)
    fns = cm.functions_for(feikes, len(GRID), "native")
    t, f = native_insertions(feikes)
    t, f = t + 1e-3, f - 1e-3
    out = fns.statics(tibial_insertion_tibia=t, femoral_insertion_femur=f, geometry=cm.geometry_vector(feikes),
                      flexion=GRID[None, :], pose=np.array([p.coordinates for p in poses]).T,
                      load=cm.load_vector(DrawerLoad()))
    closed = NativeBatch(feikes, poses).casadi_function()(t, f)
    np.testing.assert_allclose(np.array(out["graft_force"]), np.array(closed[0]), atol=1e-9)
    np.testing.assert_allclose(np.array(out["graft_length"]), np.array(closed[1]), atol=1e-15)
    # with the native insertions, the element forces are the tibia's direct equilibrium
    t, f = native_insertions(feikes)
    out = fns.statics(t, f, cm.geometry_vector(feikes), GRID[None, :], np.array([p.coordinates for p in poses]).T,
                      cm.load_vector(DrawerLoad()))
    for i, p in enumerate(poses):
        np.testing.assert_allclose(np.array(out[0])[:, i], tibia_equilibrium(feikes, p)[0], atol=1e-9)


def test_pose_function_matches_kinematics(sancisi):
    motion = KneeMotion(sancisi)
    fns = cm.functions_for(sancisi, len(GRID), "native")
    p = motion.pose(math.radians(50))
    x = np.array(fns.pose(pose_guess=p.coordinates + 1e-3, flexion=p.flexion, geometry=cm.geometry_vector(sancisi))["pose"]).ravel()
    np.testing.assert_allclose(x, p.coordinates, atol=1e-12)


def test_sphere_on_sphere_topology(feikes):
    from conftest import sphere_on_sphere_knee

    knee = sphere_on_sphere_knee(feikes, 0.1)
    motion = KneeMotion(knee)
    fns = cm.functions_for(knee, len(GRID), "reconstructed")
    assert cm.topology(knee)[-1] == "sphere_on_sphere"
    t0, f0 = native_insertions(knee)
    t, f = t0 + 1e-3, f0 - 1e-3
    out = call(knee, motion, fns, t, f)
    ref = solve_graft(knee, t, f, GRID, mode="reconstructed", intact=motion)
    np.testing.assert_allclose(np.array(out["element_forces"]).T, ref.forces, atol=1e-8)
