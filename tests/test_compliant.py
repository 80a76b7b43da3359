"""The compliant knee: force law, equilibrium checked independently, signs, stability, failures."""

import json
import math
import tomllib

import numpy as np
import pytest

from conftest import load_quiet, run_cli
from planner.model import fibres as law
from planner.model.closure import coordinate_twists
from planner.model.compliant import CompliantKnee
from planner.model.drawer import drawer, to_dict

DEG = np.radians([0.0, 30.0, 60.0, 90.0])


@pytest.fixture(scope="module")
def sancisi_ck():
    return CompliantKnee(load_quiet("sancisi2017"))


def test_force_law_by_hand():
    k = 5000.0
    np.testing.assert_allclose(law.force(np.array([-0.01, 0.0, 0.03, 0.06, 0.1]), k),
                               [0.0, 0.0, k * 0.03 ** 2 / 0.12, k * 0.06 ** 2 / 0.12, k * (0.1 - 0.03)])
    assert law.force(0.06, k) == pytest.approx(k * (0.06 - 0.03))  # continuous at 2 eps_l
    eps = np.linspace(-0.05, 0.15, 81)
    h = 1e-7
    np.testing.assert_allclose((law.energy(eps + h, k, 0.04) - law.energy(eps - h, k, 0.04)) / (2 * h),
                               0.04 * law.force(eps, k), atol=1e-4)  # dU/d(eps) = L0 f
    np.testing.assert_allclose((law.force(eps + h, k) - law.force(eps - h, k)) / (2 * h), law.stiffness(eps, k), atol=1e-2)


def _wrench(u, x):
    return np.concatenate([np.cross(x, u), u])


def test_equilibrium_by_an_independent_wrench_balance(sancisi_ck):
    """At a solved state the wrenches of fibres, contacts, drawer force and compression, written
    from the geometry in numpy, do no work on any free coordinate's twist, and their work on the
    flexion twist is the reported Mz."""
    ck, knee = sancisi_ck, sancisi_ck.knee
    sim = drawer(ck, DEG, [110.0])
    assert sim.ok.all()
    from planner.model.kinematics import KneeMotion

    motion = KneeMotion(knee)
    for i, theta in enumerate(DEG):
        pose = motion.pose(theta)
        c = pose.R @ np.array([0.0, 1.0, 0.0])
        s0 = ck.solve(theta, pose.coordinates, compression=10.0, comp_direction=c)
        d = s0.R @ np.array([1.0, 0.0, 0.0])
        s = ck.solve(theta, s0.q, force=110.0, direction=d, compression=10.0, comp_direction=c)
        work = _work(ck, theta, s, 110.0 * d, 10.0 * c)
        np.testing.assert_allclose(work[1:], 0.0, atol=1e-6)
        assert -work[0] == pytest.approx(-s.mz, abs=1e-6) or work[0] == pytest.approx(s.mz, abs=1e-6)
        assert sim.att[i, 0] == pytest.approx(d @ (s.load_point - s0.load_point), abs=1e-12)


def _work(ck, theta, s, drawer_force, compression):
    """The work of every wrench on the tibia (fibres, contacts, the drawer force at the origin and the
    compression) on each coordinate twist, from the geometry in numpy (the state's forces and pose)."""
    knee = ck.knee
    r, p = s.R, s.q[2:5]
    w = _wrench(drawer_force, p) + _wrench(compression, p)
    for f, force in zip(ck.fibres, s.fibre_forces):
        t = p + r @ f.tibia
        w += force * _wrench((f.femur - t) / np.linalg.norm(f.femur - t), t)
    for con, lam in zip(knee.contacts, s.contact_forces):
        n = r @ con.plane_normal_tibia
        w += lam * _wrench(-n, con.sphere_centre_femur - con.radius * n)
    return w @ coordinate_twists(theta, s.q[0], s.q[1], p, knee.reference_flexion)


