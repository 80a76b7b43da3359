"""Roof impingement in full extension (Howell's criterion on the lateral view), against a hand
computation on a knee whose roof and graft are laid by hand."""

import numpy as np
import pytest

from conftest import load_quiet
from planner.planning.clinical import roof_clearance


@pytest.fixture(scope="module")
def knee():
    from dataclasses import replace

    k = load_quiet("feikes2003")
    lm = {"blumensaat_deep_femur": np.array([-0.030, 0.020, 0.005]), "blumensaat_shallow_femur": np.array([0.0, 0.0, 0.005]),
          "notch_floor_femur": np.array([-0.040, 0.0, 0.005])}
    return replace(k, landmarks={**k.landmarks, **lm})


def test_roof_clearance_by_hand(knee):
    """Roof from (-30, 20) to (0, 0) mm: direction (3, -2)/sqrt(13), the floor side below it.  A graft
    parallel to the roof 5 mm below it, radius 2 mm: clearance 3 mm; tilted up through the roof's
    anterior end: -2 mm (the axis touches the line there, minus the radius)."""
    d = np.array([3.0, -2.0, 0.0]) / np.sqrt(13.0)
    below = np.array([-2.0, -3.0, 0.0]) / np.sqrt(13.0)  # unit normal towards the floor
    f = np.array([-0.030, 0.020, 0.0]) + 0.005 * below
    t = f + 0.05 * d
    assert roof_clearance(knee, t, f, 0.002) == pytest.approx(0.003, abs=1e-12)
    t_up = np.array([0.010, -0.010 * 2 / 3, 0.0])  # on the roof line, beyond its anterior end
    assert roof_clearance(knee, t_up, f, 0.002) == pytest.approx(-0.002, abs=1e-5)
    # Z (the lateral-view projection) does not matter
    assert roof_clearance(knee, t + [0, 0, 0.01], f - [0, 0, 0.01], 0.002) == pytest.approx(0.003, abs=1e-12)


def test_more_anterior_tibial_tunnels_come_closer_to_the_roof():
    from planner.graft.exact import native_insertions
    from planner.model.kinematics import KneeMotion

    k = load_quiet("sancisi2017")
    t, f = native_insertions(k)
    pose = KneeMotion(k).pose(0.0)
    c = [roof_clearance(k, pose.tibia2femur(t + [dx, 0.0, 0.0]), f, 4.5e-3) for dx in (0.0, 5e-3, 10e-3, 15e-3)]
    assert c[0] > 0 > c[3] and np.all(np.diff(c) < 0)


def test_the_roof_is_a_constraint_of_the_plan_and_a_check_of_its_verdict():
    """Required clearance c + 1 mm (c: the plan's clearance when nothing is required): the new plan keeps
    it (the constraint is active); without the clinical constraints the same requirement fails the check."""
    from dataclasses import replace

    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    prob = replace(load_case().problem, robust=False, recommendation="optimum")  # the optimum: where the limit binds
    res = solve_plan(replace(prob, roof_clearance=-0.05))
    c = res.clinical["roof_clearance_mm"]
    assert c is not None and res.clinical["native_roof_clearance_mm"] is not None
    assert next(k for k in res.checks if k.key == "roof").passed
    need = (c + 1.0) * 1e-3
    res2 = solve_plan(replace(prob, roof_clearance=need))
    assert res2.clinical["roof_clearance_mm"] >= need * 1e3 - 1e-6 and next(k for k in res2.checks if k.key == "roof").passed
    assert res2.clinical["roof_clearance_mm"] == pytest.approx(need * 1e3, abs=1e-4)  # active
    assert res2.clinical["required_roof_clearance_mm"] == pytest.approx(need * 1e3, abs=1e-12) and need > 0
    res3 = solve_plan(replace(prob, roof_clearance=need, clinical_constraints=False))
    roof = next(k for k in res3.checks if k.key == "roof")
    assert not roof.passed and roof.text.startswith("roof impingement") and not res3.acceptable
    # res2's plan (clear of the roof by `need`) judged against 1 mm more: clear, but not enough, and says so
    from planner.planning.model import PlanModel
    from planner.planning.verdict import _roof

    more = PlanModel(replace(prob, roof_clearance=need + 1e-3))
    t2, f2 = (r.plane.to_bone(uv)[None] for r, uv in ((prob.tibial_region, res2.tibial_uv), (prob.femoral_region, res2.femoral_uv)))
    check = _roof(more, t2, f2)
    assert need > 0 and not check.passed and check.value == pytest.approx(need, abs=1e-7)
    assert check.text.endswith(f"clears the roof by {need * 1e3:.2f} mm at 0 deg (required {(need + 1e-3) * 1e3:g} mm)")


