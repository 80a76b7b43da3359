"""The clinical limits (back wall, notch, plateau, slack graft, force match) against hand computations,
the verdict that reports them, and the named failures when no insertion keeps them."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import lateral_by_hand
from planner.app.case import demo_case_path, load_case, points_case_path
from planner.planning.apertures import fits
from planner.planning.multistart import solve_plan
from planner.planning.problem import PlanError


@pytest.fixture(scope="module")
def demo():
    case = load_case()
    return case.problem, solve_plan(replace(case.problem, robust=False))


def test_the_notch_clips_are_the_lateral_views_limits(demo):
    """A tunnel of radius r may be centred where (on the lateral view) its depth from the deep border is at
    least back wall + r, it lies at least r below Blumensaat's line, r above the floor and r short of the
    line's shallow end -- by hand; the demo's sagittal femoral plane keeps distances."""
    prob, _ = demo
    region = prob.femoral_region
    assert len(region.clips) == 4
    from planner.planning.regions import Region
    from planner.planning.shapes import Ellipse

    big = Region("big", "femur", region.plane, Ellipse([0, 0], [1, 0], (0.05, 0.05)), (), clips=region.clips)
    deep, line, n, length, height = lateral_by_hand(prob.knee)
    r = prob.tunnel_radius("femoral")
    uv = np.random.default_rng(2).uniform(-0.03, 0.03, (20000, 2))
    x = region.plane.to_bone(uv)[:, :2]
    a, h = (x - deep) @ line, (x - deep) @ n
    want = (a >= prob.back_wall + r) & (h >= r) & (h <= height - r) & (a <= length - r)
    margin = np.min(np.abs(np.column_stack([a - prob.back_wall - r, h - r, height - r - h, length - r - a])), axis=1) > 1e-9
    np.testing.assert_array_equal(fits(big, uv, r)[margin], want[margin])


def test_the_plateau_clip_is_inside_the_plateau_and_loses_at_most_its_sagitta(demo):
    from planner.planning.clinical import plateau_outline
    from planner.planning.regions import Region
    from planner.planning.shapes import Ellipse

    prob, _ = demo
    knee, region = prob.knee, prob.tibial_region
    big = Region("big", "tibia", region.plane, Ellipse([0, 0], [1, 0], (0.08, 0.08)), (), clips=region.clips)
    lm = knee.landmarks
    a, p, m, lat = (lm[k] for k in ("plateau_anterior_tibia", "plateau_posterior_tibia", "plateau_medial_tibia",
                                    "plateau_lateral_tibia"))
    c, ex, ez = 0.25 * (a + p + m + lat), 0.5 * (a - p), 0.5 * (lat - m)
    uv = np.random.default_rng(3).uniform(-0.06, 0.06, (20000, 2))
    x = region.plane.to_bone(uv) - c
    q = (x @ ex / (ex @ ex)) ** 2 + (x @ ez / (ez @ ez)) ** 2  # < 1 inside the plateau's ellipse (by hand)
    inside = big.contains(uv)
    assert not np.any(inside & (q > 1.0 + 1e-9))  # conservative
    sagitta = np.linalg.norm(ex) * (1 - np.cos(np.pi / len(plateau_outline(knee))))
    well_inside = np.sqrt(q) < np.cos(np.pi / len(plateau_outline(knee))) - 1e-9  # the inscribed polygon holds this
    assert np.all(inside[well_inside]) and sagitta < 0.2e-3


def test_the_demo_verdict_and_its_numbers_by_hand(demo):
    prob, res = demo
    assert res.acceptable
    checks = {c.key: c for c in res.checks}
    assert list(checks) == ["roof", "back_wall", "tunnel_tibial", "tunnel_femoral", "slack", "force_match"]
    deep, line, _, _, _ = lateral_by_hand(prob.knee)
    f = prob.knee.from_file_frame(res.femoral_insertion_femur)
    assert checks["back_wall"].value == pytest.approx((f[:2] - deep) @ line - prob.tunnel_radius("femoral"), abs=1e-12)
    assert checks["slack"].value == pytest.approx(max(0.0, -np.min(res.graft.length_change)), abs=1e-15)
    rms = np.sqrt(np.mean((res.graft.force - res.reference_force) ** 2))
    assert checks["force_match"].value == pytest.approx(rms, rel=1e-12)
    for c in res.checks:
        assert c.passed
    assert checks["tunnel_tibial"].value == 0.0 and checks["tunnel_femoral"].value == 0.0  # wholly inside: 0 %
    # each check's limit is the case's own figure (SI; 0 % of a tunnel may lie outside its region)
    assert [checks[k].limit for k in ("roof", "back_wall", "slack", "force_match")] == [
        prob.roof_clearance, prob.back_wall, prob.max_shortening, prob.max_rms_force_error]
    assert checks["tunnel_tibial"].limit == 0.0 and checks["tunnel_femoral"].limit == 0.0
    assert res.clinical["required_roof_clearance_mm"] == pytest.approx(prob.roof_clearance * 1e3, abs=1e-12)
    assert res.clinical["required_back_wall_mm"] == pytest.approx(prob.back_wall * 1e3, abs=1e-12) == 2.0
    assert res.clinical["roof_clearance_mm"] == pytest.approx(checks["roof"].value * 1e3, abs=1e-9)
    assert res.clinical["back_wall_mm"] == pytest.approx(checks["back_wall"].value * 1e3, abs=1e-9)
    # the texts say what the numbers mean, in mm (a passing check reads as a clearance, not a breach)
    assert f"the graft clears the roof by {checks['roof'].value * 1e3:.2f} mm at 0 deg" in checks["roof"].text
    assert checks["roof"].value > 0 and "(required" not in checks["roof"].text
    assert (f"{checks['back_wall'].value * 1e3:.2f} mm of bone behind the {2e3 * prob.tunnel_radius('femoral'):g} mm "
            f"tunnel's edge (at least {prob.back_wall * 1e3:g} mm)") in checks["back_wall"].text


def test_the_points_case_is_not_acceptable_and_says_why_in_order():
    res = solve_plan(replace(load_case(points_case_path()).problem, robust=False))
    assert not res.acceptable
    failed = [c.key for c in res.checks if not c.passed]
    assert failed == ["roof", "back_wall", "tunnel_tibial", "tunnel_femoral", "slack"]  # ranked
    roof, wall = (next(c for c in res.checks if c.key == k) for k in ("roof", "back_wall"))
    assert roof.value < -5e-3  # the original method's plan impinges
    assert f"comes {-roof.value * 1e3:.2f} mm into Blumensaat's line (the roof)" in roof.text
    assert 0 < wall.value < 2e-3 and f"{wall.value * 1e3:.2f} mm of bone behind" in wall.text and "(at least 2 mm)" in wall.text
    assert res.warnings[:len(failed)] == tuple(c.text for c in res.checks if not c.passed)  # reasons first
    assert not any("rigid model" in c.text for c in res.checks)  # the model's diagnostics are not reasons
    assert any("rigid model" in d for d in res.diagnostics)


def _case(tmp_path, edits):
    text = demo_case_path().read_text()
    for a, b in edits:
        assert a in text
        text = text.replace(a, b)
    p = tmp_path / "c.toml"
    p.write_text(text)
    return load_case(p).problem


FEMORAL_DEEP = ("semi_axes_mm = [16.0, 13.0]", "semi_axes_mm = [7.0, 10.0]")  # a femoral area behind the notch
TIBIAL_ANTERIOR = ("centre_mm = [0.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [20.0, 14.0]",
                   "centre_mm = [20.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [6.0, 6.0]")  # anterior of the native


@pytest.mark.parametrize("edits, match", [
    ([FEMORAL_DEEP, ("centre_mm = [0.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [7.0, 10.0]",
                     "centre_mm = [-14.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [7.0, 10.0]")],
     "no 9 mm tunnel fits the femoral region within the bone: the notch's back wall \\(2 mm rim\\) leaves no room"),
    ([TIBIAL_ANTERIOR], "no screened insertion pair keeps the 9 mm graft clear of the roof at 0 deg"),
])
def test_a_case_no_insertion_can_satisfy_names_the_limit(tmp_path, edits, match):
    with pytest.raises(PlanError, match=match):
        solve_plan(replace(_case(tmp_path, edits), robust=False))


def test_the_shortening_limit_that_empties_the_set_is_named(demo):
    from planner.planning.model import PlanModel
    from planner.planning.multistart import empty_set_message, screen

    prob, _ = demo
    model = PlanModel(prob)
    scr = screen(model)
    scr["broken"] = dict(scr["broken"], shortening=np.ones(len(scr["deviation"]), bool))
    least = np.min(scr["shortening"][scr["feasible_before_limits"] & ~scr["broken"]["roof"]]) * 1e3
    assert empty_set_message(model, scr) == ("no screened insertion pair clear of the roof keeps the graft from shortening "
                                            f"by more than 1 mm from fixation (max_shortening_mm; it would go slack): the "
                                            f"least is {least:.2f} mm")


def test_clinical_constraints_off_reproduce_the_original_method(tmp_path):
    """Without the limits the plan is the original method's (regions only), and the verdict still checks."""
    prob = _case(tmp_path, [("load_N = 110.0", "load_N = 110.0\nclinical_constraints = false")])
    assert not prob.tibial_region.clips and not prob.femoral_region.clips
    res = solve_plan(replace(prob, robust=False))
    on = solve_plan(replace(load_case().problem, robust=False))
    assert res.deviation <= on.deviation + 1e-12 and len(res.checks) == len(on.checks)


