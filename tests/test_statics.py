import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st
from scipy.spatial.transform import Rotation

import anatomy
from conftest import load_quiet, sphere_on_sphere_knee
from planner.model.kinematics import KneeMotion, Pose, rotation
from planner.model.mechanism import DrawerLoad, Frame, knee_network, tibia_equilibrium
from planner.model.simulate import simulate
from planner.model.statics import LAMBDA, numerical_rank, solve_davies

ANGLES = np.radians([0.0, 30.0, 60.0, 90.0])


def davies(knee, pose, load=DrawerLoad(), frame=Frame()):
    net = knee_network(knee, pose, load, frame)
    sol = solve_davies(net.network, {net.network.column("Fx"): load.force})
    return net, sol


@pytest.mark.parametrize("kind, shape, bodies", [("plane", (24, 22, 21), 5), ("spheres", (36, 32, 31), 7)])
def test_network_dimensions(feikes, kind, shape, bodies):
    knee = feikes if kind == "plane" else sphere_on_sphere_knee(feikes, 0.1)
    pose = KneeMotion(knee).pose(math.radians(40))
    net, sol = davies(knee, pose)
    assert (sol.rows, sol.cols, sol.rank) == shape
    assert len(net.network.bodies) == bodies
    assert sol.rows == LAMBDA * net.network.graph.n_cuts == LAMBDA * (bodies - 1)  # lambda k rows, k = n - 1 cuts
    assert net.network.graph.n_circuits == len(net.network.couplings) - bodies + 1  # l = e - n + 1
    assert sol.primary_labels == ("Fx",)
    assert sol.null_space.shape == (shape[1], 1)


@pytest.mark.parametrize("kind", ["plane", "spheres"])
def test_mobility_duality(feikes, kind):
    """lambda k - rank(A_N) equals the gross mobility from the motion side (the links' idle spins),
    and Gruebler's count M - delta = F - lambda l holds."""
    knee = feikes if kind == "plane" else sphere_on_sphere_knee(feikes, 0.1)
    pose = KneeMotion(knee).pose(math.radians(50))
    net, sol = davies(knee, pose)
    network = net.network
    m = network.mobility()
    n_links = len(network.bodies) - 2
    assert m == n_links
    assert sol.rows - sol.rank == m
    delta = sol.cols - sol.rank
    f = sum(LAMBDA - c for c in network.action_counts)
    assert m - delta == f - LAMBDA * network.graph.n_circuits


def test_without_the_moment_the_knee_moves(feikes):
    """Dropping Mz: the drawer force alone cannot be held (no primary variable is left, so Fx
    must vanish); dropping Fx too frees flexion: one more mobility than the idle spins."""
    pose = KneeMotion(feikes).pose(math.radians(30))
    net = knee_network(feikes, pose)
    from planner.model.statics import CouplingNetwork

    reduced = CouplingNetwork(net.network.bodies, tuple(c for c in net.network.couplings if c.name != "Mz"))
    assert reduced.mobility() == 3  # the force coupling, like Mz, blocks flexion
    a_n = reduced.unit_action_matrix()
    assert numerical_rank(a_n)[0] == a_n.shape[1]  # no primary variable left: Fx must be zero
    free = CouplingNetwork(net.network.bodies, tuple(c for c in net.network.couplings if c.name not in ("Mz", "Fx")))
    assert free.mobility() == 3 + 1


