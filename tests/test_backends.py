"""The one element model, two backends: the CasADi Functions against the numpy path on random
geometries (seeded), with theta_ref != 0, both contact kinds and left knees."""

import math

import casadi as ca
import numpy as np
import pytest

import anatomy
from conftest import knee_toml, sphere_on_sphere_knee
from planner.graft import functions as cm
from planner.graft.exact import native_insertions, solve_graft
from planner.model.kinematics import KneeMotion, closure
from planner.model.mechanism import DrawerLoad
from planner.model.simulate import simulate

GRID = np.radians([0.0, 20.0, 45.0, 70.0])
FIX = math.radians(30.0)


def random_knee(base, rng, theta_ref_deg, contacts, side, tmp_path):
    """Insertions and contact points jittered by ~2 mm; lengths and radii set so that the
    listed pose assembles at theta_ref (the tibia frame laid on the femur frame there)."""
    ligs = []
    for lig in base.ligaments:
        f, t = lig.femur + rng.normal(0, 2e-3, 3), lig.tibia + rng.normal(0, 2e-3, 3)
        ligs.append(anatomy.Ligament(lig.name, f, t, float(np.linalg.norm(f - t))))
    cons = []
    for c in base.contacts:
        centre = c.sphere_centre_femur + rng.normal(0, 1e-3, 3)
        n = c.plane_normal_tibia + rng.normal(0, 0.03, 3)
        n /= np.linalg.norm(n)
        q = c.plane_point_tibia + rng.normal(0, 1e-3, 3)
        cons.append(anatomy.SphereOnPlane(c.name, centre, q, n, float(n @ (centre - q))))
    knee = anatomy.KneeGeometry("random", "right", math.radians(theta_ref_deg), tuple(ligs), tuple(cons))
    if contacts == "spheres":
        knee = sphere_on_sphere_knee(knee, 0.09)
        knee = anatomy.KneeGeometry("random", "right", math.radians(theta_ref_deg), knee.ligaments, knee.contacts)
    path = tmp_path / f"random_{side}.toml"
    path.write_text(knee_toml(knee, side=side))
    loaded = anatomy.load_knee(path)
    assert loaded.mirrored == (side == "left")
    return loaded


CASES = [(seed, ref, contacts, side) for seed, (ref, contacts, side) in enumerate(
    [(10.0, "planes", "right"), (-7.5, "spheres", "right"), (15.0, "planes", "left"), (5.0, "spheres", "left")])]


@pytest.mark.parametrize("seed, theta_ref, contacts, side", CASES)
def test_casadi_functions_equal_the_numpy_path(feikes, tmp_path, seed, theta_ref, contacts, side):
    rng = np.random.default_rng(100 + seed)
    knee = random_knee(feikes, rng, theta_ref, contacts, side, tmp_path)
    motion = KneeMotion(knee)
    grid = GRID + knee.reference_flexion
    poses = motion.poses(grid)
    geom = cm.geometry_vector(knee)
    assert geom[-1] == pytest.approx(knee.reference_flexion)
    fns = {m: cm.functions_for(knee, len(grid), m) for m in ("native", "reconstructed")}
    for p in poses:  # pose Function = numpy kinematics
        out = fns["native"].pose(pose_guess=p.coordinates + 5e-4, flexion=p.flexion, geometry=geom)
        np.testing.assert_allclose(np.array(out["pose"]).ravel(), p.coordinates, atol=1e-9, rtol=0)
        assert float(out["closure_residual"]) < 1e-12
    # statics at the intact poses, native insertions = the rigid model's forces
    sim = simulate(knee, grid, motion=motion)
    t0, f0 = native_insertions(knee)
    st = fns["native"].statics(t0, f0, geom, grid[None, :], np.array([p.coordinates for p in poses]).T,
                               cm.load_vector(DrawerLoad()))
    np.testing.assert_allclose(np.array(st[0]).T, sim.forces, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.array(st[1]).ravel(), sim.moment, rtol=1e-9, atol=1e-11)
    # a moved graft, both modes: the whole chain against the exact numpy path
    t, f = t0 + rng.normal(0, 1e-3, 3), f0 + rng.normal(0, 1e-3, 3)
    fix = FIX + knee.reference_flexion
    for mode, fn in fns.items():
        out = fn.kinetostatic(tibial_insertion_tibia=t, femoral_insertion_femur=f, geometry=geom,
                              flexion=grid[None, :], fixation=fix, load=cm.load_vector(DrawerLoad()),
                              pose_guess=np.array([p.coordinates for p in poses]).T,
                              fixation_guess=motion.pose(fix).coordinates)
        ref = solve_graft(knee, t, f, grid, mode=mode, fixation=fix, intact=motion)
        scale = max(1.0, float(np.max(np.abs(ref.forces))))
        np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), ref.graft_force, atol=1e-9 * scale, rtol=0)
        np.testing.assert_allclose(np.array(out["element_forces"]).T, ref.forces, atol=1e-9 * scale, rtol=0)
        np.testing.assert_allclose(np.array(out["pose"]).T, [p.coordinates for p in ref.poses], atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.array(out["graft_length"]).ravel(), ref.graft_length, atol=1e-12, rtol=0)
        assert np.all(np.array(out["closure_residual"]) < 1e-12)


