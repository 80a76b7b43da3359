"""The batched compliant graft: its hand-written derivatives against CasADi's automatic ones and
against finite differences, and its results against the exact path (IPOPT, unilateral contacts)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import load_quiet
from planner.graft.compliant_batch import REASONS, CompliantBatch
from planner.graft.compliant_graft import CompliantGraftError, _graft_knee, compliant_graft, slack_from_tension
from planner.graft.exact import native_insertions
from planner.model import compliant_kkt as kkt
from planner.model import fibres as law
from planner.model.compliant import CompliantKnee, parameters


def _random_states(rng, m):
    q = rng.normal(0.0, 0.08, (m, 5))
    q[:, 2:] *= 0.05
    return (rng.uniform(-0.2, 1.6, m), q, rng.uniform(0.0, 150.0, (m, 2)), rng.uniform(0.0, 150.0, m),
            rng.normal(size=(m, 3)), rng.normal(size=(m, 3)))


@pytest.mark.parametrize("name", ["feikes2003", "sancisi2017"])
def test_kkt_terms_equal_casadi_automatic_derivatives(name):
    """Residual, Hessian of the Lagrangian, gaps, their Jacobian and strains of random states (a
    reference flexion that is not zero, a graft as the extra fibre, the load off the tibia-frame origin so
    that its moment counts) equal the CasADi model's."""
    knee = replace(load_quiet(name), reference_flexion=0.2)
    knee = replace(knee, compliance=replace(knee.compliance, load_point_tibia=(0.012, -0.1, 0.02)))  # off the origin
    gk = _graft_knee(knee, np.array([1e-3, -0.015, 2e-3]), np.array([-0.027, 0.012, 4e-3]), 171e3, 0.035)
    ck = CompliantKnee(gk)
    graft = ck.fibres[-1]
    rng = np.random.default_rng(7)
    theta, q, lam, load, d, c = _random_states(rng, 6)
    m = len(q)
    extra = kkt.Extra(np.tile(graft.femur, (m, 1)), np.tile(graft.tibia, (m, 1)), np.full(m, graft.slack_length),
                      np.full(m, graft.stiffness))
    out = kkt.kkt(kkt.Fixed.of(gk, ck.fibres[:-1]), theta, q, lam, load, d, c, extra)
    for i in range(m):
        p = parameters(gk, ck.fibres, theta[i], force=load[i], point=gk.compliance.load_point_tibia, direction=d[i],
                       compression=gk.compliance.joint_compression, comp_direction=c[i])
        ref = ck.evaluate(q=q[i], p=p, lam=lam[i])
        hess = np.array(ref["hessian"])
        assert np.allclose(out["r"][i, :5], np.array(ref["residual"]).ravel(), rtol=1e-12, atol=1e-9)
        assert np.allclose(out["hessian"][i], hess, rtol=1e-12, atol=1e-12 * np.abs(hess).max())
        assert np.allclose(out["gap"][i], np.array(ref["gap"]).ravel(), atol=1e-15)
        assert np.allclose(out["gap_jacobian"][i], np.array(ref["gap_jacobian"]), atol=1e-14)
        assert np.allclose(np.roll(out["strain"][i], -1), np.array(ref["strain"]).ravel(), atol=1e-14)  # graft first
        assert np.allclose(out["load_point"][i], np.array(ref["load_point"]).ravel(), atol=1e-15)