def test_physical_signs_hold_at_every_converged_state(sancisi_ck):
    sim = drawer(sancisi_ck, np.radians(np.arange(0.0, 105.0, 15.0)), [0.0, 50.0, 110.0])
    ok = sim.ok
    assert ok.all()
    assert np.all(sim.fibre_forces[ok] >= 0.0) and np.all(sim.contact_forces[ok] >= 0.0)
    gaps_open = sim.liftoff[ok]
    assert np.all(sim.contact_forces[ok][gaps_open] == 0.0)  # a lifted contact carries nothing
    np.testing.assert_allclose(sim.att[:, 0], 0.0, atol=1e-9)  # no drawer, no translation
    assert np.all(np.diff(sim.att, axis=1) > 0)  # more load, more translation
    assert np.all(sim.min_eigenvalue[ok] > 0) and np.all(sim.residual[ok] < 1e-6)


def test_acl_deficient_knee_is_looser(sancisi_ck):
    knee = sancisi_ck.knee
    intact = drawer(sancisi_ck, np.radians([30.0]), [110.0])
    cut = drawer(CompliantKnee(knee, ("ACL",)), np.radians([30.0]), [110.0])
    assert cut.ok.all() and "ACL" not in cut.ligament_forces
    assert cut.att[0, 0] - intact.att[0, 0] > 3e-3


def test_states_that_fail_are_reported_not_numbers(tmp_path):
    """feikes2003's default fibres hold it at rest to 90 deg but not beyond: failures, named, null in JSON."""
    ck = CompliantKnee(load_quiet("feikes2003"))
    sim = drawer(ck, np.radians([0.0, 120.0]), [110.0])
    assert sim.ok[0, 0] and not sim.ok[1, 0] and "not held" in sim.status[1][0]
    assert np.isnan(sim.att[1, 0])
    doc = json.loads(json.dumps(to_dict(sim), allow_nan=False))
    assert doc["att_mm"][1][0] is None and doc["status"][1][0].startswith("not held")
    loose = CompliantKnee(load_quiet("sancisi2017"), ("ACL", "PCL", "MCL", "LCL"))
    assert not drawer(loose, np.radians([30.0]), [110.0]).ok.any()


@pytest.mark.slow
def test_calibration_fits_laxity_and_writes_a_knee(tmp_path):
    out = tmp_path / "cal.toml"
    r = run_cli("calibrate", "sancisi2017", "--laxity", "0:110:3", "--laxity", "30:110:6", "--laxity", "90:110:6.5",
                "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for p in doc["points"]:
        assert abs(p["residual_mm"]) < 1.0 and abs(p["residual_mm"]) < abs(p["default_att_mm"] - p["measured_att_mm"])
    # a target missed by more than 0.25 mm is said, with its figures, prominently
    assert doc["targets_met"] is False and "at 0 deg / 110 N it gives" in doc["misses"]
    assert "aclplan: warning: TARGETS MISSED" in r.stderr and "TARGETS MISSED" in out.read_text()
    # the written knee loads and its forward model gives the reported ATT
    sim = json.loads(run_cli("simulate", "--model", "compliant", "--knee", str(out), "--flexion-deg", "0,30,90",
                             "--json").stdout)
    np.testing.assert_allclose([a[0] for a in sim["att_mm"]], [p["fitted_att_mm"] for p in doc["points"]], atol=1e-6)
    assert "Calibrated by aclplan calibrate" in out.read_text()


@pytest.mark.slow
@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("stiffness_N = 5000", "stiffness_N = 0", 1), "stiffness_N"),
    (lambda t: t.replace("reference_strain = 0.0200", "reference_strain = 0.5", 1), "reference_strain"),
    (lambda t: t.replace("tibia = [4.00, -15.20, 1.00]", "tibia = [-28.24, 15.58, 5.00]", 1), "zero length"),
])
def test_bad_fibre_fields(tmp_path, edit, match):
    from anatomy.io import bundled_path

    p = tmp_path / "k.toml"
    p.write_text(edit(bundled_path("feikes2003").read_text()))
    r = run_cli("simulate", "--model", "compliant", "--knee", str(p))
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("args, match", [
    (["simulate", "--model", "compliant", "--remove", "ACLX"], "--remove ACLX"),
    (["simulate", "--remove", "ACL"], "--remove needs --model compliant"),
    (["simulate", "--model", "compliant", "--load-N", "-5"], "must not be negative"),
    (["calibrate", "sancisi2017", "--laxity", "30:-110:6", "--out", "x.toml"], "load must be positive"),
    (["calibrate", "sancisi2017", "--laxity", "150:110:6", "--out", "x.toml"], "outside the reachable range"),
    (["calibrate", "sancisi2017", "--laxity", "30:110", "--out", "x.toml"], "FLEXION_DEG:LOAD_N:ATT_MM"),
    (["calibrate", "sancisi2017", "--laxity", "30:110:5", "--laxity", "30.0:110:6", "--out", "x.toml"],
     "--laxity '30:110:5' and '30.0:110:6': two translations at the same flexion and load"),
])
def test_compliant_user_errors(tmp_path, args, match):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x.toml").exists()


