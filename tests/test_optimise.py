import numpy as np
import pytest

from planner.app.case import footprint_plane, load_case, native_footprint_shape
from planner.graft.exact import native_insertions, solve_graft
from planner.graft.native import NativeBatch
from planner.model.kinematics import KneeMotion
from planner.planning.model import PlanModel
from planner.planning.multistart import solve_plan
from planner.planning.problem import ObjectiveSpec, PlanProblem
from planner.planning.regions import Ellipse, Polygon, Region
from planner.planning.robust import placement_error

MM = 1e-3
GRID = tuple(np.radians(np.arange(0.0, 90.0 + 1e-9, 10.0)))


def problem(knee, exclude_native=False, shapes=None, **kw):
    regions = []
    for which, semi in (("tibial", (6 * MM, 4 * MM)), ("femoral", (5 * MM, 3 * MM))):
        plane = footprint_plane(knee, which)
        ex = (native_footprint_shape(knee, which, plane),) if exclude_native else ()
        if exclude_native:
            semi = (semi[0] * 2.5, semi[1] * 2.0)
        base, exc = (Ellipse([0.0, 0.0], [1.0, 0.0], semi), ex) if shapes is None else shapes[which]
        regions.append(Region(which, "tibia" if which == "tibial" else "femur", plane, base, exc))
    kw.setdefault("flexion", GRID)
    kw.setdefault("screening_points", 30)
    kw.setdefault("robust", False)
    kw.setdefault("clinical_constraints", False)  # the optimiser against dense searches of the regions alone
    kw.setdefault("recommendation", "optimum")
    return PlanProblem(knee=knee, tibial_region=regions[0], femoral_region=regions[1], **kw)


@pytest.fixture(scope="module")
def demo():
    case = load_case()
    return case, solve_plan(case.problem)


def test_native_allowed_lands_on_native(feikes):
    res = solve_plan(problem(feikes))
    t0, f0 = native_insertions(feikes)
    assert res.deviation < 1e-10
    assert np.linalg.norm(res.tibial_insertion_tibia - t0) < 0.05 * MM
    assert np.linalg.norm(res.femoral_insertion_femur - f0) < 0.05 * MM
    np.testing.assert_allclose(res.graft.force, res.intact_force, atol=1e-3)


def test_demo_plan_respects_regions_and_beats_screening(demo):
    case, res = demo
    prob = case.problem
    assert prob.tibial_region.contains_point(res.tibial_insertion_tibia)
    assert prob.femoral_region.contains_point(res.femoral_insertion_femur)
    assert res.solver.ipopt_best <= res.screening.deviation.min()  # IPOPT itself, not the fallback
    assert res.success and not res.solver.fallback_used
    for o in res.solver.optima:
        assert prob.tibial_region.contains(o.tibial_uv, tol=1e-9) and prob.femoral_region.contains(o.femoral_uv, tol=1e-9)
    ref = res.reference_force
    j = np.sum((res.graft.force - ref) ** 2) / np.sum(ref ** 2)  # the deviation recomputed on the exact path
    assert res.deviation == pytest.approx(j, rel=1e-9)


def test_result_is_frozen_data(demo):
    _, res = demo
    with pytest.raises(AttributeError):
        res.deviation = 0.0
    with pytest.raises(ValueError):
        res.graft.force[0] = 0.0
    assert not any(type(v).__name__ in ("PlanModel", "KneeMotion", "KneeGeometry") for v in vars(res).values())


def test_same_seed_same_result(feikes):
    p = problem(feikes, exclude_native=True, seed=3)
    a, b = solve_plan(p), solve_plan(p)
    np.testing.assert_array_equal(a.tibial_insertion_tibia, b.tibial_insertion_tibia)
    np.testing.assert_array_equal(a.femoral_insertion_femur, b.femoral_insertion_femur)
    assert a.deviation == b.deviation


def test_multistart_covers_every_piece_pair(demo):
    """A start in every pair of convex pieces that holds a feasible screened pair (a tunnel that fits, the
    clinical limits kept), the best of them first."""
    case, res = demo
    pt, pf = case.problem.tibial_region.pieces(), case.problem.femoral_region.pieces()
    scr = res.screening
    ok = np.isfinite(scr.deviation)
    it, jf = scr.pair_t.astype(int), scr.pair_f.astype(int)
    held = {(i, j) for k in np.flatnonzero(ok) for i, a in enumerate(pt) if a.contains(scr.tibial_uv[it[k]], 1e-12)
            for j, b in enumerate(pf) if b.contains(scr.femoral_uv[jf[k]], 1e-12)}
    assert len(held) >= 4
    assert len(held) <= len(res.solver.optima) <= min(len(pt) * len(pf), case.problem.max_starts)