def test_kkt_jacobian_equals_central_differences_of_the_residual():
    knee = load_quiet("sancisi2017")
    fixed = kkt.Fixed.of(knee, tuple(f for f in knee.fibres if f.ligament != "ACL"))
    rng = np.random.default_rng(3)
    theta, q, lam, load, d, c = _random_states(rng, 3)
    z = np.hstack([q, lam])
    jac = kkt.kkt(fixed, theta, q, lam, load, d, c)["J"]
    h = 1e-7
    for k in range(7):
        zp, zm = z.copy(), z.copy()
        zp[:, k] += h
        zm[:, k] -= h
        fd = (kkt.kkt(fixed, theta, zp[:, :5], zp[:, 5:], load, d, c)["r"]
              - kkt.kkt(fixed, theta, zm[:, :5], zm[:, 5:], load, d, c)["r"]) / (2 * h)
        assert np.allclose(jac[:, :, k], fd, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("tension", [0.5, 20.0, 90.0, 400.0])
def test_slack_from_tension_inverts_the_force_law(tension):
    length, stiffness = 0.035, 171e3
    l0 = slack_from_tension(length, tension, stiffness)
    assert law.force(length / l0 - 1.0, stiffness * l0) == pytest.approx(tension, rel=1e-12)


@pytest.fixture(scope="module")
def sancisi():
    knee = load_quiet("sancisi2017")
    grid = np.radians([0.0, 45.0, 90.0])
    return knee, grid, CompliantBatch(knee, grid, math.radians(30.0))


def test_batch_equals_the_exact_path(sancisi):
    """Graft force, ATT and slack length of the batch equal the exact path's (IPOPT with unilateral
    contacts, brentq on the slack length) to the exact path's own tolerance."""
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    t2, f2 = t + np.array([1.5e-3, 0.0, -1e-3]), f + np.array([0.0, 1e-3, 1e-3])
    res = batch.solve(np.array([t, t2]), np.array([f, f2]), 171e3, 90.0)
    assert res.ok.all(), res.reasons()
    for i, (ti, fi) in enumerate(((t, f), (t2, f2))):
        ex = compliant_graft(knee, ti, fi, grid)
        assert ex.ok.all()
        assert np.allclose(res.graft_force[i], ex.graft_force, atol=1e-5)
        assert np.allclose(res.att[i], ex.att, atol=1e-9)
        assert res.slack_length[i] == pytest.approx(ex.slack_length, abs=1e-10)
    assert np.allclose(batch.intact_force, ex.intact_acl_force) and np.allclose(batch.intact_att, ex.intact_att)


def test_a_pairs_fixation_offset_is_the_batch_built_at_that_fixation_angle(sancisi):
    """Pairs at the batch's fixation angle plus their own offsets (0, +-1e-4, +0.05 rad; the linearised search's
    differences) equal the same pairs in batches built at those angles (their own intact guesses and passive poses):
    forces and contact forces to 1e-7 N, ATT and the other states (the fixation state and its passive pose included)
    to 1e-9 m or rad (the Newton tolerance: each from its own guesses)."""
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    t = t + np.array([1e-3, 0.0, 0.0])
    offsets = np.array([0.0, 1e-4, -1e-4, 0.05])
    res = batch.solve(np.tile(t, (4, 1)), np.tile(f, (4, 1)), 171e3, 90.0, offsets)
    assert res.ok.all(), res.reasons()
    nc = len(knee.contacts)
    lam = np.zeros(res.states.shape[1], bool)  # the contact forces [N] among the states (else m, rad)
    lam[5:5 + nc] = True
    for j in range(2 * len(grid)):
        lam[11 + nc + j * (5 + nc) + 5:11 + nc + (j + 1) * (5 + nc)] = True
    for i, off in enumerate(offsets):
        own = CompliantBatch(knee, grid, math.radians(30.0) + off).solve(t[None], f[None], 171e3, 90.0)
        np.testing.assert_allclose(res.graft_force[i], own.graft_force[0], rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.att[i], own.att[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(res.states[i][lam], own.states[0][lam], rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.states[i][~lam], own.states[0][~lam], rtol=0, atol=1e-9)
        assert res.slack_length[i] == pytest.approx(own.slack_length[0], abs=1e-12)
    assert abs(res.slack_length[3] - res.slack_length[0]) > 1e-5  # the offset does move the fixation


def test_the_march_in_levels_solves_every_angle_once_after_its_parent():
    """The grid is solved outwards from the fixation angle in levels (a level's angles in one Newton): every angle
    once, each after its parent, the two sides of a fixation inside the grid side by side; and a pair solved in a
    batch of others (rows of other angles and pairs in the same Newton) gives its own result alone."""
    knee = load_quiet("sancisi2017")
    grid = np.radians(np.arange(0.0, 90.0 + 1e-9, 15.0))
    batch = CompliantBatch(knee, grid, math.radians(40.0))
    levels = batch._levels()
    seen = {-1}
    for level in levels:
        assert all(parent in seen for _, parent in level)
        seen |= {j for j, _ in level}
    assert sorted(seen - {-1}) == list(range(len(grid)))
    assert [sorted(j for j, _ in lv) for lv in levels] == [[2, 3], [1, 4], [0, 5], [6]]  # 30|45, 15|60, 0|75, 90
    t, f = native_insertions(knee)
    tt = t + np.array([[0.0, 0.0, 0.0], [1.5e-3, 0.0, -1e-3], [-1e-3, 0.0, 1.5e-3]])
    ff = f + np.array([[0.0, 0.0, 0.0], [0.0, 1e-3, 1e-3], [1e-3, -1e-3, 0.0]])
    together = batch.solve(tt, ff, 171e3, 90.0)
    assert together.ok.all()
    for i in range(3):
        alone = batch.solve(tt[i:i + 1], ff[i:i + 1], 171e3, 90.0)
        np.testing.assert_allclose(together.graft_force[i], alone.graft_force[0], atol=1e-9)
        np.testing.assert_allclose(together.att[i], alone.att[0], atol=1e-14)


def test_batch_pretension_and_stiffness_per_pair(sancisi):
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    res = batch.solve(np.array([t, t, t]), np.array([f, f, f]), [171e3, 171e3, 300e3], [30.0, 90.0, 90.0])
    assert res.ok.all()
    assert np.all(res.att[0] > res.att[1]) and np.all(res.att[1] > res.att[2])  # tighter, stiffer: less laxity
    assert np.all(res.graft_force[1] < res.graft_force[2] + 1e-9) or np.all(res.att[2] < res.att[1])


def test_a_knee_that_cannot_hold_the_graft_fails_in_both_paths():
    """feikes2003's compliant knee, with one graft in place of its two ACL bundles, cannot carry a
    90 N pretension at 30 deg: the batch and the exact path both name the failure, neither returns
    a number."""
    knee = load_quiet("feikes2003")
    grid = np.radians([0.0, 45.0, 90.0])
    batch = CompliantBatch(knee, grid, math.radians(30.0))
    t, f = native_insertions(knee)
    res = batch.solve(t[None], f[None], 171e3, 90.0)
    assert not res.ok[0] and np.all(np.isnan(res.graft_force[0])) and np.all(np.isnan(res.att[0]))
    assert REASONS[res.reason[0]] in res.reasons()
    with pytest.raises(CompliantGraftError, match="at fixation"):
        compliant_graft(knee, t, f, grid)


def test_reason_codes_by_hand():
    """The batch's reason codes on hand-made states (two closed contacts): ok; not converged; a contact force
    below zero; a stable Hessian but one whose reduced stiffness (on the contacts' tangent space) is negative;
    with the passive pose, a state 10 mm + 1 um from it, one 1 um short of that, and one whose fibres all carry
    under the 1 N of the drawer's test; then three more whose fibres all carry under 1 N: held by both contacts
    (reduced stiffness 0.5 J, and 0.3 J: above the graft test's floor 1 N x (50 mm)^2 / 10 mm = 0.25 J, not
    the intact knee's 6 mm one), not held at 0.2 J, nor with a contact carrying 0.5 N."""
    from planner.model.drawer import GRAFT_HOLD_DISTANCE, HOLD_FORCE

    b = CompliantBatch.__new__(CompliantBatch)
    b.nc = 2
    n = 7
    z = np.zeros((n, 5 + 2 + 1))
    z[:, 5:7] = 50.0
    z[2, 6] = -1e-6  # a contact pulls
    jac = np.zeros((n, 2, 5))
    jac[:, 0, 2], jac[:, 1, 3] = 1.0, 1.0  # the contacts fix px and py: the tangent space is (beta, gamma, pz)
    hess = np.tile(np.eye(5), (n, 1, 1))
    hess[3] = np.diag([1.0, 1.0, 1.0, 1.0, -1e-4])  # pz: unstable on the tangent space
    hess[0, 2, 2] = hess[0, 3, 3] = -5.0  # negative only across the contacts: still stable
    passive = np.zeros((n, 3))
    z[4, 2:5] = [GRAFT_HOLD_DISTANCE + 1e-6, 0.0, 0.0]
    z[5, 2:5] = [0.0, GRAFT_HOLD_DISTANCE - 1e-6, 0.0]
    forces = np.full((n, 4), 30.0)
    forces[6] = 0.9 * HOLD_FORCE
    conv = np.array([True, False, True, True, True, True, True])
    out = {"hessian": hess, "gap_jacobian": jac, "fibre_forces": forces}
    np.testing.assert_array_equal(b._codes(z, conv, out), [0, 1, 2, 3, 0, 0, 0])
    np.testing.assert_array_equal(b._codes(z, conv, out, passive), [0, 1, 2, 3, 4, 0, 4])
    # the tangent space (beta, gamma, pz): pz's scaled stiffness 200 x 0.05^2 = 0.5 J, 120 -> 0.3 J, 80 -> 0.2 J
    z4, h4 = np.tile(z[:1], (4, 1)), np.tile(np.diag([1.0, 1.0, 1.0, 1.0, 200.0]), (4, 1, 1))
    h4[1, 4, 4], h4[2, 4, 4] = 120.0, 80.0
    z4[3, 6] = 0.5
    out4 = {"hessian": h4, "gap_jacobian": jac[:4], "fibre_forces": np.full((4, 4), 0.9 * HOLD_FORCE)}
    np.testing.assert_array_equal(b._codes(z4, np.ones(4, bool), out4, passive[:4]), [0, 0, 4, 4])
    assert REASONS[3].startswith("an equilibrium is unstable") and "not held at rest" in REASONS[4]


def test_the_batched_reduced_eigenvalues_are_the_smallest_on_each_states_contact_tangent_space():
    """Against scipy's null space (an SVD) state by state, coordinates scaled as the module says: random symmetric
    Hessians and gap gradients of two contacts, one contact, and none; a Hessian indefinite only across the tangent
    space still counts as stable."""
    from scipy.linalg import eigvalsh, null_space

    from planner.model.compliant import LENGTH_SCALE
    from planner.model.compliant_kkt import reduced_min_eigenvalues

    rng = np.random.default_rng(5)
    s = np.array([1.0, 1.0, LENGTH_SCALE, LENGTH_SCALE, LENGTH_SCALE])
    for nc in (2, 1, 0):
        h = rng.normal(size=(6, 5, 5))
        h = h + np.swapaxes(h, 1, 2)
        g = rng.normal(size=(6, nc, 5))
        got = reduced_min_eigenvalues(h, g)
        for i in range(6):
            hs = h[i] * s[:, None] * s[None, :]
            z = null_space(g[i] * s[None, :]) if nc else np.eye(5)
            assert got[i] == pytest.approx(eigvalsh(z.T @ hs @ z)[0], rel=1e-10, abs=1e-10)
    # positive on the tangent space of one contact along x, negative across it (along x): stable
    h = np.diag([-5.0, 1.0, 2.0, 3.0, 4.0])[None] / (s[:, None] * s[None, :])
    g = np.array([[[1.0, 0.0, 0.0, 0.0, 0.0]]])
    assert reduced_min_eigenvalues(h, g)[0] == pytest.approx(1.0)


def test_a_pair_that_fails_away_from_its_fixation_is_a_failure_not_a_number():
    """sancisi2017, 40 N at 30 deg over 0-90 by 15: the native pair holds at every angle in both paths (forces equal);
    a graft from (11.7, -21.9, -9.1) to (5.6, 4.7, 6.2) mm holds at fixation and at 0-60 deg but the exact path (IPOPT
    state by state) finds its knee failing at 75 and 90 deg; the batch (which stops a pair at its first failure in
    march order) names it failed -- "not held at rest" -- and gives no number for it at any angle."""
    knee = load_quiet("sancisi2017")
    grid, fix = np.radians(np.arange(0.0, 91.0, 15.0)), math.radians(30.0)
    t0, f0 = native_insertions(knee)
    t = np.array([t0, [11.7e-3, -21.9e-3, -9.1e-3]])
    f = np.array([f0, [5.6e-3, 4.7e-3, 6.2e-3]])
    exact = [compliant_graft(knee, t[i], f[i], grid, fixation=fix, pretension=40.0) for i in range(2)]
    assert exact[0].ok.all() and list(exact[1].ok) == [True] * 5 + [False] * 2
    res = CompliantBatch(knee, grid, fix).solve(t, f, 171e3, 40.0)
    assert list(res.ok) == [True, False] and REASONS[res.reason[1]] == "the knee is not held at rest"
    np.testing.assert_allclose(res.graft_force[0], exact[0].graft_force, atol=1e-4)
    assert np.all(np.isnan(res.graft_force[1])) and np.all(np.isnan(res.att[1]))
    assert res.reasons() == {"the knee is not held at rest": 1}


def test_guessed_states_give_the_marchs_answers_and_failures(sancisi, monkeypatch):
    """Pairs solved at every angle at once from guessed states (a neighbour pair's, 0.5 mm away; the linearised
    search passes such) equal the march from the intact knee: forces and contact forces to 1e-7 N, ATT and the other
    states to 1e-9 m or rad.  Guesses the Newton cannot start from (states 0.5 rad, m or N off) are solved again by
    the march: the same answers; a pair that fails (sancisi2017's, not held at 75-90 deg) fails with the same reason
    from its neighbour's guesses."""
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    t, f = np.array([t, t + [1e-3, 0.0, -1e-3]]), np.array([f, f + [0.0, 1e-3, 0.0]])
    march = batch.solve(t, f, 171e3, 90.0)
    near = batch.solve(t + 5e-4, f, 171e3, 90.0).states
    real, calls = CompliantBatch.solve, []

    def counted(self, *args, **kw):
        calls.append(kw.get("guesses") is not None)
        return real(self, *args, **kw)

    monkeypatch.setattr(CompliantBatch, "solve", counted)
    for guesses, again in ((near, False), (near + np.where(np.arange(near.shape[1]) % 7 < 2, 0.5, 0.02), True)):
        calls.clear()
        res = batch.solve(t, f, 171e3, 90.0, guesses=guesses)
        assert calls == ([True, False] if again else [True])  # solved again by the march only where the guesses fail
        assert res.ok.all()
        np.testing.assert_allclose(res.graft_force, march.graft_force, rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.att, march.att, rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.states, march.states, rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.slack_length, march.slack_length, rtol=0, atol=1e-12)
    knee = load_quiet("sancisi2017")
    grid, fix = np.radians(np.arange(0.0, 91.0, 15.0)), math.radians(30.0)
    t0, f0 = native_insertions(knee)
    t, f = np.array([t0, [11.7e-3, -21.9e-3, -9.1e-3]]), np.array([f0, [5.6e-3, 4.7e-3, 6.2e-3]])
    b = CompliantBatch(knee, grid, fix)
    res = b.solve(t, f, 171e3, 40.0, guesses=np.tile(b.solve(t[:1], f[:1], 171e3, 40.0).states, (2, 1)))
    assert list(res.ok) == [True, False] and REASONS[res.reason[1]] == "the knee is not held at rest"
    assert np.all(np.isnan(res.graft_force[1]))


def test_from_guesses_an_unloaded_state_that_fails_fails_its_pair_whatever_its_loaded_state(sancisi, monkeypatch):
    """Solved from guesses, a pair's code at an angle is its unloaded state's failure where that state fails (its
    loaded state, solved along that state's axes, may well converge): one unloaded state made to fail (its Newton's
    converged flag cleared) fails its pair with "did not converge", the other pair keeps the march's answers."""
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    t, f = np.array([t, t + [1e-3, 0.0, -1e-3]]), np.array([f, f + [0.0, 1e-3, 0.0]])
    march = batch.solve(t, f, 171e3, 90.0)
    real = CompliantBatch._states

    def one_unloaded_fails(self, z0, ang, *args, **kw):
        z, conv, out = real(self, z0, ang, *args, **kw)
        if np.ndim(args[4]) == 0 and args[4] == 0.0 and len(ang) == 2 * len(grid):  # the guesses' unloaded states
            conv = conv.copy()
            conv[len(grid) + 1] = False  # the second pair's, at the second angle
        return z, conv, out

    monkeypatch.setattr(CompliantBatch, "_states", one_unloaded_fails)
    res = batch.solve(t, f, 171e3, 90.0, guesses=march.states, again=False)
    assert list(res.ok) == [True, False] and REASONS[res.reason[1]] == "the equilibrium did not converge"
    np.testing.assert_allclose(res.graft_force[0], march.graft_force[0], rtol=0, atol=1e-7)


def test_the_evaluator_solves_guessed_pairs_by_the_nearest_batch_and_the_rest_by_their_own():
    """The optimiser moves the fixation angle: pairs with guessed states 5 deg off the case's fixation are solved by
    the batch already built (offsets, no new batch and its intact drawer), equal to the fixation's own batch without
    guesses (forces 1e-7 N, ATT 1e-9 m); pairs whose guesses fail there are answered by the fixation's own batch."""
    from planner.planning.model import PlanModel

    prob = load_case_problem()
    ev = PlanModel(prob).compliant
    base = prob.fixation
    fix = base + math.radians(5.0)
    t, f = native_insertions(prob.knee)
    t, f = np.array([t, t + [1e-3, 0.0, 0.0]]), np.array([f, f + [0.0, 1e-3, 0.0]])
    built = set(ev._batches)
    own = CompliantBatch(ev.knee, ev.flexion, fix, prob.load.force, ev.motion).solve(t, f, prob.graft.stiffness, 60.0)
    guesses = own.states + 1e-4
    res = ev.evaluate(t, f, 60.0, fix, guesses=guesses)
    assert res.ok.all() and set(ev._batches) == built  # no batch of its own
    np.testing.assert_allclose(res.graft_force, own.graft_force, rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.att, own.att, rtol=0, atol=1e-9)
    bad = np.where(np.arange(guesses.shape[1]) % 5 == 0, 3.0, 0.0)  # guesses no Newton starts from, far off
    real_chunk, marched = CompliantBatch._chunk, []

    def chunk(self, t, f, *args):
        if args[3] is None:  # no guesses (args: stiffness, pretension, fix, guesses, origin): a march
            marched.append((round(self.fixation, 12), len(t)))
        return real_chunk(self, t, f, *args)

    CompliantBatch._chunk = chunk
    try:
        trial = ev.evaluate(t + 1e-6, f, 60.0, fix, guesses=guesses + bad, march_failures=False)  # a trial point's
        assert marched == [] and not trial.ok.any() and np.all(np.isnan(trial.graft_force))  # left failed, not marched
        res = ev.evaluate(t + 1e-6, f, 60.0, fix, guesses=guesses + bad)  # (its failure was not remembered)
    finally:
        CompliantBatch._chunk = real_chunk
    assert marched == [(round(fix, 12), 2)], marched  # the fixation's own batch marches them, once
    again = CompliantBatch(ev.knee, ev.flexion, fix, prob.load.force, ev.motion).solve(t + 1e-6, f, prob.graft.stiffness, 60.0)
    assert res.ok.all()
    np.testing.assert_allclose(res.graft_force, again.graft_force, rtol=0, atol=1e-7)
    near = ev._batches[round(base, 12)]
    real = near.solve

    def failing(*args, **kw):  # the nearest batch cannot answer the second pair at all
        out = real(*args, **kw)
        out.ok[1:], out.graft_force[1:] = False, np.nan
        return out

    near.solve = failing
    fix = base - math.radians(5.0)  # nearest to the case's batch (the one at +5 deg is built now)
    guesses = CompliantBatch(ev.knee, ev.flexion, fix, prob.load.force, ev.motion).solve(
        t + 2e-6, f, prob.graft.stiffness, 60.0).states + 1e-4
    res = ev.evaluate(t + 2e-6, f, 60.0, fix, guesses=guesses)
    assert round(fix, 12) in ev._batches and res.ok.all()  # the second pair by the fixation's own batch
    own2 = ev.batch(fix).solve(t + 2e-6, f, prob.graft.stiffness, 60.0)
    np.testing.assert_allclose(res.graft_force, own2.graft_force, rtol=0, atol=1e-7)
    alone = ev.batch(fix).solve(t[1:] + 2e-6, f[1:], prob.graft.stiffness, 60.0)  # the pair the own batch was given
    np.testing.assert_allclose(res.states[1], alone.states[0], rtol=1e-12, atol=1e-12)  # its own batch's answer


def load_case_problem():
    from pathlib import Path

    from planner.app.case import load_case

    return load_case(Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "sancisi2017_compliant.toml").problem


def test_a_graft_fixed_without_pretension_is_just_taut_at_fixation(sancisi):
    """Pretension 0: the slack length is the graft's length in the fixation state ("L0 = L"), not a tension's; the
    batch's forces and slack length equal the exact path's with pretension 0."""
    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    res = batch.solve(t[None], f[None], 171e3, 0.0)
    assert res.ok.all(), res.reasons()
    assert res.slack_length[0] == pytest.approx(res.fixation_length[0], abs=1e-12)
    ex = compliant_graft(knee, t, f, grid, pretension=0.0)
    assert ex.ok.all()
    assert res.slack_length[0] == pytest.approx(ex.slack_length, abs=1e-10)
    np.testing.assert_allclose(res.graft_force[0], ex.graft_force, atol=1e-5)
    small = batch.solve(t[None], f[None], 171e3, 0.5)  # a tension, however small, is a tension (3 um shorter)
    ex = compliant_graft(knee, t, f, grid, pretension=0.5)
    assert small.slack_length[0] == pytest.approx(ex.slack_length, abs=1e-10)
    assert small.slack_length[0] < res.slack_length[0] - 1e-6


def test_the_evaluators_exact_path_names_the_first_angle_where_the_pair_fails():
    """sancisi2017's pair that the exact path finds failing at 75 and 90 deg (40 N at 30 deg, 0-90 by 15): the
    planner's exact evaluation gives no result and names 75 deg, the first of them."""
    from planner.planning.model import PlanModel

    prob = load_case_problem()
    prob = replace(prob, flexion=tuple(np.radians(np.arange(0.0, 91.0, 15.0))), fixation=math.radians(30.0))
    ev = PlanModel(prob).compliant
    res, why = ev.exact(np.array([11.7e-3, -21.9e-3, -9.1e-3]), np.array([5.6e-3, 4.7e-3, 6.2e-3]), 40.0)
    assert res is None and why.startswith("the reconstructed compliant knee fails at 75 deg (")
    t, f = native_insertions(prob.knee)
    res, why = ev.exact(t, f, 40.0)
    assert why == "" and res.ok.all()


def test_the_exact_paths_slack_search_from_the_batchs_answer_finds_its_own_root():
    """The exact path's slack length started from the batch's (what the plan's report does) or from guesses 0.3 %
    off it: the exact path's own root (its force at fixation the pretension to 1e-6 N), the one it finds from its
    passive-pose guess to that search's 1e-10 m."""
    from planner.graft.compliant_graft import _fixation_force, slack_length_for
    from planner.model.kinematics import KneeMotion

    knee = load_quiet("sancisi2017")
    t, f = native_insertions(knee)
    fix = math.radians(30.0)
    plain = slack_length_for(knee, t, f, 171e3, 90.0, fix)
    batch = CompliantBatch(knee, [fix], fix).solve(t[None], f[None], 171e3, 90.0).slack_length[0]
    motion = KneeMotion(knee)
    for guess in (batch, batch * (1 + 3e-3), batch * (1 - 3e-3)):
        got = slack_length_for(knee, t, f, 171e3, 90.0, fix, motion, guess=guess)
        assert got == pytest.approx(plain, abs=2e-10)
        assert _fixation_force(knee, t, f, 171e3, got, fix, motion) == pytest.approx(90.0, abs=1e-6)


def test_the_march_extrapolates_the_grafts_effect_from_two_parent_angles(monkeypatch):
    """The march guesses a graft state from the parent angle's graft effect extrapolated linearly in flexion from the
    parent's parent: the same answers as from the parent's effect alone (forces to 1e-7 N, ATT to 1e-9 m), from guesses
    closer to them, the Newton's first residuals."""
    knee = load_quiet("sancisi2017")
    batch = CompliantBatch(knee, np.radians(np.arange(0.0, 91.0, 10.0)), math.radians(30.0))
    t0, f0 = native_insertions(knee)
    rng = np.random.default_rng(2)
    t, f = t0 + rng.uniform(-2e-3, 2e-3, (12, 3)), f0 + rng.uniform(-2e-3, 2e-3, (12, 3))
    first = []
    real = batch._states

    def counted(z0, ang, *args):
        fun = batch.state_system(ang, *args)
        first.append(np.max(np.abs(fun(z0, np.arange(len(z0)))[0] * kkt.residual_scale(z0.shape[1], batch.nc)), axis=1))
        return real(z0, ang, *args)

    monkeypatch.setattr(batch, "_states", counted)
    found = {}
    for mode in (False, True):
        monkeypatch.setattr(batch, "extrapolate", mode)
        first.clear()
        found[mode] = batch.solve(t, f, 171e3, 90.0), np.concatenate(first)
    (plain, r_plain), (extra, r_extra) = found[False], found[True]
    assert plain.ok.all() and extra.ok.all()
    np.testing.assert_allclose(extra.graft_force, plain.graft_force, rtol=0, atol=1e-7)
    np.testing.assert_allclose(extra.att, plain.att, rtol=0, atol=1e-9)
    assert len(r_plain) == len(r_extra)
    assert np.median(r_extra) < 0.75 * np.median(r_plain)


def test_chunks_of_pairs_in_threads_give_each_pair_its_own_answers(sancisi, monkeypatch):
    """A batch shared among threads in chunks of pairs (here 3 threads, 2 pairs each; fixation offsets, so that the
    intact rest's memo is filled beforehand, and a pair that fails) gives every pair the numbers the same batch gives
    in one chunk: forces to 1e-9 N, states to 1e-11 relative (the chunks differ in their SIMD lanes only), the same
    failures; and those a pair has alone to the Newton's own accuracy, 1e-7 N (alone, its fixation starts from the
    intact rest, in a batch from the batch's template: two paths to one root).  The chunks ran in three threads,
    each its kernels' calls in itself."""
    import threading

    from planner.graft import compliant_batch as cb
    from planner.model import row_kernels as rk

    knee, grid, batch = sancisi
    t, f = native_insertions(knee)
    rng = np.random.default_rng(5)
    tt, ff = t + rng.uniform(-2e-3, 2e-3, (6, 3)), f + rng.uniform(-2e-3, 2e-3, (6, 3))
    tt[4] = f  # the tibial insertion in the femur: no graft of positive slack length there
    offsets = np.array([0.0, 1e-4, -1e-4, 0.02, 0.0, 0.03])
    alone = [batch.solve(tt[i:i + 1], ff[i:i + 1], 171e3, 90.0, offsets[i:i + 1]) for i in range(6)]
    monkeypatch.setattr(cb, "MIN_THREAD_PAIRS", 10 ** 6)
    assert cb.chunk_bounds(6) == [0, 6]
    one = batch.solve(tt, ff, 171e3, 90.0, offsets)
    monkeypatch.setattr(cb, "MIN_THREAD_PAIRS", 2)
    monkeypatch.setattr(rk, "THREADS", 3)
    monkeypatch.setattr(rk, "_CHUNK_POOL", None)  # a pool of 3 (one an earlier test made keeps its own size)
    monkeypatch.setenv("ACLPLAN_FORK", "0")  # threads (tests/test_workers.py: the forked workers)
    assert cb.chunk_bounds(6) == [0, 2, 4, 6] and cb.chunk_bounds(5) == [0, 2, 5]
    seen, real, real_columns = [], CompliantBatch._chunk, rk.RowKernel.columns

    def chunk(self, *args):
        seen.append(threading.current_thread().name)
        return real(self, *args)

    def columns(self, rows, groups):
        assert getattr(rk._SERIAL, "on", False) == threading.current_thread().name.startswith("aclplan-chunk")
        return real_columns(self, rows, groups)

    monkeypatch.setattr(CompliantBatch, "_chunk", chunk)
    monkeypatch.setattr(rk.RowKernel, "columns", columns)
    res = batch.solve(tt, ff, 171e3, 90.0, offsets)
    assert len(seen) == 3 and all(name.startswith("aclplan-chunk") for name in seen) and len(set(seen)) > 1
    assert res.ok.tolist() == one.ok.tolist() == [a.ok[0] for a in alone] and not res.ok[4] and res.ok.sum() == 5
    assert res.reason.tolist() == one.reason.tolist() == [a.reason[0] for a in alone]
    np.testing.assert_allclose(res.graft_force, one.graft_force, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.states[res.ok], one.states[res.ok], rtol=1e-11, atol=1e-13)
    for i, a in enumerate(alone):
        np.testing.assert_allclose(res.graft_force[i], a.graft_force[0], rtol=0, atol=1e-7)


def test_the_pipelined_march_takes_one_newton_a_level_and_drops_a_pair_where_it_fails():
    """The march solves a level's unloaded states beside the level before's loaded ones: one Newton call a level (and
    one for the last level's loaded states), each with both kinds of rows after the first.  A pair that fails has its
    states exactly at the levels up to the one it failed at (unloaded and loaded alike), NaN beyond: not at the next
    level's unloaded states, solved beside the failing loaded ones."""
    knee = load_quiet("sancisi2017")
    batch = CompliantBatch(knee, np.radians(np.arange(0.0, 91.0, 10.0)), math.radians(30.0))
    t0, f0 = native_insertions(knee)
    rng = np.random.default_rng(4)
    t, f = t0 + rng.uniform(-0.02, 0.02, (40, 3)), f0 + rng.uniform(-0.02, 0.02, (40, 3))
    calls, real = [], batch._states

    def counted(z0, ang, t_, f_, l0, kg, load, direction, planes=None):
        calls.append(np.asarray(np.broadcast_to(load, (len(ang),))).copy())
        return real(z0, ang, t_, f_, l0, kg, load, direction, planes)

    batch._states = counted
    res = batch.solve(t, f, 171e3, 90.0)
    levels = batch._levels()
    assert len(calls) == len(levels) + 1
    assert np.all(calls[0] == 0.0) and np.all(calls[-1] == 110.0)
    assert all(np.any(c == 0.0) and np.any(c == 110.0) for c in calls[1:-1])
    failed = np.flatnonzero(~res.ok)
    assert 3 <= len(failed) < 40 and len(set(res.reason[failed])) >= 2  # failures of more than one kind
    head = 11 + batch.nc
    level_of = {j: i for i, lv in enumerate(levels) for j, _ in lv}
    for i in range(40):
        states = res.states[i, head:].reshape(len(batch.flexion), 2, -1)
        has = ~np.isnan(states[:, :, 0])
        assert np.array_equal(has[:, 0], has[:, 1])  # a level's unloaded and loaded states alike
        deepest = max((level_of[j] for j in np.flatnonzero(has[:, 0])), default=-1)
        assert all(has[j, 0] == (level_of[j] <= deepest) for j in range(len(batch.flexion)))  # a prefix of the levels
        if res.ok[i]:
            assert has.all()
    assert any(not has_all for has_all in (~np.isnan(res.states[failed, head:])).all(axis=1))


def test_the_fixation_template_saves_evaluations_and_where_it_fails_the_pairs_start_from_the_intact_rest(monkeypatch):
    """The batch's fixation states start from its template pair's (solved first): the same answers as from the intact
    rest (1e-9 relative, the Newton's accuracy: two paths to one root), in well under the fixation evaluations (lenhart2015: ~5 a pair against ~14);
    where the template's own solve fails, every pair starts from the intact rest, as with no template."""
    knee = load_quiet("lenhart2015")
    batch = CompliantBatch(knee, np.radians([0.0, 30.0, 60.0]), math.radians(30.0))
    t0, f0 = native_insertions(knee)
    rng = np.random.default_rng(8)
    t, f = t0 + rng.uniform(-2e-3, 2e-3, (8, 3)), f0 + rng.uniform(-2e-3, 2e-3, (8, 3))
    rows, real = [], CompliantBatch.fixation_system

    def counted(self, *args):
        fun = real(self, *args)

        def counting(z, idx):
            rows.append(len(idx))
            return fun(z, idx)
        return counting

    monkeypatch.setattr(CompliantBatch, "fixation_system", counted)
    with_template = batch.solve(t, f, 171e3, 90.0)
    n_template = sum(rows)
    rows.clear()
    monkeypatch.setattr(CompliantBatch, "_template", lambda self, *a: None)
    from_rest = batch.solve(t, f, 171e3, 90.0)
    n_rest = sum(rows)
    assert with_template.ok.all() and from_rest.ok.all()
    np.testing.assert_allclose(with_template.graft_force, from_rest.graft_force, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(with_template.slack_length, from_rest.slack_length, rtol=1e-9, atol=0)
    assert n_template < 0.7 * n_rest
    monkeypatch.undo()
    real_fixation = CompliantBatch._fixation

    def failing_template(self, t_, *args, **kw):
        z, conv, out = real_fixation(self, t_, *args, **kw)
        return z, conv & (len(t_) > 1), out  # the template's one-pair solve "fails"

    monkeypatch.setattr(CompliantBatch, "_fixation", failing_template)
    fell_back = batch.solve(t, f, 171e3, 90.0)
    for name in ("graft_force", "att", "slack_length", "states"):
        np.testing.assert_array_equal(getattr(fell_back, name), getattr(from_rest, name))