def test_knee_writer_round_trip(tmp_path):
    from anatomy.writer import knee_toml

    for name in ("feikes2003", "sancisi2017"):
        knee = load_quiet(name)
        p = tmp_path / f"{name}.toml"
        p.write_text(knee_toml(knee, ["round trip"]))
        back = load_quiet(str(p))
        for a, b in zip(knee.fibres, back.fibres):
            np.testing.assert_allclose(a.femur, b.femur, atol=1e-9)
            assert a.slack_length == pytest.approx(b.slack_length, rel=1e-8)
        assert tomllib.loads(p.read_text())["schema"] == "knee/1"


def test_att_is_the_load_point_displacement_wherever_the_load_acts(sancisi_ck):
    """Moving the load point changes ATT through the moment arms, not by the offset itself: with the
    load point moved 10 mm anteriorly, the unloaded and loaded states measure the same point."""
    base = drawer(sancisi_ck, np.radians([30.0]), [110.0])
    moved = drawer(sancisi_ck, np.radians([30.0]), [110.0], load_point=np.array([0.01, 0.0, 0.0]))
    assert abs(moved.att[0, 0] - base.att[0, 0]) < 2e-3


def test_elastic_foundation_contacts(sancisi_ck):
    """With an elastic foundation the contacts are springs on the penetration: forces >= 0, equal to
    k times the penetration, and the knee is a little looser than with rigid contacts."""
    from dataclasses import replace

    knee = sancisi_ck.knee
    soft = replace(knee, compliance=replace(knee.compliance, contact_stiffness=2e5))  # 200 N/mm
    ck = CompliantKnee(soft)
    assert not ck.rigid
    sim = drawer(ck, np.radians([30.0]), [110.0])
    rigid = drawer(sancisi_ck, np.radians([30.0]), [110.0])
    assert sim.ok.all()
    assert np.all(sim.contact_forces >= 0.0)
    assert sim.att[0, 0] > rigid.att[0, 0] - 1e-4
    # the state balances by the wrenches written by hand, each contact force 200 N/mm times its penetration
    theta = math.radians(30.0)
    pose = ck.motion.pose(theta)
    c, comp = pose.R @ np.array([0.0, 1.0, 0.0]), soft.compliance.joint_compression
    s0 = ck.solve(theta, pose.coordinates, compression=comp, comp_direction=c)
    d = s0.R[:, 0]
    s = ck.solve(theta, s0.q, force=110.0, direction=d, compression=comp, comp_direction=c)
    assert s.converged and not np.any(soft.compliance.load_point_tibia)  # the drawer force at the origin
    np.testing.assert_allclose(_work(ck, theta, s, 110.0 * d, comp * c)[1:], 0.0, atol=1e-6)
    # the drawer gives these states (its batched Newton is for rigid contacts only)
    assert sim.att[0, 0] == pytest.approx(d @ (s.load_point - s0.load_point), abs=1e-9)
    np.testing.assert_allclose(sim.contact_forces[0, 0], s.contact_forces, atol=1e-6)
    for con, lam in zip(soft.contacts, s.contact_forces):
        n = s.R @ con.plane_normal_tibia
        gap = n @ (con.sphere_centre_femur - (s.q[2:5] + s.R @ con.plane_point_tibia)) - con.radius
        assert lam == pytest.approx(2e5 * max(-gap, 0.0), rel=1e-9, abs=1e-9) and lam > 1.0