def test_placement_error_figures(demo):
    case, res = demo
    m = PlanModel(case.problem)
    pe = res.placement_error
    assert pe.worst >= pe.mean >= 0 and pe.worst >= max(pe.tibial_only_worst, pe.femoral_only_worst)
    tiny = placement_error(m, res.tibial_uv, res.femoral_uv, radius=1e-9, samples=5)
    assert tiny.mean == pytest.approx(res.deviation, rel=1e-5)
    assert placement_error(m, res.tibial_uv, res.femoral_uv, radius=4 * MM).mean > pe.mean
    if res.robust:
        assert res.robust.placement_error.mean <= pe.mean + 1e-15


# -- every objective option and region kind against an independent dense search -------------

def hand_j(force, length, lfix, ref, w, spec):
    """The objective written out again, independently of planner.planning.objective."""
    out = np.empty(len(force))
    for k in range(len(force)):
        d = force[k] - ref
        if spec.kind == "minimax":
            j = max(abs(wi * di) for wi, di in zip(w, d)) / max(abs(wi * ri) for wi, ri in zip(w, ref))
        else:
            j = sum(wi * di * di for wi, di in zip(w, d)) / sum(wi * ri * ri for wi, ri in zip(w, ref))
        j += spec.isometry_weight * sum(wi * ((li - lfix[k]) / lfix[k]) ** 2 for wi, li in zip(w, length[k])) / sum(w)
        if spec.tension_only and np.any(force[k] < 0):
            j = np.inf
        out[k] = j
    return out


def test_tension_only_rejects_a_compressed_graft_and_nothing_else():
    """Hand-made force curves: a graft carrying 0.4 N at one angle is a candidate, one pushing 0.1 N is not
    (the objective's values against hand_j, the independent one above)."""
    from planner.planning.objective import deviation_values

    ref = np.array([60.0, 50.0, 40.0])
    force = np.array([[58.0, 0.4, 41.0], [58.0, -0.1, 41.0], [0.0, 50.0, 40.0]])
    length, lfix, w = np.full((3, 3), 0.03), np.full(3, 0.03), np.ones(3)
    spec = ObjectiveSpec(tension_only=True)
    j = deviation_values(force, length - lfix[:, None], lfix, w, ref, spec)
    np.testing.assert_allclose(j, hand_j(force, length, lfix, ref, w, spec), rtol=1e-14)
    assert np.isfinite(j[0]) and j[1] == np.inf and np.isfinite(j[2])


def dense_best(p, inside_t, inside_f, n=26):
    """Best J over a dense grid of each region's bounding box, membership by the given test."""
    motion = KneeMotion(p.knee)
    poses = motion.poses(np.array(p.flexion))
    batch = NativeBatch(p.knee, poses, p.load, motion.pose(p.fixation))
    pts = []
    for region, inside in ((p.tibial_region, inside_t), (p.femoral_region, inside_f)):
        lo, hi = region.base.bounding_box()
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)), -1).reshape(-1, 2)
        pts.append(region.plane.to_bone(g[[inside(x) for x in g]]))
    it, jf = (a.ravel() for a in np.meshgrid(np.arange(len(pts[0])), np.arange(len(pts[1])), indexing="ij"))
    force, length, lfix = batch.evaluate(pts[0][it], pts[1][jf])
    from planner.graft.exact import davies_forces

    ref = davies_forces(p.knee, poses, p.load)[0][:, 0] if p.reference is None else np.array(p.reference)
    w = np.ones(len(p.flexion)) if p.objective.weights is None else np.array(p.objective.weights)
    return float(np.min(hand_j(force, length, lfix, ref, w, p.objective))), ref, w


def in_ellipse(c, a, b, tol=1e-9):
    """Closed ellipse (with a tolerance); an exclusion's boundary belongs to the region: tol < 0."""
    return lambda x: ((x[0] - c[0]) / a) ** 2 + ((x[1] - c[1]) / b) ** 2 <= 1.0 + tol


SPECS = [ObjectiveSpec(), ObjectiveSpec(kind="minimax"),
         pytest.param(ObjectiveSpec(isometry_weight=30.0), marks=pytest.mark.slow),
         pytest.param(ObjectiveSpec(tension_only=True), marks=pytest.mark.slow),
         pytest.param(ObjectiveSpec(weights=tuple([0.0] * 5 + [1.0] * 5)), marks=pytest.mark.slow)]