@pytest.mark.parametrize("contacts", ["planes", "spheres"])
def test_wrench_jacobian_equals_automatic_derivatives(feikes, tmp_path, contacts):
    """The numpy Jacobian (unit wrenches . coordinate twists) against CasADi's derivative of the
    same residual: two independent routes to dh/dq."""
    rng = np.random.default_rng(7)
    knee = random_knee(feikes, rng, 12.0, contacts, "right", tmp_path)
    fn = cm.functions_for(knee, 1, "native").closure
    th, x = ca.SX.sym("th"), ca.SX.sym("x", 5)
    jac = ca.Function("j", [th, x], [ca.jacobian(fn(x, th, cm.geometry_vector(knee)), ca.vertcat(th, x))])
    for _ in range(5):
        q = np.concatenate([[rng.uniform(0, 1.5)], rng.normal(0, 0.1, 2), rng.normal(0, 5e-3, 3)])
        res, j_np = closure(knee, q[0], q[1:])
        np.testing.assert_allclose(np.array(fn(q[1:], q[0], cm.geometry_vector(knee))).ravel(), res, atol=1e-15)
        np.testing.assert_allclose(np.array(jac(q[0], q[1:])), j_np, atol=1e-13)


def test_theta_ref_is_an_input_not_baked_in(feikes, tmp_path):
    """The same Function, two reference flexions: each gives its own knee's poses."""
    rng = np.random.default_rng(3)
    a = random_knee(feikes, rng, 0.0, "planes", "right", tmp_path)
    b = anatomy.KneeGeometry("b", "right", math.radians(10.0), a.ligaments, a.contacts)
    fn = cm.functions_for(a, 1, "native")
    assert fn is cm.functions_for(b, 1, "native")
    for knee in (a, b):
        p = KneeMotion(knee).pose(math.radians(40.0))
        out = fn.pose(p.coordinates + 1e-4, p.flexion, cm.geometry_vector(knee))
        np.testing.assert_allclose(np.array(out[0]).ravel(), p.coordinates, atol=1e-10)


def test_a_graft_that_cannot_close_is_not_a_number(feikes):
    """Reconstructed mode: a graft whose closure has no root near the intact motion gives +inf
    (IPOPT backs off from it) and a closure residual that says so -- never a finite force."""
    motion = KneeMotion(feikes)
    fn = cm.functions_for(feikes, len(GRID), "reconstructed")
    t0, f0 = native_insertions(feikes)
    guess = np.array([p.coordinates for p in motion.poses(GRID)]).T
    args = dict(geometry=cm.geometry_vector(feikes), flexion=GRID[None, :], fixation=FIX,
                load=cm.load_vector(DrawerLoad()), pose_guess=guess, fixation_guess=motion.pose(FIX).coordinates)
    for shift in ([0.04, 0.06, 0.0], [0.0, 0.0, 0.03], [-0.02, 0.0, -0.01]):
        bad = fn.kinetostatic(tibial_insertion_tibia=t0, femoral_insertion_femur=f0 + np.array(shift), **args)
        force, res = np.array(bad["graft_force"]).ravel(), np.array(bad["closure_residual"]).ravel()
        assert np.all(~np.isfinite(force[res > cm.CLOSURE_TOL]))
        try:  # where it gives a number, it is the exact path's number (continuation from fixation)
            exact = solve_graft(feikes, t0, f0 + np.array(shift), GRID, "reconstructed", FIX, intact=motion).graft_force
        except Exception:
            exact = np.full(len(GRID), np.nan)
        finite = np.isfinite(force)
        np.testing.assert_allclose(force[finite], exact[finite], rtol=1e-9)
        assert not np.all(finite) or np.all(np.isfinite(exact))
    good = fn.kinetostatic(tibial_insertion_tibia=t0, femoral_insertion_femur=f0, **args)
    assert np.all(np.isfinite(np.array(good["graft_force"]))) and np.all(np.array(good["closure_residual"]) < 1e-12)
