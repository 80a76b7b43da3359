"""The drawer's batched Newton (planner.model.drawer_newton) against IPOPT on the same knees, and its states
checked by an independent wrench balance."""

import numpy as np
import pytest

import planner.model.drawer as drawer_module
from conftest import load_quiet
from planner.model import drawer_newton as dn
from planner.model.closure import coordinate_twists
from planner.model.compliant import CompliantKnee
from planner.model.drawer import drawer
from planner.model.kinematics import KneeMotion

GRID = np.radians(np.arange(0.0, 91.0, 15.0))


def _by_ipopt(ck, grid, loads):
    return drawer(CompliantKnee(ck.knee, ck.removed), grid, loads, newton=False)


def _same(a, b):
    assert np.array_equal(a.ok, b.ok) and a.status == b.status
    ok = a.ok
    np.testing.assert_allclose(a.att[ok], b.att[ok], atol=1e-9)
    np.testing.assert_allclose(a.rotation[ok], b.rotation[ok], atol=1e-8)
    np.testing.assert_allclose(a.fibre_forces[ok], b.fibre_forces[ok], atol=1e-5)
    np.testing.assert_allclose(a.contact_forces[ok], b.contact_forces[ok], atol=1e-5)
    np.testing.assert_allclose(a.mz[ok], b.mz[ok], atol=1e-6)
    assert np.array_equal(a.liftoff, b.liftoff)
    np.testing.assert_allclose(a.rest_q, b.rest_q, atol=1e-9)


@pytest.mark.parametrize("name, remove", [("sancisi2017", ()), ("feikes2003", ()), ("sancisi2017", ("ACL",))])
def test_batched_newton_gives_ipopts_drawer(name, remove):
    ck = CompliantKnee(load_quiet(name), remove)
    fast = drawer(ck, GRID, [50.0, 110.0])
    assert fast.ok.any()
    _same(fast, _by_ipopt(ck, GRID, [50.0, 110.0]))


def test_open_contacts_are_solved_open_not_left_to_ipopt():
    """feikes2003's lateral contact lifts off at rest in flexion: the closed-contact root has a negative force
    there, and the second round (that contact open) gives the state."""
    knee = load_quiet("feikes2003")
    ck = CompliantKnee(knee)
    poses = KneeMotion(knee).poses(GRID)
    out = drawer_module._batched(ck, GRID, poses, [110.0], np.asarray(knee.compliance.load_point_tibia))
    assert all(s is not None for row in out for s in row)
    lifted = [s for s in (row[0] for row in out) if np.any(s.gaps > 1e-6)]
    assert lifted and all(np.all(s.contact_forces[s.gaps > 1e-6] == 0.0) for s in lifted)
    assert ck._functions is None  # IPOPT was never built


def _wrench(u, x):
    return np.concatenate([np.cross(x, u), u])


def test_newton_states_by_an_independent_wrench_balance():
    """The drawer's states (from the batched Newton) do no work on the free coordinates' twists, and their work
    on the flexion twist is the reported Mz (the finite-difference reaction)."""
    knee = load_quiet("sancisi2017")
    ck = CompliantKnee(knee)
    sim = drawer(ck, GRID, [110.0])
    assert sim.ok.all() and ck._functions is None
    comp = knee.compliance.joint_compression
    point = np.asarray(knee.compliance.load_point_tibia)
    for i, (theta, pose) in enumerate(zip(GRID, KneeMotion(knee).poses(GRID))):
        q = sim.q[i, 0]
        r = dn.kkt.rotation_matrices(np.array([theta]), q[:1], q[1:2], knee.reference_flexion)[0]
        rest = dn.kkt.rotation_matrices(np.array([theta]), sim.rest_q[i, :1], sim.rest_q[i, 1:2], knee.reference_flexion)[0]
        p, d, c = q[2:5], rest[:, 0], pose.R[:, 1]
        w = 110.0 * _wrench(d, p + r @ point) + comp * _wrench(c, p)
        for f, force in zip(ck.fibres, sim.fibre_forces[i, 0]):
            t = p + r @ f.tibia
            w += force * _wrench((f.femur - t) / np.linalg.norm(f.femur - t), t)
        for con, lam in zip(knee.contacts, sim.contact_forces[i, 0]):
            n = r @ con.plane_normal_tibia
            w += lam * _wrench(-n, con.sphere_centre_femur - con.radius * n)
        work = w @ coordinate_twists(theta, q[0], q[1], p, knee.reference_flexion)
        np.testing.assert_allclose(work[1:], 0.0, atol=1e-6)
        assert work[0] == pytest.approx(sim.mz[i, 0], abs=1e-6) and abs(sim.mz[i, 0]) > 1e-3