@pytest.mark.parametrize("spec", SPECS, ids=["least_squares", "minimax", "isometry", "tension_only", "weights"])
def test_every_objective_option_against_a_dense_search(feikes, spec):
    p = problem(feikes, exclude_native=True, objective=spec, seed=1)
    res = solve_plan(p)
    fp_t, fp_f = (native_footprint_shape(feikes, w, footprint_plane(feikes, w)) for w in ("tibial", "femoral"))
    out_t = lambda x: not in_ellipse(fp_t.centre, *fp_t.semi_axes, tol=-1e-9)(x)  # native footprints: axis-aligned here
    out_f_shape = fp_f
    inside_t = lambda x: in_ellipse((0, 0), 15 * MM, 8 * MM)(x) and out_t(x)
    inside_f = lambda x: in_ellipse((0, 0), 12.5 * MM, 6 * MM)(x) and not in_ellipse(out_f_shape.centre, *out_f_shape.semi_axes, tol=-1e-9)(x)
    best, ref, w = dense_best(p, inside_t, inside_f)
    assert res.solver.ipopt_best is not None
    assert res.solver.ipopt_best <= best * (1 + 1e-9) + 1e-12  # IPOPT's own optimum, no fallback involved
    length = (res.graft.length_change + res.graft.fixation_length)[None]
    j = hand_j(res.graft.force[None], length, np.array([res.graft.fixation_length]), ref, w, spec)[0]
    assert res.deviation == pytest.approx(j, rel=1e-9)
    assert inside_t(res.tibial_uv) and inside_f(res.femoral_uv)


@pytest.mark.slow
def test_polygon_regions_and_exclusions_against_a_dense_search(feikes):
    """Square bases (membership |u| <= a, |v| <= b by hand), a square hole in the tibial one."""
    sq = lambda a, b: Polygon(np.array([[-a, -b], [a, -b], [a, b], [-a, b]]))
    shapes = {"tibial": (sq(12 * MM, 8 * MM), (sq(5 * MM, 4 * MM),)), "femoral": (sq(9 * MM, 4 * MM), ())}
    p = problem(feikes, shapes=shapes, seed=2, flexion=tuple(np.radians(np.arange(0.0, 90.0 + 1e-9, 30.0))))
    res = solve_plan(p)
    inside_t = lambda x: abs(x[0]) <= 12 * MM + 1e-12 and abs(x[1]) <= 8 * MM + 1e-12 and not (abs(x[0]) < 5 * MM - 1e-12 and abs(x[1]) < 4 * MM - 1e-12)
    inside_f = lambda x: abs(x[0]) <= 9 * MM + 1e-12 and abs(x[1]) <= 4 * MM + 1e-12
    assert inside_t(res.tibial_uv + 0.0) and inside_f(res.femoral_uv)
    best, _, _ = dense_best(p, inside_t, inside_f)
    assert res.solver.ipopt_best <= best * (1 + 1e-9) + 1e-12


def test_reference_curve_and_weights(feikes):
    ref = tuple(np.linspace(80.0, 60.0, len(GRID)))
    w = tuple([0.0] * 5 + [1.0] * 5)
    res = solve_plan(problem(feikes, reference=ref, objective=ObjectiveSpec(weights=w)))
    f = res.graft.force
    by_hand = np.sum(np.array(w) * (f - ref) ** 2) / np.sum(np.array(w) * np.array(ref) ** 2)
    assert res.deviation == pytest.approx(by_hand, rel=1e-9)


def test_reconstructed_plan_small(feikes):
    p = problem(feikes, exclude_native=True, mode="reconstructed", max_starts=3, screening_points=12,
                flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])))
    res = solve_plan(p)
    assert p.tibial_region.contains_point(res.tibial_insertion_tibia)
    exact = solve_graft(feikes, res.tibial_insertion_tibia, res.femoral_insertion_femur, np.array(p.flexion),
                        "reconstructed")
    np.testing.assert_allclose(exact.graft_force, res.graft.force, atol=1e-9)
    assert res.deviation <= res.screening.deviation.min()
    # the graft is the knee's isometric fifth link: no slack check, whatever the force curve
    assert "slack" not in [c.key for c in res.checks] and "force_match" in [c.key for c in res.checks]


