"""The rest reference of "held at rest" (knee file: [compliance] rest_reference): the five-link passive motion for the
generic knees, the intact compliant knee's own unloaded state for the measured one."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from anatomy import AclplanError
from anatomy.io import bundled_path
from conftest import load_quiet
from planner.model.compliant import CompliantKnee
from planner.model.drawer import HOLD_DISTANCE, drawer, intact_rest

THETA = math.radians(30.0)


@pytest.fixture(scope="module")
def lenhart():
    return load_quiet("lenhart2015")


@pytest.fixture(scope="module")
def perturbed(lenhart):
    """A landmark-error sample of the measured knee (seed 0), whose five-link motion lies > 6 mm from its rest at
    30 deg."""
    from planner.planning.uncertainty import perturbed_knee

    return perturbed_knee(lenhart, 1e-3, 0)


def test_the_field_reads_writes_and_names_a_bad_value(tmp_path, lenhart):
    from anatomy import load_knee
    from anatomy.writer import knee_toml

    assert load_quiet("sancisi2017").compliance.rest_reference == "rigid"
    assert load_quiet("feikes2003").compliance.rest_reference == "rigid"
    assert lenhart.compliance.rest_reference == "intact"
    (tmp_path / "back.toml").write_text(knee_toml(lenhart))
    assert load_knee(tmp_path / "back.toml").compliance.rest_reference == "intact"
    text = bundled_path("lenhart2015").read_text().replace('rest_reference = "intact"', 'rest_reference = "nowhere"')
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(AclplanError) as exc:
        load_knee(tmp_path / "bad.toml")
    msg = str(exc.value)
    assert "rest_reference" in msg and "'rigid', 'intact'" in msg and "nowhere" in msg and "\n" not in msg


def test_the_intact_measured_knee_is_its_own_reference(perturbed):
    """The sample's intact rest at 30 deg lies more than 6 mm from its own five-link pose (computed here from the
    pose), so the rigid reference calls it not held; with its own rest as the reference it is held (offset 0), and
    the 110 N state is the same either way."""
    from dataclasses import replace

    from planner.model.kinematics import KneeMotion

    sim = drawer(CompliantKnee(perturbed), [THETA], [110.0])
    assert sim.ok[0, 0] and sim.offset_from == "" and np.all(sim.rest_offset == 0.0)
    off = float(np.linalg.norm(sim.rest_q[0, 2:5] - KneeMotion(perturbed).pose(THETA).p))
    assert off > HOLD_DISTANCE
    rigid = replace(perturbed, compliance=replace(perturbed.compliance, rest_reference="rigid"))
    sim_r = drawer(CompliantKnee(rigid), [THETA], [110.0])
    assert not sim_r.ok[0, 0] and f"slide {off * 1e3:.1f} mm" in sim_r.status[0][0]
    assert "off the passive motion (more than 6 mm)" in sim_r.status[0][0]
    np.testing.assert_allclose(sim_r.rest_q, sim.rest_q, atol=1e-12)


def test_a_cut_knee_is_measured_from_the_intact_rest(perturbed):
    """Without its ACL the knee's rest offset is its distance from the intact knee's rest (two drawers, by hand) and
    its ab/adduction or rotation difference; the message names that reference."""
    intact = drawer(CompliantKnee(perturbed), [THETA, 2 * THETA], [0.0])
    cut = drawer(CompliantKnee(perturbed, ("ACL",)), [THETA, 2 * THETA], [110.0], hold_distance=10e-3)
    assert cut.offset_from == "the intact knee's rest"
    for i in range(2):
        assert cut.rest_offset[i, 0] == pytest.approx(np.linalg.norm(cut.rest_q[i, 2:5] - intact.rest_q[i, 2:5]), abs=1e-12)
        assert cut.rest_offset[i, 1] == pytest.approx(np.max(np.abs(cut.rest_q[i, :2] - intact.rest_q[i, :2])), abs=1e-12)
    assert 1e-3 < cut.rest_offset[0, 0] < 10e-3 and cut.ok[0, 0]
    tight = drawer(CompliantKnee(perturbed, ("ACL",)), [THETA], [110.0], hold_distance=cut.rest_offset[0, 0] - 1e-6)
    assert not tight.ok[0, 0] and "off the intact knee's rest (more than" in tight.status[0][0]


def test_a_reconstructed_knee_needs_its_reference_given(lenhart):
    from planner.graft.compliant_graft import _graft_knee
    from planner.graft.exact import native_insertions

    t, f = native_insertions(lenhart)
    with pytest.raises(ValueError, match="intact knee's"):
        drawer(CompliantKnee(_graft_knee(lenhart, t, f, 171e3, 0.03)), [THETA], [0.0])


def test_the_batch_measures_its_grafts_from_the_intact_rest(lenhart):
    """The batch's references on its grid, at its fixation angle and at an off-grid fixation equal the intact
    knee's rest found by the drawer (its own Newton from the passive poses) to 1e-9 m."""
    from planner.graft.compliant_batch import CompliantBatch

    grid = np.radians([0.0, 20.0, 45.0, 70.0])
    batch = CompliantBatch(lenhart, grid, math.radians(25.0))
    ref = intact_rest(lenhart, np.append(grid, math.radians(25.0)))[:, 2:5]
    np.testing.assert_allclose(batch.passive_p, ref, atol=1e-9)
    off = math.radians(3.7)
    got = batch.fixations(np.array([off, 0.0])).passive_p
    np.testing.assert_allclose(got, intact_rest(lenhart, [math.radians(28.7), math.radians(25.0)])[:, 2:5], atol=1e-9)
    assert np.linalg.norm(got[0] - ref[-1]) > 1e-4  # it moved with the fixation angle