@pytest.mark.slow
def test_batched_newton_gives_ipopts_drawer_over_wrapped_strands():
    """lenhart2015: 55 strands, cylinder and ellipsoid wrapping (the IPOPT path builds its Hessians through the
    unrolled plane iteration: slow)."""
    ck = CompliantKnee(load_quiet("lenhart2015"))
    grid = np.radians([0.0, 25.0, 90.0])
    fast = drawer(ck, grid, [100.0])
    assert fast.ok.any() and ck._functions is None
    _same(fast, _by_ipopt(ck, grid, [100.0]))


def _by_element_model(ck, state):
    """The resultants from the element model's force lines, state by state."""
    from planner.model import elements as el

    _, dirs, _ = el.evaluate(el.groups_numpy(ck.elements), state.R, state.q[2:5], len(ck.elements))
    out = {}
    for f, force, u in zip(ck.fibres, state.fibre_forces, dirs):
        out[f.ligament] = out.get(f.ligament, np.zeros(3)) + force * u
    return {k: float(np.linalg.norm(v)) for k, v in out.items()}


@pytest.mark.parametrize("name", ["sancisi2017", "lenhart2015"])
def test_ligament_resultants_equal_the_element_models_force_lines(name):
    """The drawer's resultants (central differences of the batched lengths in the tibia's translation) against
    the vector sums along the element model's force lines (straight, over the femoral cylinder, over the tibial
    ellipsoid), at every held state."""
    ck = CompliantKnee(load_quiet(name))
    sim = drawer(ck, np.radians([0.0, 25.0, 90.0]), [100.0])
    assert sim.ok.any()
    for i in np.flatnonzero(sim.ok[:, 0]):
        theta, q = sim.flexion[i], sim.q[i, 0]
        state = type("S", (), {"q": q, "fibre_forces": sim.fibre_forces[i, 0],
                               "R": dn.kkt.rotation_matrices(np.array([theta]), q[:1], q[1:2], ck.knee.reference_flexion)[0]})
        ref = _by_element_model(ck, state)
        for lig, v in ref.items():
            assert sim.ligament_forces[lig][i, 0] == pytest.approx(v, abs=1e-6), lig
        assert ref["ACL"] > 10.0


def test_the_rest_offset_is_the_unloaded_states_distance_and_rotation_from_the_passive_motion():
    """rest_offset by hand: |p_rest - p_passive| and the larger of the ab/adduction and rotation differences, the
    passive pose from the knee's rigid motion at each angle."""
    ck = CompliantKnee(load_quiet("sancisi2017"))
    sim = drawer(ck, GRID, [110.0])
    motion = KneeMotion(ck.knee)
    for i, theta in enumerate(GRID):
        pose = motion.pose(theta)
        q = sim.rest_q[i]
        assert sim.rest_offset[i, 0] == pytest.approx(np.linalg.norm(q[2:5] - pose.p), abs=1e-15)
        assert sim.rest_offset[i, 1] == pytest.approx(max(abs(q[0] - pose.beta), abs(q[1] - pose.gamma)), abs=1e-15)
    assert np.all(sim.rest_offset[:, 1] > 0)


def test_the_drawers_strains_are_every_paths_exact_length_by_the_element_models_casadi_form():
    """The drawer's Newton takes a slack path's terms by a bound of its length (kkt's slack_bounds); the strains it
    reports (the lengths of the --json) are still every strand's exact length: at lenhart2015's loaded states at 0,
    45 and 90 deg (some paths over the tibial ellipsoids slack, some wrapped), the CasADi element model's strains (its
    own plane iteration) to 1e-10."""
    from planner.model.compliant import parameters

    ck = CompliantKnee(load_quiet("lenhart2015"))
    grid = np.radians([0.0, 45.0, 90.0])
    sim = drawer(ck, grid, [110.0])
    assert sim.ok.all()
    knee = ck.knee
    kinds = {name: w.kind for name, w in knee.wraps.items()}
    slack_wrapped = 0
    for i, theta in enumerate(grid):
        p = parameters(knee, ck.fibres, theta, force=110.0, point=knee.compliance.load_point_tibia)
        ref = np.array(ck.evaluate(q=sim.q[i, 0], p=p, lam=sim.contact_forces[i, 0])["strain"]).ravel()
        np.testing.assert_allclose(sim.fibre_strains[i, 0], ref, rtol=0, atol=1e-10)
        slack_wrapped += sum(1 for f, e in zip(ck.fibres, ref) if e < 0 and f.wrap and kinds[f.wrap] == "ellipsoid")
    assert slack_wrapped > 0