def test_equal_local_optima_keep_the_first_start():
    """Optima equal to within the tie tolerance (one optimum found twice, or a flat valley of pretension and
    fixation) give the first start's, whatever the last digits say; a clearly better one wins wherever it is."""
    from planner.planning.multistart import TIE, best_optimum
    from planner.planning.result import LocalOptimum

    def opt(j, fixation, ok=True):
        return LocalOptimum(np.zeros(2), np.zeros(2), j, ok, "Solve_Succeeded", 10, j, 80.0, fixation)

    j = 2.8336389e-3
    assert best_optimum([opt(9e-3, 0.1), opt(j, 0.48), opt(j * (1 - 0.1 * TIE), 0.25)]).fixation == 0.48
    assert best_optimum([opt(j, 0.48), opt(j * (1 - 10 * TIE), 0.25)]).fixation == 0.25
    assert best_optimum([opt(1e-3, 0.3, ok=False), opt(j, 0.48)]).fixation == 0.48
    assert best_optimum([opt(1e-3, 0.3, ok=False)]) is None


def test_the_objective_with_unequal_weights_equals_the_hand_formula_in_numpy_and_casadi():
    """Weights that are neither uniform nor 0/1 (where w and w^2 differ, and the largest reference force is not the
    largest weighted one): deviation_values and the IPOPT expressions against hand_j plus the ATT term by hand."""
    import casadi as ca

    from planner.planning.objective import deviation_values, expressions

    rng = np.random.default_rng(11)
    n, k = 6, 3
    w = np.array([0.2, 1.7, 0.6, 2.0, 0.9, 0.35])
    ref = np.array([300.0, 80.0, 60.0, 50.0, 40.0, 20.0])  # the largest force where the weight is small
    force = ref + rng.normal(0, 15, (k, n))
    length = 0.03 + rng.normal(0, 1e-3, (k, n))
    lfix = 0.03 + rng.normal(0, 5e-4, k)
    att, att_ref = 0.005 + rng.normal(0, 1e-3, (k, n)), 0.004 + rng.normal(0, 5e-4, n)
    for spec in (ObjectiveSpec(isometry_weight=30.0, att_weight=0.5, weights=tuple(w)),
                 ObjectiveSpec(kind="minimax", isometry_weight=30.0, weights=tuple(w))):
        want = hand_j(force, length, lfix, ref, w, spec)
        want = want + spec.att_weight * np.array([sum(wi * (a - b) ** 2 for wi, a, b in zip(w, att[i], att_ref))
                                                  for i in range(k)]) / sum(wi * b * b for wi, b in zip(w, att_ref))
        got = deviation_values(force, length - lfix[:, None], lfix, w, ref, spec, att, att_ref)  # dl: from fixation
        np.testing.assert_allclose(got, want, rtol=1e-13)
        obj, g, z = expressions(ca, spec, ca.DM(force.T), ca.DM(length.T), ca.DM(lfix[None]), w, ref, k, True,
                                ca.DM(att.T) if spec.att_weight else None, att_ref)
        if spec.kind == "minimax":  # the objective is the mean of the bounds z, feasible down to each pair's J
            iso = want - hand_j(force, length, lfix, ref, w, ObjectiveSpec(kind="minimax", weights=tuple(w)))
            zj = want - iso
            fn = ca.Function("f", [z], [obj, ca.vertcat(*g)])
            o, gv = fn(zj)
            assert float(o) == pytest.approx(np.mean(want), rel=1e-13) and float(ca.mmax(gv)) <= 1e-12
            assert float(ca.mmax(fn(zj - 1e-6)[1])) > 0
        else:
            assert float(ca.evalf(obj)) == pytest.approx(np.mean(want), rel=1e-13)


def test_the_drilling_disc_is_even_over_its_area_and_the_placement_error_by_hand():
    """vogel_disc: the centre first, every point within the radius, and as many points within half the radius
    as a quarter of the area holds (k / (n - 1) <= 1/4); placement_error on the demo against its definition
    evaluated here point by point: the mean and worst over both discs, and each bone alone with the other at
    the plan."""
    from planner.app.case import load_case
    from planner.planning.model import PlanModel
    from planner.planning.problem import vogel_disc
    from planner.planning.robust import placement_error

    n, r = 401, 2e-3
    d = vogel_disc(n, r)
    rho = np.linalg.norm(d, axis=1)
    assert np.allclose(d[0], 0.0) and np.max(rho) == pytest.approx(r, rel=1e-12)
    assert np.sum(rho <= 0.5 * r + 1e-15) == (n - 1) // 4 + 1
    prob = load_case().problem
    model = PlanModel(prob)
    uv_t, uv_f = np.array([-0.008, 0.004]), np.array([0.008, 0.003])
    m = 7
    pe = placement_error(model, uv_t, uv_f, radius=r, samples=m)
    disc = vogel_disc(m, r)
    rt, rf = prob.tibial_region, prob.femoral_region

    def j(a, b):
        return float(model.deviation(rt.plane.to_bone(a)[None], rf.plane.to_bone(b)[None])[0])

    both = np.array([[j(uv_t + a, uv_f + b) for b in disc] for a in disc])
    assert np.all(np.isfinite(both))
    assert pe.mean == pytest.approx(both.mean(), rel=1e-12) and pe.worst == pytest.approx(both.max(), rel=1e-12)
    assert pe.tibial_only_worst == pytest.approx(max(j(uv_t + a, uv_f) for a in disc), rel=1e-12)
    assert pe.femoral_only_worst == pytest.approx(max(j(uv_t, uv_f + b) for b in disc), rel=1e-12)