def test_the_shortening_limit_by_hand_in_numpy_and_in_ipopts_expressions(demo):
    """Native mode: the most a graft shortens from fixation over the grid, by hand from the intact poses
    (|R t + p - f| at each angle minus at fixation), against Limits.shortening / violations and the IPOPT
    constraint g = -(L - L_fix) - max_shortening <= 0, on pairs that shorten by less and by more than the limit."""
    import casadi as ca

    from planner.planning.model import PlanModel

    prob, res = demo
    model = PlanModel(prob)
    rt, rf = prob.tibial_region, prob.femoral_region
    rng = np.random.default_rng(2)
    t = rt.plane.to_bone(res.tibial_uv + rng.uniform(-6e-3, 6e-3, (40, 2)))
    f = rf.plane.to_bone(res.femoral_uv + rng.uniform(-6e-3, 6e-3, (40, 2)))
    lengths = np.array([[np.linalg.norm(p.tibia2femur(ti) - fi) for p in model.poses] for ti, fi in zip(t, f)])
    lfix = np.array([np.linalg.norm(model.fix_pose.tibia2femur(ti) - fi) for ti, fi in zip(t, f)])
    short = np.maximum(0.0, -np.min(lengths - lfix[:, None], axis=1))
    _, dl, lf, _, _ = model.forces(t, f)
    np.testing.assert_allclose(lf, lfix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.limits.shortening(dl), short, rtol=0, atol=1e-12)
    limit = float(np.median(short[short > 0]))  # some pairs on each side of it
    lim = model.limits  # this model's own: its limit set between the pairs
    lim.max_short = limit
    broken = lim.violations(t, f, dl)["shortening"]
    assert broken.any() and (~broken).any()
    np.testing.assert_array_equal(broken, short > limit + 1e-9)
    for i in range(len(t)):
        g = lim.expressions(ca, ca.DM(t[i]), ca.DM(f[i]), ca.DM(lengths[i][:, None]), ca.DM(lfix[i]))[-1]
        assert (float(ca.mmax(ca.evalf(g))) <= 1e-12) == (short[i] <= limit + 1e-12)


