"""What the independent check of the compliant model found (issue: a measured knee, section 5)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import load_quiet
from planner.model.compliant import CompliantKnee


def test_an_equilibrium_is_accepted_by_its_residual_not_by_ipopts_status():
    knee = load_quiet("sancisi2017")
    ck = CompliantKnee(knee)
    from planner.model.kinematics import KneeMotion

    pose = KneeMotion(knee).pose(math.radians(30.0))
    kw = dict(point=(0.0, 0.0, 0.0), compression=10.0, comp_direction=pose.R[:, 1])
    good = ck.solve(math.radians(30.0), pose.coordinates, **kw)
    assert good.converged and good.residual < 1e-9

    class Stuck:  # IPOPT at the same solution, stopping with a failure status
        def __init__(self, real):
            self.real = real

        def __call__(self, **a):
            return self.real(**a)

        def stats(self):
            return dict(self.real.stats(), success=False, return_status="Search_Direction_Becomes_Too_Small")

    ck.solver = Stuck(ck.solver)
    again = ck.solve(math.radians(30.0), good.q, **kw)
    assert again.converged and again.status == "Search_Direction_Becomes_Too_Small" and again.residual < 1e-9
    np.testing.assert_allclose(again.q, good.q, atol=1e-9)
    far = ck.solve(math.radians(30.0), good.q + [0.0, 0.0, 0.0, 0.0, 0.0], force=0.0, **kw)
    assert far.converged


def test_a_calibration_that_misses_its_targets_says_so_with_the_figures():
    from planner.model.calibration import Calibration, LaxityPoint

    pts = (LaxityPoint(math.radians(30.0), 110.0, 5.0e-3), LaxityPoint(math.radians(90.0), 110.0, 5.5e-3))
    cal = Calibration(None, pts, np.array([4.66e-3, 3.91e-3]), np.zeros(2), {}, 1.0, True, "Solve_Succeeded", 10,
                      ("ok", "ok"))
    assert cal.failure() is None
    why = cal.misses()
    assert why.startswith("the fitted reference strains miss the laxity targets by more than 0.25 mm")
    assert "at 30 deg / 110 N it gives 4.66 mm against the measured 5.00 mm (-0.34 mm)" in why
    assert "at 90 deg / 110 N it gives 3.91 mm against the measured 5.50 mm (-1.59 mm)" in why
    held = replace(cal, model_att=np.array([5.1e-3, np.nan]), forward_status=("ok", "not held at rest: the tibia slides"))
    assert held.failure() == "at 90 deg / 110 N the refitted knee fails (not held at rest: the tibia slides) (IPOPT: Solve_Succeeded)"
    assert replace(cal, model_att=np.array([5.1e-3, 5.4e-3])).misses() is None
    assert replace(cal, success=False, status="Infeasible_Problem_Detected").failure() == "IPOPT found no fit (Infeasible_Problem_Detected)"


def test_reexpressing_a_knee_at_another_reference_flexion_changes_no_force():
    """The same knee with its tibia frame laid on the femur frame at 40 deg instead of 0 (every tibial
    point and the drawer's direction and point carried into that frame by hand): the same Davies forces
    at every flexion, and the same compliant drawer."""
    from anatomy import Ligament, SphereOnPlane
    from planner.model.kinematics import KneeMotion
    from planner.model.mechanism import DrawerLoad
    from planner.model.simulate import simulate

    knee = load_quiet("feikes2003")
    ref = math.radians(40.0)
    pose = KneeMotion(knee).pose(ref)
    r, p = pose.R, pose.p  # old tibia frame -> femur frame at 40 deg = the new tibia frame
    to_new = lambda x: p + r @ np.asarray(x)  # noqa: E731
    ligs = tuple(Ligament(lig.name, lig.femur, to_new(lig.tibia), lig.length) for lig in knee.ligaments)
    cons = tuple(SphereOnPlane(c.name, c.sphere_centre_femur, to_new(c.plane_point_tibia), r @ c.plane_normal_tibia, c.radius)
                 for c in knee.contacts)
    moved = replace(knee, name="moved", reference_flexion=ref, ligaments=ligs, contacts=cons, fibres=())
    grid = np.radians([0.0, 20.0, 45.0, 70.0, 90.0])
    a = simulate(knee, grid, DrawerLoad())
    # the same physical poses in the moved knee's flexion: R' = R(theta) r^T = Rz(-(theta' - ref)) Rx Ry, whose
    # Z angle is atan2(-R'01, R'11) (by hand)
    motion = KneeMotion(knee)
    rot = [motion.pose(th).R @ r.T for th in grid]
    grid_b = np.array([ref - math.atan2(-m[0, 1], m[1, 1]) for m in rot])
    b = simulate(moved, grid_b, DrawerLoad(point_tibia=tuple(p), direction_tibia=tuple(r @ [1.0, 0.0, 0.0])))
    np.testing.assert_allclose(b.forces, a.forces, atol=1e-6)
    assert np.abs(grid_b - grid).max() > 1e-3  # the two flexion angles differ: not a trivial re-labelling


def test_the_fixation_systems_jacobian_equals_central_differences():
    """compliant_batch's fixation equations (q, lambda, L0 with "graft force = pretension"): its hand-written
    Jacobian, the d/dL0 column included, against central differences of its residual."""
    from planner.graft.compliant_batch import CompliantBatch
    from planner.graft.exact import native_insertions
    from planner.model import compliant_kkt as kkt

    knee = load_quiet("sancisi2017")
    batch = CompliantBatch(knee, np.radians([0.0, 30.0]), math.radians(30.0))
    t, f = native_insertions(knee)
    t, f = np.array([t, t + 1e-3]), np.array([f, f - 1e-3])
    captured = {}
    real = kkt.newton

    def spy(fun, z0, scale, **kw):
        captured["fun"], captured["z0"] = fun, z0
        return real(fun, z0, scale, **kw)

    kkt.newton = spy
    try:
        batch._fixation(t, f, np.full(2, 171e3), np.full(2, 90.0))
    finally:
        kkt.newton = real
    fun, z = captured["fun"], captured["z0"].copy()
    idx = np.arange(len(z))
    _, jac, _ = fun(z, idx)
    for k in range(z.shape[1]):
        h = 1e-7 * max(1.0, abs(z[0, k]))
        zp, zm = z.copy(), z.copy()
        zp[:, k] += h
        zm[:, k] -= h
        fd = (fun(zp, idx)[0] - fun(zm, idx)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], fd, rtol=1e-5, atol=1e-5 * max(1.0, np.abs(fd).max()))


def test_state_sizes_follow_the_contacts():
    from planner.graft.compliant_functions import state_sizes

    assert state_sizes(2) == (13, 14) and state_sizes(3) == (14, 16) and state_sizes(4) == (15, 18)


def test_the_compliant_json_gives_every_states_pose_and_strand_so_anyone_can_recompute_it(capsys):
    """From the document alone: each fibre's length is |f - (p + R t)| at the state's pose (knee file frame),
    and its force the Blankevoort law at that length (k and L0 from the knee file)."""
    import json

    from planner.app.cli import main

    assert main(["simulate", "--model", "compliant", "--knee", "sancisi2017", "--flexion-deg", "0,30,60", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    knee = load_quiet("sancisi2017")
    for i in range(3):
        pose = d["pose"][i][0]
        r, p = np.array(pose["R"]), np.array(pose["p_mm"]) * 1e-3
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-10)
        for fb in knee.fibres:
            length = np.linalg.norm(fb.femur - (p + r @ fb.tibia))
            assert d["fibre_lengths_mm"][fb.name][i][0] == pytest.approx(length * 1e3, abs=1e-6)
            eps = length / fb.slack_length - 1.0
            want = 0.0 if eps < 0 else fb.stiffness * eps ** 2 / 0.12 if eps <= 0.06 else fb.stiffness * (eps - 0.03)
            assert d["fibre_forces_N"][fb.name][i][0] == pytest.approx(want, abs=1e-6)