def test_when_every_local_search_fails_the_plan_is_the_best_screened_pair_and_says_so(monkeypatch):
    """IPOPT failing from every start (a stub that returns the start with a failure status): the plan falls back to
    the best screened pair, its evidence says the solver did not succeed and that the fallback was used."""
    from dataclasses import replace

    from planner.planning import nlp

    def failing(self, x0_mm, graft0=None):
        self.last_graft = {}
        return np.asarray(x0_mm, float)[:4], "Restoration_Failed", False, 3

    monkeypatch.setattr(nlp.PlanNLP, "solve", failing)
    prob = replace(load_case().problem, robust=False, recommendation="optimum")
    res = solve_plan(prob)
    scr = res.screening
    k = int(np.argmin(scr.deviation))
    assert res.solver.fallback_used and not res.solver.success and res.solver.ipopt_best is None
    assert not any(o.success for o in res.solver.optima) and len(res.solver.optima) >= 2
    np.testing.assert_allclose(res.tibial_insertion_tibia, scr.tibial_tibia[k], atol=1e-12)
    np.testing.assert_allclose(res.femoral_insertion_femur, scr.femoral_femur[k], atol=1e-12)
    assert res.deviation == pytest.approx(float(scr.deviation[k]), rel=1e-9)


def test_local_optima_worse_than_the_best_screened_pair_are_not_a_solver_success(monkeypatch):
    """A stub "IPOPT" that succeeds but ends 0.2 mm off each start (here every such point is worse than the best
    screened pair): the plan is the screened pair, and the evidence does not call the solve a success."""
    from dataclasses import replace

    from planner.planning import nlp

    def off(self, x0_mm, graft0=None):
        self.last_graft = {}
        return np.asarray(x0_mm, float)[:4] + [0.2, 0.0, 0.0, 0.0], "Solve_Succeeded", True, 3

    monkeypatch.setattr(nlp.PlanNLP, "solve", off)
    res = solve_plan(replace(load_case().problem, robust=False, recommendation="optimum"))
    k = int(np.argmin(res.screening.deviation))
    good = [o.deviation for o in res.solver.optima if o.success]
    assert good and min(good) > res.screening.deviation[k]  # the stub's points are all worse
    assert res.solver.fallback_used and not res.solver.success
    np.testing.assert_allclose(res.femoral_insertion_femur, res.screening.femoral_femur[k], atol=1e-12)


@pytest.mark.parametrize("which", ["tibial", "femoral"])
def test_a_robust_point_whose_tunnel_leaves_its_region_is_not_offered(monkeypatch, which):
    """If the robust search ends where one tunnel (either) no longer fits its region, the nominal plan is kept and the
    robust plan reports no success (IPOPT's answer replaced here by the nominal point moved 40 mm on that bone)."""
    import planner.planning.robust as robust
    from planner.planning.apertures import fits

    prob = load_case().problem
    model = PlanModel(prob)
    from dataclasses import replace

    res = solve_plan(replace(prob, robust=False, recommendation="optimum"))
    uv_t, uv_f = np.asarray(res.tibial_uv), np.asarray(res.femoral_uv)
    moved = np.concatenate([uv_t + (0.04 if which == "tibial" else 0.0), uv_f + (0.04 if which == "femoral" else 0.0)])
    region = prob.tibial_region if which == "tibial" else prob.femoral_region
    assert not fits(region, (moved[:2] if which == "tibial" else moved[2:])[None], prob.aperture(which))[0]
    monkeypatch.setattr(robust.PlanNLP, "solve", lambda self, x0: (moved / robust.MM, "Solve_Succeeded", True, 3))
    out = robust.robust_plan(model, uv_t, uv_f, placement_error(model, uv_t, uv_f))
    assert not out["success"] and not out["improved"]
    np.testing.assert_array_equal(out["tibial_uv"], uv_t)
    np.testing.assert_array_equal(out["femoral_uv"], uv_f)