def test_the_verdicts_slack_and_force_match_checks_by_hand():
    """Compliant mode's slack check counts the angles where the graft carries under 1 N while the intact ACL
    carries over 10 N (not either); the force match is the weighted RMS error, with weights that are not uniform."""
    from types import SimpleNamespace

    from planner.planning.verdict import _force, _slack

    ref = np.array([5.0, 50.0, 80.0, 2.0, 30.0])
    force = np.array([0.5, 0.2, 60.0, 0.1, 31.0])  # slack where the ACL carries little (0, 3) and where it matters (1)
    w = np.array([0.5, 2.0, 1.0, 1.5, 0.25])
    prob = SimpleNamespace(mode="compliant", max_rms_force_error=10.0)
    model = SimpleNamespace(problem=prob, reference=ref, flexion=np.radians([0, 20, 40, 60, 80]), weights=w)
    curve = SimpleNamespace(force=force, length_change=None, message="")
    slack = _slack(model, curve)
    assert not slack.passed and slack.value == 1.0 and "at 1 of 5 angles (20-20 deg)" in slack.text
    rms = np.sqrt(sum(wi * (a - b) ** 2 for wi, a, b in zip(w, force, ref)) / sum(w))
    fm = _force(model, curve)
    assert fm.value == pytest.approx(rms, rel=1e-14) and fm.passed == (rms <= 10.0)
    assert not _slack(model, SimpleNamespace(force=np.maximum(force, 1.5), length_change=None, message="")).value