def test_left_knee_compliant_in_its_own_frame(tmp_path, sancisi_ck):
    """A left knee (the same knee mirrored in its file) gives the same ATT and forces; rotation
    reads with the opposite sign in the left knee's own frame."""
    from dataclasses import replace

    from anatomy.writer import knee_toml

    left = replace(sancisi_ck.knee, side="left", mirrored=True)
    p = tmp_path / "left.toml"
    p.write_text(knee_toml(left, ["a left knee"]))
    lk = load_quiet(str(p))
    assert lk.mirrored and lk.side == "left"
    a = to_dict(drawer(CompliantKnee(lk), np.radians([0.0, 45.0]), [110.0]))
    b = to_dict(drawer(sancisi_ck, np.radians([0.0, 45.0]), [110.0]))
    np.testing.assert_allclose(np.array(a["att_mm"], float), np.array(b["att_mm"], float), atol=1e-8)
    np.testing.assert_allclose(np.array(a["rotation_deg"], float), -np.array(b["rotation_deg"], float), atol=1e-7)
    np.testing.assert_allclose(np.array(a["ligament_forces_N"]["ACL"], float), np.array(b["ligament_forces_N"]["ACL"], float),
                               atol=1e-6)


@pytest.mark.slow
def test_calibration_recovers_the_laxity_of_a_known_knee(sancisi_ck):
    """Laxity generated by the forward model of a knee with looser ACL bundles (eps_r - 0.02) is
    matched by calibrating the default knee: the fitted forward ATT within 0.1 mm of the truth."""
    from dataclasses import replace

    from planner.model.calibration import LaxityPoint, _forward, calibrate

    knee = sancisi_ck.knee
    loose = tuple(replace(f, reference_strain=f.reference_strain - 0.02,
                          slack_length=f.slack_length * (1 + f.reference_strain) / (1 + f.reference_strain - 0.02))
                  if f.ligament == "ACL" else f for f in knee.fibres)
    pts = [LaxityPoint(math.radians(d), 110.0, 0.0) for d in (0.0, 30.0, 60.0, 90.0)]
    truth = _forward(replace(knee, fibres=loose), pts)
    cal = calibrate(knee, [replace(p, att=float(a)) for p, a in zip(pts, truth)])
    assert cal.success
    np.testing.assert_allclose(cal.model_att, truth, atol=1e-4)
    assert np.max(np.abs(cal.default_att - truth)) > 2e-4  # the default knee was measurably off


def test_the_reported_stiffness_is_the_lagrangians_hessian_on_the_contacts_tangent_space(sancisi_ck):
    """State.min_eigenvalue by hand: the Hessian of the Lagrangian (CasADi's, at the state and its contact forces)
    in coordinates scaled to energy (angles in rad, translations over 50 mm), restricted to the null space of the
    closed contacts' gap Jacobian (scipy), its least eigenvalue -- under the drawer and at rest."""
    from scipy.linalg import null_space

    from planner.model.compliant import parameters

    ck, knee = sancisi_ck, sancisi_ck.knee
    from planner.model.kinematics import KneeMotion

    motion = KneeMotion(knee)
    scale = np.diag([1.0, 1.0, 0.05, 0.05, 0.05])
    for theta in np.radians([15.0, 45.0, 75.0]):
        pose = motion.pose(theta)
        c = pose.R @ np.array([0.0, 1.0, 0.0])
        s0 = ck.solve(theta, pose.coordinates, compression=10.0, comp_direction=c)
        d = s0.R @ np.array([1.0, 0.0, 0.0])
        for s, load in ((s0, {}), (ck.solve(theta, s0.q, force=110.0, direction=d, compression=10.0, comp_direction=c),
                                   {"force": 110.0, "direction": d})):
            p = parameters(knee, ck.fibres, theta, compression=10.0, comp_direction=c, **load)
            out = ck.evaluate(q=s.q, p=p, lam=s.contact_forces)
            h = scale @ np.array(out["hessian"]) @ scale
            jac = np.array(out["gap_jacobian"]).reshape(len(knee.contacts), 5)[s.contact_forces > 1e-9] @ scale
            z = null_space(jac) if len(jac) else np.eye(5)
            assert s.contact_forces.max() > 1.0 and z.shape[1] == 5 - int(np.sum(s.contact_forces > 1e-9))
            assert s.min_eigenvalue == pytest.approx(np.min(np.linalg.eigvalsh(z.T @ h @ z)), rel=1e-9)
            # the full Hessian's least eigenvalue is another number (the contacts' directions matter)
            assert abs(np.min(np.linalg.eigvalsh(h)) - s.min_eigenvalue) > 1e-6 * abs(s.min_eigenvalue)