@pytest.mark.parametrize("name", ["feikes", "sancisi"])
def test_davies_equals_direct_tibia_equilibrium(name, request):
    knee = request.getfixturevalue(name)
    motion = KneeMotion(knee)
    for pose in motion.poses(ANGLES):
        net, sol = davies(knee, pose)
        f_direct, mz_direct = tibia_equilibrium(knee, pose)
        np.testing.assert_allclose(net.element_forces(sol.psi), f_direct, atol=1e-9)
        assert sol.psi[net.network.column("Mz")] == pytest.approx(mz_direct, abs=1e-11)
        assert np.max(np.abs(net.network.body_residuals(sol.psi))) < 1e-10
        assert net.link_transverse(sol.psi) < 1e-9  # links are two-force members
        # each link's direction is its own element's line (written from the geometry), no two alike
        from planner.model.mechanism import element_lines

        dirs = np.array([u for u, _ in element_lines(knee, pose)])
        match = [int(np.argmax(np.abs(dirs @ u))) for _, u in net.links]
        assert len(net.links) == 3 and len(set(match)) == 3  # the three ligaments (the contacts are pairs)
        np.testing.assert_allclose([abs(dirs[j] @ u) for j, (_, u) in zip(match, net.links)], 1.0, atol=1e-12)
        assert sol.residual < 1e-10


def test_force_balance_by_hand(feikes):
    """Sum of forces on the tibia: elements + Fx; moment about the load point: elements + Mz."""
    pose = KneeMotion(feikes).pose(math.radians(45))
    sim = simulate(feikes, [pose.flexion])
    from planner.model.mechanism import element_lines

    total = 110.0 * (pose.R @ [1.0, 0, 0])
    moment = np.array([0, 0, sim.moment[0]])
    for (u, x), f in zip(element_lines(feikes, pose), sim.forces[0]):
        total = total + f * u
        moment = moment + np.cross(x - pose.p, f * u)
    np.testing.assert_allclose(total, 0.0, atol=1e-10)
    np.testing.assert_allclose(moment, 0.0, atol=1e-11)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6))
def test_frame_invariance(v):
    knee = load_quiet("feikes2003")
    pose = KneeMotion(knee).pose(math.radians(35))
    q = Rotation.from_rotvec(np.array(v[:3]) * 2.0).as_matrix()
    t = np.array(v[3:]) * 0.5
    net0, sol0 = davies(knee, pose)
    net1, sol1 = davies(knee, pose, frame=Frame(q, t))
    np.testing.assert_allclose(net1.element_forces(sol1.psi), net0.element_forces(sol0.psi), atol=1e-8)
    assert sol1.psi[net1.network.column("Mz")] == pytest.approx(sol0.psi[net0.network.column("Mz")], abs=1e-10)


def test_geometry_re_expressed_in_another_frame(feikes):
    """Move every point of the knee and the pose into a frame rotated about Z and shifted: the
    data define the same physical knee, so the forces must not change."""
    pose = KneeMotion(feikes).pose(math.radians(60))
    q = rotation(0.3, 0.0, 0.0)  # a rotation about Z keeps the flexion axis
    t = np.array([0.01, -0.02, 0.005])

    def mv(x):
        return t + q @ x

    ligs = tuple(replace(l, femur=mv(l.femur), tibia=mv(l.tibia)) for l in feikes.ligaments)
    cons = tuple(replace(c, sphere_centre_femur=mv(c.sphere_centre_femur), plane_point_tibia=mv(c.plane_point_tibia),
                         plane_normal_tibia=q @ c.plane_normal_tibia) for c in feikes.contacts)
    moved = anatomy.KneeGeometry("moved", "right", 0.0, ligs, cons)
    r2 = q @ pose.R @ q.T
    p2 = t + q @ pose.p - r2 @ t
    pose2 = Pose(pose.flexion, 0, 0, p2, r2, 0.0)
    load2 = DrawerLoad(point_tibia=tuple(t), direction_tibia=tuple(q @ [1.0, 0, 0]))
    f0, m0 = tibia_equilibrium(feikes, pose)
    net, sol = davies(moved, pose2, load2)
    np.testing.assert_allclose(net.element_forces(sol.psi), f0, atol=1e-9)
    assert sol.psi[net.network.column("Mz")] == pytest.approx(m0, abs=1e-11)


