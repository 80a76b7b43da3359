import math

import numpy as np
import pytest

from planner.graft.exact import GraftError, native_insertions, solve_graft, with_graft
from planner.graft.native import NativeBatch
from planner.model.kinematics import KneeMotion, closure
from planner.graft.reconstructed import ReconstructedBatch
from planner.model.simulate import simulate

GRID = np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0))
FIX = math.radians(30.0)


@pytest.fixture(scope="module")
def setup(feikes):
    motion = KneeMotion(feikes)
    return feikes, motion, motion.poses(GRID), motion.pose(FIX)


def random_pairs(knee, n, seed, spread=2.5e-3):
    rng = np.random.default_rng(seed)
    t0, f0 = native_insertions(knee)
    return t0 + rng.normal(0, spread, (n, 3)), f0 + rng.normal(0, spread, (n, 3))


def test_native_insertions_reproduce_the_intact_acl(setup):
    knee, motion, poses, _ = setup
    t, f = native_insertions(knee)
    intact = simulate(knee, GRID, motion=motion).force("ACL")
    for mode in ("native", "reconstructed"):
        g = solve_graft(knee, t, f, GRID, mode=mode, intact=motion)
        np.testing.assert_allclose(g.graft_force, intact, atol=1e-8)
        np.testing.assert_allclose(g.length_change, 0.0, atol=1e-12)  # the ACL fibre is isometric


def test_native_length_change_by_hand(setup):
    knee, motion, poses, fix = setup
    t, f = random_pairs(knee, 1, 3)
    g = solve_graft(knee, t[0], f[0], GRID, intact=motion)
    by_hand = [np.linalg.norm(f[0] - (p.p + p.R @ t[0])) for p in poses]
    np.testing.assert_allclose(g.graft_length, by_hand, rtol=1e-14)
    assert g.fixation_length == pytest.approx(np.linalg.norm(f[0] - (fix.p + fix.R @ t[0])), rel=1e-14)
    assert g.length_change[6] == pytest.approx(0.0, abs=1e-15)  # 30 deg is on the grid


def test_reconstructed_graft_is_the_fifth_constraint(setup):
    knee, motion, poses, fix = setup
    t, f = random_pairs(knee, 1, 4)
    g = solve_graft(knee, t[0], f[0], GRID, mode="reconstructed", intact=motion)
    np.testing.assert_allclose(g.graft_length, g.fixation_length, atol=1e-12)
    knee_g = with_graft(knee, t[0], f[0], length=g.fixation_length)
    for p in g.poses:
        assert np.max(np.abs(closure(knee_g, p.flexion, p.coordinates, False)[0])) < 1e-12
    # the motion passes through the intact pose at the fixation angle
    np.testing.assert_allclose(g.poses[6].coordinates, fix.coordinates, atol=1e-12)


def test_native_batch_equals_davies_per_pair(setup):
    knee, motion, poses, fix = setup
    t, f = random_pairs(knee, 8, 5)
    batch = NativeBatch(knee, poses, fixation_pose=fix)
    force, length, lfix = batch.evaluate(t, f)
    np.testing.assert_allclose(batch.graft_force(t, f), force, rtol=1e-13)
    batch.CHUNK = 3  # blocks that do not divide the pairs: every row still computed once
    np.testing.assert_allclose(batch.graft_force(t[::-1], f[::-1]), force[::-1], rtol=1e-13)
    for i in range(len(t)):
        g = solve_graft(knee, t[i], f[i], GRID, intact=motion)
        np.testing.assert_allclose(force[i], g.graft_force, atol=1e-9)
        np.testing.assert_allclose(length[i], g.graft_length, atol=1e-15)
        assert lfix[i] == pytest.approx(g.fixation_length, abs=1e-15)
    # without a fixation pose the graft is fixed at the first angle of the grid: its length there
    _, length0, lfix0 = NativeBatch(knee, poses).evaluate(t, f)
    np.testing.assert_allclose(lfix0, length0[:, 0], atol=1e-15)
    np.testing.assert_allclose(lfix0, np.linalg.norm(poses[0].p + t @ poses[0].R.T - f, axis=1), atol=1e-15)


def test_reconstructed_batch_equals_continuation_per_pair(setup):
    knee, motion, poses, fix = setup
    t, f = random_pairs(knee, 4, 6)
    batch = ReconstructedBatch(knee, poses, fix)
    force, z, lfix = batch.solve(t, f)
    for i in range(len(t)):
        g = solve_graft(knee, t[i], f[i], GRID, mode="reconstructed", intact=motion)
        np.testing.assert_allclose(force[i], g.graft_force, atol=1e-8)


def test_reconstructed_batch_flags_grafts_that_cannot_close(setup):
    knee, motion, poses, fix = setup
    batch = ReconstructedBatch(knee, poses, fix)
    t0, f0 = native_insertions(knee)
    # a graft from the tibial ACL site to far up the femoral shaft: its length would have to change a lot
    force, _, _ = batch.solve(t0[None], (f0 + np.array([0.04, 0.06, 0.0]))[None])
    assert np.isnan(force).any()


def test_bad_mode_and_missing_acl(feikes):
    with pytest.raises(GraftError, match="mode"):
        solve_graft(feikes, *native_insertions(feikes), GRID, mode="elastic")
    knee = with_graft(feikes, *native_insertions(feikes))
    with pytest.raises(GraftError, match="no element named 'ACL'"):
        with_graft(knee, *native_insertions(feikes))