def test_a_tunnel_through_the_back_wall_is_named_with_its_breach(demo):
    """A femoral centre 1 mm beyond the notch's deep border (on the lateral view): the 9 mm tunnel breaks
    through by 1 mm plus its half-width along Blumensaat's line (the region plane's axes projected, by hand)."""
    from types import SimpleNamespace

    from planner.planning.verdict import _back_wall

    prob, _ = demo
    deep, line, n, _, height = lateral_by_hand(prob.knee)
    f2 = deep - 0.001 * line + 0.3 * height * n
    f = np.array([f2[0], f2[1], prob.knee.landmarks["notch_floor_femur"][2]])
    plane, r = prob.femoral_region.plane, prob.tunnel_radius("femoral")
    half = r * np.hypot(line @ plane.e_u[:2], line @ plane.e_v[:2])
    check = _back_wall(SimpleNamespace(problem=prob), f)
    assert not check.passed and check.value == pytest.approx(-0.001 - half, abs=1e-12)
    assert f"the tunnel breaks through the notch's deep border by {(0.001 + half) * 1e3:.2f} mm" in check.text


def test_the_back_wall_of_a_tunnel_on_a_tilted_wall_by_a_walk_round_its_rim(demo):
    """A femoral region plane tilted 30 deg out of the sagittal plane: the tunnel's rim (a circle in that plane)
    seen on the lateral view reaches less far along Blumensaat's line than its radius; the bone left behind it is
    the centre's depth minus the rim's farthest reach towards the deep end, found here by walking the rim."""
    from types import SimpleNamespace

    from planner.planning.clinical import back_wall

    prob, _ = demo
    deep, line, n, _, height = lateral_by_hand(prob.knee)
    c2 = deep + 0.008 * line + 0.4 * height * n
    x = np.array([c2[0], c2[1], prob.knee.landmarks["notch_floor_femur"][2]])
    a = np.radians(30.0)
    e_u = np.array([line[0] * np.cos(a), line[1] * np.cos(a), np.sin(a)])  # tilted out of the lateral view
    e_v = np.array([n[0], n[1], 0.0])
    r = 4.5e-3
    phi = np.linspace(0.0, 2 * np.pi, 200001)
    rim = x + r * (np.cos(phi)[:, None] * e_u + np.sin(phi)[:, None] * e_v)
    reach = np.max((x[:2] - rim[:, :2]) @ line)  # the rim's farthest point towards the deep end, along the line
    assert reach < r * 0.9
    got = back_wall(prob.knee, SimpleNamespace(e_u=e_u, e_v=e_v), x, r)
    assert got == pytest.approx((x[:2] - deep) @ line - reach, abs=1e-9)


def test_the_compliant_slack_check_by_hand():
    """Compliant mode: the graft is slack where it carries less than 1 N while the intact ACL carries more than 10 N.
    Reference 5 / 12 / 30 / 10 N, graft 0.5 / 0.9 / 1.0 / 0 N at 0 / 30 / 60 / 90 deg: slack at 30 deg only (1.0 N is
    not below 1 N; 10 N is not more than 10 N; at 0 deg the ACL carries 5 N).  Reconstructed mode has no such check."""
    from types import SimpleNamespace

    from planner.planning.verdict import _slack

    model = SimpleNamespace(problem=SimpleNamespace(mode="compliant"), reference=np.array([5.0, 12.0, 30.0, 10.0]),
                            flexion=np.radians([0.0, 30.0, 60.0, 90.0]))
    curve = SimpleNamespace(force=np.array([0.5, 0.9, 1.0, 0.0]), length_change=None)
    c = _slack(model, curve)
    assert not c.passed and c.value == 1.0 and c.unit == "angles"
    assert "at 1 of 4 angles (30-30 deg) where the intact ACL carries more than 10 N" in c.text
    assert _slack(model, SimpleNamespace(force=np.array([1.0, 1.0, 1.0, 0.0]), length_change=None)).passed
    model.problem.mode = "reconstructed"
    assert _slack(model, curve) is None