def test_sphere_on_sphere_converges_to_plane(feikes):
    """The seed's contact link to a far tibial centre tends to the exact plane contact, error ~ 1/R."""
    base = simulate(feikes, ANGLES)
    errors = []
    for radius in (1.0, 10.0, 100.0):
        sim = simulate(sphere_on_sphere_knee(feikes, radius), ANGLES)
        assert sim.davies["rows"] == 36 and sim.davies["rank"] == 31
        errors.append(np.max(np.abs(sim.forces - base.forces)))
    assert errors[-1] < 0.05
    assert errors[0] / errors[1] == pytest.approx(10.0, rel=0.1)
    assert errors[1] / errors[2] == pytest.approx(10.0, rel=0.1)


def test_load_scales_linearly_and_point_matters(feikes):
    a = simulate(feikes, ANGLES)
    b = simulate(feikes, ANGLES, DrawerLoad(force=55.0))
    np.testing.assert_allclose(b.forces, 0.5 * a.forces, atol=1e-9)
    c = simulate(feikes, ANGLES, DrawerLoad(point_tibia=(0.0, -0.05, 0.0)))
    assert np.max(np.abs(c.moment - a.moment)) > 1.0  # a lower point changes the moment to hold


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-3e-3, 3e-3), min_size=30, max_size=30), st.floats(0.0, 1.2))
def test_random_assembling_geometries(noise, theta):
    """Perturb every point by up to 3 mm (lengths = distances at the reference pose, so each
    knee assembles there), solve a pose near the reference, and check the statics."""
    base = load_quiet("feikes2003")
    n = np.array(noise).reshape(10, 3)
    ligs = tuple(replace(l, femur=l.femur + n[2 * i], tibia=l.tibia + n[2 * i + 1],
                         length=float(np.linalg.norm(l.femur + n[2 * i] - l.tibia - n[2 * i + 1])))
                 for i, l in enumerate(base.ligaments))
    cons = []
    for i, c in enumerate(base.contacts):
        centre = c.sphere_centre_femur + n[6 + 2 * i]
        point = c.plane_point_tibia + n[7 + 2 * i]
        cons.append(replace(c, sphere_centre_femur=centre, plane_point_tibia=point,
                            radius=float(c.plane_normal_tibia @ (centre - point))))
    knee = anatomy.KneeGeometry("random", "right", 0.0, ligs, tuple(cons))
    motion = KneeMotion(knee)
    lo, hi = motion.reachable_range
    assume(lo <= theta <= hi)
    pose = motion.pose(theta)
    assert pose.closure_residual < 1e-12
    net, sol = davies(knee, pose)
    assert (sol.rows, sol.cols, sol.rank) == (24, 22, 21)
    f_direct, _ = tibia_equilibrium(knee, pose)
    scale = max(1.0, np.max(np.abs(f_direct)))
    np.testing.assert_allclose(net.element_forces(sol.psi), f_direct, atol=1e-8 * scale)
    assert np.max(np.abs(net.network.body_residuals(sol.psi))) < 1e-9 * scale