def test_the_rigid_knees_batch_keeps_the_passive_motion():
    from planner.graft.compliant_batch import CompliantBatch

    knee = load_quiet("sancisi2017")
    grid = np.radians([0.0, 30.0])
    batch = CompliantBatch(knee, grid, math.radians(30.0))
    np.testing.assert_allclose(batch.passive_p, [p.p for p in batch.motion.poses(np.append(grid, math.radians(30.0)))],
                               atol=0.0)


def test_the_linearised_fixation_reference_and_its_derivative(lenhart):
    """The linearised search's reference for the fixation state: the intact rest at the fixation angle and its
    derivative, against the drawer's intact rest and its central differences at +-1e-3 rad."""
    from planner.planning.compliant_eval import CompliantEvaluator
    from planner.model.kinematics import KneeMotion

    prob = SimpleNamespace(knee=lenhart, flexion=np.radians([0.0, 30.0]), fixation=math.radians(20.0),
                           load=SimpleNamespace(point_tibia=(0.0, 0.0, 0.0), force=110.0),
                           graft=SimpleNamespace(stiffness=171e3, pretension=90.0))
    ev = CompliantEvaluator(prob, KneeMotion(lenhart))
    fix, h = math.radians(23.0), 1e-3
    p, dp = ev.fixation_reference(fix)
    ref = intact_rest(lenhart, [fix, fix + h, fix - h])[:, 2:5]
    np.testing.assert_allclose(p, ref[0], atol=1e-9)
    np.testing.assert_allclose(dp, (ref[1] - ref[2]) / (2 * h), rtol=1e-4, atol=1e-9)
    assert np.linalg.norm(dp) > 1e-3  # m/rad: the rest moves with flexion
    grid, intact = ev.rest_reference()
    assert intact and np.allclose(grid, intact_rest(lenhart, prob.flexion)[:, 2:5], atol=1e-9)


def test_the_linearised_rest_offsets_chain_the_fixation_reference():
    """_rest_offsets' derivative in w of the fixation state's offset from a moving reference (a known smooth one,
    fixation = a + c . w): against central differences of the offsets themselves."""
    from planner.planning.linearised import LinearisedNLP

    rng = np.random.default_rng(3)
    m, size = 5, 20
    states0, jac = rng.normal(size=size), rng.normal(size=(size, m))
    chain = rng.normal(size=m)

    def reference(fix):
        return np.array([math.sin(fix), fix ** 2, math.cos(2 * fix)]) * 1e-2, np.array([math.cos(fix), 2 * fix, -2 * math.sin(2 * fix)]) * 1e-2

    fake = SimpleNamespace(rest_idx=[np.arange(2, 5), np.arange(10, 13)], passive=[None, np.array([0.1, 0.2, 0.3])],
                           xp_idx=np.arange(15, 18), intact_reference=True,
                           model=SimpleNamespace(compliant=SimpleNamespace(fixation_reference=reference)))
    fake._fixation_reference = lambda *a: LinearisedNLP._fixation_reference(fake, *a)
    w0 = rng.normal(size=m) * 0.1

    def offsets(w, with_jac):
        s = states0 + jac @ w
        return list(LinearisedNLP._rest_offsets(fake, s, 0.3 + chain @ w, chain, jac if with_jac else None))

    got = offsets(w0, True)
    for k in range(m):
        e = np.zeros(m)
        e[k] = 1e-6
        fd = [(a[0] - b[0]) / 2e-6 for a, b in zip(offsets(w0 + e, False), offsets(w0 - e, False))]
        for (d, dd), f in zip(got, fd):
            np.testing.assert_allclose(dd[:, k], f, atol=1e-7)
    fake.intact_reference = False  # the rigid reference: the states' own passive pose
    d, dd = offsets(w0, True)[0]
    s = states0 + jac @ w0
    np.testing.assert_allclose(d, s[2:5] - s[15:18], atol=1e-15)
    np.testing.assert_allclose(dd, jac[2:5] - jac[15:18], atol=1e-15)
