from dataclasses import replace

import numpy as np
import pytest

from planner.app.case import footprint_plane, load_case, native_footprint_shape
from planner.graft.exact import native_insertions, solve_graft
from planner.plan.multistart import ObjectiveSpec, PlanProblem, placement_error, solve_plan
from planner.plan.regions import Ellipse, Region

MM = 1e-3


def problem(knee, exclude_native=False, **kw):
    regions = []
    for which, semi in (("tibial", (6 * MM, 4 * MM)), ("femoral", (5 * MM, 3 * MM))):
        plane = footprint_plane(knee, which)
        ex = (native_footprint_shape(knee, which, plane),) if exclude_native else ()
        if exclude_native:
            semi = (semi[0] * 2.5, semi[1] * 2.0)
        regions.append(Region(which, "tibia" if which == "tibial" else "femur", plane,
                              Ellipse([0.0, 0.0], [1.0, 0.0], semi), ex))
    kw.setdefault("flexion", tuple(np.radians(np.arange(0.0, 90.0 + 1e-9, 10.0))))
    kw.setdefault("screening_points", 30)
    kw.setdefault("robust", False)
    return PlanProblem(knee=knee, tibial_region=regions[0], femoral_region=regions[1], **kw)


@pytest.fixture(scope="module")
def demo():
    case = load_case()
    return case, solve_plan(case.problem)


def test_native_allowed_lands_on_native(feikes):
    res = solve_plan(problem(feikes))
    t0, f0 = native_insertions(feikes)
    assert res.deviation < 1e-10
    assert np.linalg.norm(res.tibial_insertion - t0) < 0.05 * MM
    assert np.linalg.norm(res.femoral_insertion - f0) < 0.05 * MM
    np.testing.assert_allclose(res.graft.graft_force, res.model.intact_force, atol=1e-3)


def test_demo_plan_respects_regions_and_beats_screening(demo):
    case, res = demo
    prob = case.problem
    assert prob.tibial_region.contains_point(res.tibial_insertion)
    assert prob.femoral_region.contains_point(res.femoral_insertion)
    finite = res.screening["deviation"][np.isfinite(res.screening["deviation"])]
    assert res.deviation <= finite.min()
    assert res.success
    # every local optimum lies in its regions too
    for o in res.optima:
        assert prob.tibial_region.contains(o.tibial_uv, tol=1e-9) and prob.femoral_region.contains(o.femoral_uv, tol=1e-9)
    # the reported deviation is the objective recomputed on the exact path
    ref = res.model.reference
    j = np.sum((res.graft.graft_force - ref) ** 2) / np.sum(ref ** 2)
    assert res.deviation == pytest.approx(j, rel=1e-9)


def test_same_seed_same_result(feikes):
    p = problem(feikes, exclude_native=True, seed=3)
    a, b = solve_plan(p), solve_plan(p)
    np.testing.assert_array_equal(a.tibial_insertion, b.tibial_insertion)
    np.testing.assert_array_equal(a.femoral_insertion, b.femoral_insertion)
    assert a.deviation == b.deviation


def test_multistart_covers_every_piece_pair(demo):
    case, res = demo
    n_t, n_f = len(case.problem.tibial_region.pieces()), len(case.problem.femoral_region.pieces())
    assert len(res.optima) == min(n_t * n_f, case.problem.max_starts)


def test_placement_error_figures(demo):
    case, res = demo
    m = res.model
    uv_t = case.problem.tibial_region.plane.to_plane(res.tibial_insertion)
    uv_f = case.problem.femoral_region.plane.to_plane(res.femoral_insertion)
    pe = res.placement_error
    assert pe["worst"] >= pe["mean"] >= 0 and pe["worst"] >= max(pe["tibial_only_worst"], pe["femoral_only_worst"])
    tiny = placement_error(m, uv_t, uv_f, radius=1e-9, samples=5)
    assert tiny["mean"] == pytest.approx(res.deviation, rel=1e-5)
    # a larger error disc degrades the plan more
    assert placement_error(m, uv_t, uv_f, radius=4 * MM)["mean"] > pe["mean"]
    if res.robust:
        assert res.robust["placement_error"]["mean"] <= pe["mean"] + 1e-15


def test_tension_only_and_isometry_options(feikes):
    base = problem(feikes, exclude_native=True)
    plain = solve_plan(base)
    iso = solve_plan(replace(base, objective=ObjectiveSpec(isometry_weight=50.0)))
    rms = lambda r: float(np.sqrt(np.mean(r.graft.length_change ** 2)))
    assert rms(iso) < rms(plain)
    tens = solve_plan(replace(base, objective=ObjectiveSpec(tension_only=True)))
    assert np.all(tens.graft.graft_force >= -1e-6)


def test_minimax_objective(feikes):
    res = solve_plan(problem(feikes, exclude_native=True, objective=ObjectiveSpec(kind="minimax")))
    ref = res.model.reference
    by_hand = np.max(np.abs(res.graft.graft_force - ref)) / np.max(np.abs(ref))
    assert res.deviation == pytest.approx(by_hand, rel=1e-9)
    finite = res.screening["deviation"][np.isfinite(res.screening["deviation"])]
    assert res.deviation <= finite.min()


def test_reference_curve_and_weights(feikes):
    grid = np.radians(np.arange(0.0, 90.0 + 1e-9, 10.0))
    ref = tuple(np.linspace(80.0, 60.0, len(grid)))
    w = tuple([0.0] * 5 + [1.0] * 5)
    res = solve_plan(problem(feikes, reference=ref, objective=ObjectiveSpec(weights=w)))
    f = res.graft.graft_force
    by_hand = np.sum(np.array(w) * (f - ref) ** 2) / np.sum(np.array(w) * np.array(ref) ** 2)
    assert res.deviation == pytest.approx(by_hand, rel=1e-9)


def test_reconstructed_plan_small(feikes):
    p = problem(feikes, exclude_native=True, mode="reconstructed", max_starts=3, screening_points=12,
                flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])))
    res = solve_plan(p)
    assert p.tibial_region.contains_point(res.tibial_insertion)
    exact = solve_graft(feikes, res.tibial_insertion, res.femoral_insertion, np.array(p.flexion), "reconstructed",
                        intact=res.model.intact)
    np.testing.assert_allclose(exact.graft_force, res.graft.graft_force, atol=1e-9)
    finite = res.screening["deviation"][np.isfinite(res.screening["deviation"])]
    assert res.deviation <= finite.min()