def test_primary_choice_by_hand():
    """A weld (6 actions) between ground and a body, loaded by a force along X through the origin:
    one primary variable.  The weld's moment actions are zero in every solution, so one of them
    cannot be the primary; the force or the weld's X force can."""
    from planner.model.screws import force_wrench, moment_wrench
    from planner.model.statics import Coupling, CouplingNetwork, StaticsError, choose_primaries

    weld = np.column_stack([moment_wrench(e) for e in np.eye(3)] + [force_wrench(e, np.zeros(3)) for e in np.eye(3)])
    net = CouplingNetwork(("ground", "body"), (Coupling("weld", 0, 1, weld, "weld"),
                                               Coupling("P", 0, 1, force_wrench([1.0, 0, 0], [0, 0, 0])[:, None], "force")))
    a_n = net.unit_action_matrix()
    assert a_n.shape == (6, 7) and numerical_rank(a_n)[0] == 6
    sol = solve_davies(net, {net.column("P"): 10.0})
    np.testing.assert_allclose(sol.psi[:6], [0, 0, 0, -10.0, 0, 0], atol=1e-12)  # the weld holds -10 N in X
    sol = solve_davies(net, {net.column("weld", 3): -10.0})
    assert sol.psi[net.column("P")] == pytest.approx(10.0)
    with pytest.raises(StaticsError, match="not independent"):
        choose_primaries(a_n, [net.column("weld", 0)])
    assert choose_primaries(a_n) in ([net.column("P")], [net.column("weld", 3)])  # never a moment action
    with pytest.raises(StaticsError, match="2 primary variables given but the network admits 1"):
        choose_primaries(a_n, [net.column("P"), net.column("weld", 3)])
    # a second force along X: two primaries; a moment action given as one of them leaves the rest of rank 5 < 6,
    # found by the pivoted QR (the last pivot's diagonal is zero, the one before it not)
    two = CouplingNetwork(net.bodies, net.couplings + (Coupling("Q", 0, 1, force_wrench([1.0, 0, 0], [0, 0, 0])[:, None],
                                                                "force"),))
    a_2 = two.unit_action_matrix()
    with pytest.raises(StaticsError, match="not independent"):
        choose_primaries(a_2, [two.column("weld", 0)])
    assert sorted(choose_primaries(a_2, [two.column("P")])) in ([two.column("weld", 3), two.column("P")],
                                                               [two.column("P"), two.column("Q")])


def test_indeterminate_network_asks_for_more_primaries(feikes):
    acl = feikes.element("ACL")
    am = replace(acl, name="AM", tibia=acl.tibia + [0.003, 0, 0])
    pl = replace(acl, name="PL", tibia=acl.tibia - [0.003, 0, 0])
    pose = KneeMotion(feikes).pose(math.radians(30))
    net = knee_network(feikes, pose, elements=(am, pl) + feikes.elements[1:])
    from planner.model.statics import StaticsError

    fx = net.network.column("Fx")
    with pytest.raises(StaticsError, match="indeterminate: 2 primary variables") as err:
        solve_davies(net.network, {fx: 110.0})
    # the message names the one primary still to be given, not the one given
    named = str(err.value).split("values missing for ")[1].split(", ")
    assert len(named) == 1 and named[0] in net.network.action_labels and named[0] != net.network.action_labels[fx]


def test_numerical_rank_is_relative_to_the_largest_singular_value(feikes):
    """The rank of A_N does not depend on the units of the actions (a network written in N and N mm, or scaled by any
    factor, has the same rank), and a singular value below 1e-10 of the largest does not count, by hand."""
    from planner.model.statics import Coupling, batch_rank

    knee = sphere_on_sphere_knee(feikes, 0.1)  # five spherical-pair links: A_N 36 x 32, rank 31
    net = knee_network(knee, KneeMotion(knee).pose(math.radians(30)))
    a_n = net.network.unit_action_matrix()
    assert a_n.shape == (36, 32)
    for c in (1e-8, 1.0, 1e8):
        assert numerical_rank(c * a_n)[0] == 31 and list(batch_rank(np.stack([c * a_n, a_n]))) == [31, 31]
        assert solve_davies(net.network, {net.network.column("Fx"): 110.0}, a_n=c * a_n).rank == 31
    q = Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_matrix()
    for c in (1e-8, 1e8):  # diag(1, 1e-3, 1e-12) rotated: rank 2 at any scale
        m = c * q @ np.diag([1.0, 1e-3, 1e-12]) @ q.T
        assert numerical_rank(m)[0] == 2 and batch_rank(m[None])[0] == 2
    assert numerical_rank(np.zeros((3, 4)))[0] == 0 and batch_rank(np.zeros((1, 3, 4)))[0] == 0
    # a spherical coupling (3 unit wrenches) leaves 3 freedoms, whatever the scale of its wrenches
    w = np.vstack([np.zeros((3, 3)), np.eye(3)])
    for c in (1e-8, 1e8):
        t = Coupling("s", 0, 1, c * w).freedom_twists()
        assert t.shape == (6, 3) and np.allclose((c * w).T @ t, 0.0, atol=1e-9 * c)