def test_howell_counts_only_the_graft_under_the_anterior_half_of_the_roof(knee):
    """Roof from (-30, 20) to (0, 0) mm (length 36.06 mm).  A graft rising away from the roof towards the
    tibia: from 1 mm below the line at its deep end to 9 mm below it 10 mm beyond its shallow end.  Under
    the anterior half (from 18.03 mm along the line) the least height is where the half begins:
    1 + 8 * 18.03 / 46.06 = 4.13 mm; minus a 2 mm radius: 2.13 mm (by hand; the part under the posterior
    half, nearer the roof, does not count)."""
    d = np.array([3.0, -2.0, 0.0]) / np.sqrt(13.0)
    below = np.array([-2.0, -3.0, 0.0]) / np.sqrt(13.0)
    deep = np.array([-0.030, 0.020, 0.0])
    length = 0.001 * np.sqrt(13.0) * 10.0
    f = deep + 0.001 * below
    t = deep + (length + 0.010) * d + 0.009 * below
    want = 0.001 + 0.008 * (0.5 * length) / (length + 0.010) - 0.002
    assert roof_clearance(knee, t, f, 0.002) == pytest.approx(want, abs=1e-12)
    # the same by a dense walk along the graft (an independent computation)
    s = np.linspace(0.0, 1.0, 200001)[:, None]

    def walked(t, f):
        """The least height of the graft's axis under the anterior half, by a dense walk along it, minus 2 mm."""
        axis = f + s * (t - f)
        along, height = (axis - deep) @ d, (axis - deep) @ below
        return np.min(height[along >= 0.5 * length]) - 0.002

    assert roof_clearance(knee, t, f, 0.002) == pytest.approx(walked(t, f), abs=1e-7)
    # the femoral end 30 mm behind the roof's deep end: the axis meets the half's start past its own middle
    # (s = (18.03 + 30) / (46.06 + 30) = 0.63); by hand 1 + 8 s - 2 mm, and by the walk
    f2 = deep - 0.030 * d + 0.001 * below
    s_half = (0.5 * length + 0.030) / (length + 0.040)
    assert 0.5 < s_half < 1.0
    assert roof_clearance(knee, t, f2, 0.002) == pytest.approx(0.001 + 0.008 * s_half - 0.002, abs=1e-12)
    assert roof_clearance(knee, t, f2, 0.002) == pytest.approx(walked(t, f2), abs=1e-7)
    # the whole graft under the anterior half, its femoral end nearest the roof (25 mm along, 1 mm below; the
    # tibial end 40 mm along, 6 mm below): the femoral end decides, 1 - 2 = -1 mm, and by the walk
    f3, t3 = deep + 0.025 * d + 0.001 * below, deep + 0.040 * d + 0.006 * below
    assert roof_clearance(knee, t3, f3, 0.002) == pytest.approx(-0.001, abs=1e-12)
    assert roof_clearance(knee, t3, f3, 0.002) == pytest.approx(walked(t3, f3), abs=1e-9)
    # the optimisers' smooth form: each of the three candidate heights at least radius + requirement (CasADi rows);
    # the worst row is the requirement less the walked clearance, whichever candidate decides (f2: the crossing,
    # f3: the femoral end, f: the crossing at the half's start)
    import casadi as ca

    from planner.planning.clinical import CasadiNamespace, LateralView

    view = LateralView(knee)
    for tt, ff in ((t, f), (t, f2), (t3, f3)):
        rows = [0.002 + 0.001 - float(h) for h in view.roof_candidates(ca.DM(tt), ca.DM(ff), CasadiNamespace(ca))]
        assert max(rows) == pytest.approx(0.001 - walked(tt, ff), abs=1e-7)


def test_the_roof_constraint_in_casadi_equals_numpy():
    import casadi as ca

    from planner.planning.clinical import CasadiNamespace, LateralView

    k = load_quiet("feikes2003")
    view = LateralView(k)
    rng = np.random.default_rng(4)
    xt, xf = ca.MX.sym("t", 3), ca.MX.sym("f", 3)
    fn = ca.Function("roof", [xt, xf], [view.roof_clearance(xt, xf, 0.0045, CasadiNamespace(ca))])
    for _ in range(300):
        t = np.array([0.0, -0.015, 0.0]) + rng.uniform(-0.03, 0.03, 3)
        f = np.array([-0.028, 0.013, 0.005]) + rng.uniform(-0.015, 0.015, 3)
        c = view.roof_clearance(t[None], f[None], 0.0045)[0]
        got = float(fn(t, f))
        assert got == pytest.approx(c, abs=1e-12) if np.isfinite(c) else got > 100.0
