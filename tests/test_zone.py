"""The near-optimal zone, the knees within landmark uncertainty and the recommendation chosen with them."""

from dataclasses import replace

import numpy as np
import pytest

from planner.app.case import load_case
from planner.graft.exact import davies_forces, solve_graft
from planner.model.kinematics import KneeMotion
from planner.planning.apertures import fits
from planner.planning.model import PlanModel
from planner.planning.multistart import solve_plan
from planner.planning.uncertainty import SAMPLES, expected_rms, perturbed_knee


@pytest.fixture(scope="module")
def demo():
    prob = load_case().problem
    return prob, solve_plan(prob)


def _exact_rms(knee, prob, t, f):
    """RMS force error of one pair by Davies on the intact motion (native mode), against the knee's own ACL."""
    motion = KneeMotion(knee)
    flex = np.asarray(prob.flexion)
    ref = davies_forces(knee, motion.poses(flex), prob.load)[0][:, 0]
    g = solve_graft(knee, t, f, flex, intact=motion)
    return float(np.sqrt(np.mean((g.graft_force - ref) ** 2)))


def test_zone_members_are_feasible_and_near_optimal_by_the_exact_path(demo):
    prob, res = demo
    z = res.zone
    assert z["pairs"] > 20 and z["bound"] == pytest.approx(z["best_rms"] + 1.0)
    rt, rf = prob.tibial_region, prob.femoral_region
    assert np.all(fits(rt, z["tibial_uv"], 4.5e-3, 1e-9)) and np.all(fits(rf, z["femoral_uv"], 4.5e-3, 1e-9))
    from planner.planning.zone import zone_and_recommendation

    model = PlanModel(prob)
    full = zone_and_recommendation(model, res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"])
    for x in full["members"][np.linspace(0, len(full["members"]) - 1, 5).astype(int)]:
        t, f = rt.plane.to_bone(x[:2]), rf.plane.to_bone(x[2:])
        assert _exact_rms(prob.knee, prob, t, f) <= z["bound"] + 1e-6
        _, broken = model.checked(t[None], f[None])
        assert not any(m[0] for m in broken.values())
    # the point optimum is the zone's best, and its RMS is what the plan reports for it
    t, f = (prob.knee.from_file_frame(res.point_optimum[k]) for k in ("tibial_insertion_tibia", "femoral_insertion_femur"))
    assert _exact_rms(prob.knee, prob, t, f) == pytest.approx(z["best_rms"], abs=1e-6)


def test_the_recommendation_keeps_every_limit_and_is_no_worse_in_expectation(demo):
    prob, res = demo
    assert res.acceptable and all(c.passed for c in res.checks)
    e = res.zone["expected"]
    assert e["samples"] == 16 and e["failed"] == 0
    assert e["recommended_rms"] <= e["optimum_rms"] + 1e-12
    # the recommendation is not the optimum here (the valley is flat enough to matter)
    assert np.linalg.norm(res.tibial_uv - res.point_optimum["tibial_uv"]) > 1e-4


def test_expected_rms_equals_the_exact_path_in_each_sampled_knee(demo):
    """The planner's expected error (native batch in each sampled knee) against Davies on each knee's own
    intact motion, knee by knee."""
    prob, res = demo
    t = np.array([prob.knee.from_file_frame(res.tibial_insertion_tibia), prob.knee.from_file_frame(res.point_optimum["tibial_insertion_tibia"])])
    f = np.array([prob.knee.from_file_frame(res.femoral_insertion_femur), prob.knee.from_file_frame(res.point_optimum["femoral_insertion_femur"])])
    got = expected_rms(prob, t, f, 1e-3, 3, seed=5)
    for s in range(3):
        knee = perturbed_knee(prob.knee, 1e-3, 5 * 7919 + s)
        for p in range(2):
            assert got["per_knee"][s, p] == pytest.approx(_exact_rms(knee, prob, t[p], f[p]), abs=1e-6)
    assert got["mean"] == pytest.approx(got["per_knee"].mean(axis=0))


def test_perturbed_knees_move_every_point_by_sigma():
    knee = load_case().problem.knee
    moves = []
    for s in range(40):
        k = perturbed_knee(knee, 1e-3, s)
        for a, b in zip(k.ligaments, knee.ligaments):
            moves += [a.femur - b.femur, a.tibia - b.tibia]
            assert a.length == pytest.approx(np.linalg.norm(a.femur - a.tibia), abs=1e-15)
        for a, b in zip(k.contacts, knee.contacts):
            moves.append(a.sphere_centre_femur - b.sphere_centre_femur)
            assert a.radius == pytest.approx(a.plane_normal_tibia @ (a.sphere_centre_femur - a.plane_point_tibia), abs=1e-15)
    moves = np.array(moves)
    assert np.std(moves) == pytest.approx(1e-3, rel=0.1) and abs(np.mean(moves)) < 2e-4
    assert perturbed_knee(knee, 1e-3, 7).ligaments[0].femur.tolist() == perturbed_knee(knee, 1e-3, 7).ligaments[0].femur.tolist()


def test_without_landmark_uncertainty_the_recommendation_is_the_zones_centre(demo):
    prob, _ = demo
    res = solve_plan(replace(prob, landmark_sigma=0.0))
    assert "expected" not in res.zone and "no landmark uncertainty" in res.zone["method"]
    from planner.planning.zone import zone_and_recommendation

    z = zone_and_recommendation(PlanModel(replace(prob, landmark_sigma=0.0)), res.point_optimum["tibial_uv"],
                                res.point_optimum["femoral_uv"])
    m = z["members"]
    near = m[int(np.argmin(np.linalg.norm(m - z["centre"], axis=1)))]  # the member nearest the zone's centre
    assert np.array_equal(z["recommended"], near) and np.allclose(np.concatenate([res.tibial_uv, res.femoral_uv]), near)
    assert np.all(np.min(m, axis=0) <= z["centre"]) and np.all(z["centre"] <= np.max(m, axis=0))
    opt = solve_plan(replace(prob, recommendation="optimum"))
    assert not opt.zone and np.allclose(opt.tibial_uv, opt.point_optimum["tibial_uv"])


@pytest.mark.slow
def test_landmark_noise_study_smoke():
    from studies.landmark_noise import run

    res = run({"cases": ["demo"], "seeds": 2})
    c = res["cases"]["demo"]
    assert len(c["rows"]) == 3 and c["noise_free_acceptable"]
    assert all(r["expected_recommended_rms_N"] <= r["expected_optimum_rms_N"] + 1e-12 for r in c["rows"])
    assert c["recommended_tibial_mm"]["max"] >= c["recommended_tibial_mm"]["median"] >= 0


def test_the_recommendation_keeps_the_force_match_threshold_the_optimum_keeps(demo):
    """With the verdict's threshold just above the point optimum's RMS error, the recommendation (by the exact
    path) keeps it too, and the plan stays ACCEPTABLE; the demo's own recommendation without the cap lies above it."""
    prob, res = demo
    best = res.zone["best_rms"]
    assert res.zone["recommended_rms"] > best + 0.05  # else the cap below would not bind
    capped = replace(prob, max_rms_force_error=best + 0.05)
    out = solve_plan(capped)
    t, f = out.tibial_insertion_tibia, out.femoral_insertion_femur
    assert _exact_rms(prob.knee, prob, t, f) <= best + 0.05 + 1e-9
    assert out.acceptable


def test_the_recommendation_is_the_admissible_pair_nearest_the_valleys_centre():
    """A hand-built valley of 11 pairs along u = 0..10 mm (equal cells), its ends deep (e = 1.00 N at u = 0,
    1.02 at 1, 1.06 at 9, 1.05 at 10), its middle shallow (1.3 N); the point optimum (the last row) at u = 10.
    Tolerance 1 N: the rim is 2.0 N, depth = rim - e + 0.001, centre = sum(depth u) / sum(depth) = 53.005 / 9.732
    = 5.4465 mm (by hand); admissible (e <= 1.05): u = 0, 1, 10 and the optimum; nearest the centre: u = 1."""
    from planner.planning.zone import choose

    x = np.zeros((12, 4))
    x[:11, 0], x[11, 0] = np.arange(11.0), 10.0
    e = np.array([1.00, 1.02] + [1.3] * 7 + [1.06, 1.05, 1.05])
    rec, centre, n_valley, n_adm = choose(x, np.ones(12), e, 1.0)
    assert centre[0] == pytest.approx(53.005 / 9.732, abs=1e-12) and np.all(centre[1:] == 0)
    assert (n_valley, n_adm, rec[0]) == (12, 4, 1.0)
    # an optimum 0.04 N better (u = 10 and the optimum at 1.01): centre 53.805 / 9.812 = 5.4836; admissible u = 0,
    # 10 and the optimum: u = 10 is nearer
    e2 = e.copy()
    e2[10:] = 1.01
    rec, centre, _, n_adm = choose(x, np.ones(12), e2, 1.0)
    assert centre[0] == pytest.approx(53.805 / 9.812, abs=1e-12) and (n_adm, rec[0]) == (3, 10.0)
    # the sampled pair at u = 10 worse (1.20 N) than the optimum there (1.05): admissibility is judged by the optimum
    # (the last row), so u = 0, 1 and the optimum; centre 51.505 / 9.582 = 5.375, nearest u = 1
    e3 = e.copy()
    e3[10] = 1.20
    rec, centre, _, n_adm = choose(x, np.ones(12), e3, 1.0)
    assert centre[0] == pytest.approx(51.505 / 9.582, abs=1e-12) and (n_adm, rec[0]) == (3, 1.0)
    # tolerance 0.1 N: the shallow middle leaves the valley (rim 1.1; depths 0.101, 0.081, 0.041, 0.051, 0.051 at
    # u = 0, 1, 9, 10, 10): centre 1.47 / 0.325 = 4.523, nearest admissible u = 1
    rec, centre, n_valley, _ = choose(x, np.ones(12), e, 0.1)
    assert centre[0] == pytest.approx(1.47 / 0.325, abs=1e-12) and (n_valley, rec[0]) == (5, 1.0)
    # the cells weigh: a cell four times larger at u = 9 pulls the centre to 2.577 / 0.448 = 5.752: u = 10 is nearer
    w = np.ones(12)
    w[9] = 4.0
    rec, centre, _, _ = choose(x, w, e, 0.1)
    assert centre[0] == pytest.approx((0.081 + 4 * 9 * 0.041 + 10 * 0.051 * 2) / (0.101 + 0.081 + 4 * 0.041 + 2 * 0.051), abs=1e-12)
    assert rec[0] == 10.0


def _segment(demo):
    """The demo's zone and the STEPS points of the segment from its first member to the valley's centre (the centre
    first), with whether each point's tunnels fit: (prob, model, centre, member, fractions, points, fit)."""
    from planner.planning.zone import STEPS, zone_and_recommendation

    prob, res = demo
    model = PlanModel(prob)
    z = zone_and_recommendation(model, res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"])
    centre, member = z["centre"], z["members"][0]
    frac = np.arange(STEPS, 0, -1) / STEPS
    pts = member + frac[:, None] * (centre - member)
    rt, rf = prob.tibial_region, prob.femoral_region
    ok = np.array([fits(rt, p[:2], prob.aperture("tibial"), 0.0)[0] and fits(rf, p[2:], prob.aperture("femoral"), 0.0)[0]
                   for p in pts])
    return prob, model, centre, member, frac, pts, ok


def test_the_recommendation_moves_from_the_chosen_pair_towards_the_centre_as_far_as_it_stays_no_worse(demo):
    """_towards_centre on the demo: the eight points of the segment from a pair to the valley's centre, their expected
    errors recomputed here in one independent call (same seed, no cache); with the bound set between them, the point
    returned is the one nearest the centre whose error is within it."""
    from planner.planning.zone import _towards_centre

    prob, model, centre, member, frac, pts, ok = _segment(demo)
    rt, rf = prob.tibial_region, prob.femoral_region
    n = prob.landmark_samples or SAMPLES[prob.mode]
    e = expected_rms(prob, rt.plane.to_bone(pts[:, :2]), rf.plane.to_bone(pts[:, 2:]), prob.landmark_sigma, n, prob.seed)["mean"]
    assert ok.sum() >= 2
    bound = float(np.median(e[ok]))  # some points within it, some not
    got, e_got, f_got = _towards_centre(model, centre, member, bound, n, {})
    first = int(np.flatnonzero(ok & (e <= bound + 1e-12))[0])
    assert f_got == pytest.approx(frac[first]) and np.allclose(got, pts[first], atol=1e-15)
    assert e_got == pytest.approx(e[first], abs=1e-9) and e_got <= bound + 1e-12
    # a bound below every point's error: the pair itself, and no expected error claimed
    got, e_got, f_got = _towards_centre(model, centre, member, float(np.min(e)) - 1.0, n, {})
    assert np.array_equal(got, member) and e_got is None and f_got == 0.0


def test_where_the_sampled_knees_fail_the_recommendation_says_so_and_is_the_zones_member_nearest_its_centre(demo, monkeypatch):
    """A sampled knee that fails (seen on lenhart2015, whose perturbed knees are not held at rest at 50 deg) leaves
    the expected error unknown: the recommendation falls back to the zone's member nearest its centre, and its method
    says why -- not "no landmark uncertainty given"."""
    import planner.planning.uncertainty as unc
    from planner.planning.zone import zone_and_recommendation

    prob, res = demo
    model = PlanModel(prob)
    real = unc.expected_rms

    def failing(problem, t, f, sigma, samples, seed, cache=None):
        out = real(problem, t, f, sigma, 2, seed, cache)
        return dict(out, mean=np.full(len(np.atleast_2d(t)), np.nan), failed=3, reason="knee 3 is not held at rest")

    monkeypatch.setattr(unc, "expected_rms", failing)
    z = zone_and_recommendation(model, res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"])
    assert "no landmark uncertainty" not in z["method"]
    assert "could not be computed (3 of" in z["method"] and "knee 3 is not held at rest" in z["method"]
    monkeypatch.setattr(unc, "expected_rms", real)
    plain = zone_and_recommendation(PlanModel(replace(prob, landmark_sigma=0.0)), res.point_optimum["tibial_uv"],
                                    res.point_optimum["femoral_uv"])
    np.testing.assert_allclose(z["recommended"], plain["recommended"], atol=1e-12)


def test_the_zone_reports_each_member_once(demo):
    """The optimum is both the local grid's centre and the appended candidate: the zone lists it once (a plan whose
    zone is the optimum alone read "2 sampled pairs ... spanning 0.0 mm")."""
    from planner.planning.zone import zone_and_recommendation

    prob, res = demo
    z = zone_and_recommendation(PlanModel(prob), res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"])
    m = z["members"]
    assert len(np.unique(np.round(m, 12), axis=0)) == len(m) == len(z["member_rms"])
    opt = np.concatenate([res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"]])
    assert np.sum(np.all(np.abs(m - opt) < 1e-12, axis=1)) == 1


def test_the_move_towards_the_centre_keeps_the_force_match_cap(demo):
    """_towards_centre with every point's expected error admissible and the force-match cap set between the points'
    RMS errors (each recomputed here by the exact path): the point returned is the one nearest the centre within the
    cap, not the centre itself."""
    from planner.planning.zone import _towards_centre

    prob, model, centre, member, frac, pts, ok = _segment(demo)
    rt, rf = prob.tibial_region, prob.femoral_region
    rms = np.array([_exact_rms(prob.knee, prob, rt.plane.to_bone(p[:2]), rf.plane.to_bone(p[2:])) if k else np.inf
                    for p, k in zip(pts, ok)])
    order = np.flatnonzero(ok)
    assert len(order) >= 2
    first = order[0]
    later = [i for i in order[1:] if rms[i] < rms[first] - 1e-3]
    assert later, "no point of the segment below the centre-most one's error: the cap would not bind"
    cap = 0.5 * (rms[first] + rms[later[0]])
    want = next(i for i in order if rms[i] <= cap)
    n = prob.landmark_samples or SAMPLES[prob.mode]
    got, _, f_got = _towards_centre(model, centre, member, np.inf, n, {}, cap)
    assert np.allclose(got, pts[want], atol=1e-15) and f_got == pytest.approx(frac[want])


def test_rms_errors_weigh_the_angles_as_the_objective_does(demo):
    """rms_errors with unequal angle weights: sqrt(sum w (F - F_ref)^2 / sum w), the forces by the exact path
    (Davies at every pose), the reference the knee's own ACL."""
    from planner.planning.problem import ObjectiveSpec
    from planner.planning.zone import rms_errors

    prob, res = demo
    w = np.linspace(0.2, 2.0, len(prob.flexion)) ** 2
    prob = replace(prob, objective=ObjectiveSpec(weights=tuple(w)))
    model = PlanModel(prob)
    rng = np.random.default_rng(8)
    x = np.hstack([res.tibial_uv + rng.uniform(-2e-3, 2e-3, (4, 2)), res.femoral_uv + rng.uniform(-2e-3, 2e-3, (4, 2))])
    motion = KneeMotion(prob.knee)
    flex = np.asarray(prob.flexion)
    ref = davies_forces(prob.knee, motion.poses(flex), prob.load)[0][:, 0]
    got = rms_errors(model, x)
    for xi, gi in zip(x, got):
        g = solve_graft(prob.knee, prob.tibial_region.plane.to_bone(xi[:2]), prob.femoral_region.plane.to_bone(xi[2:]),
                        flex, intact=motion)
        if np.isfinite(gi):
            assert gi == pytest.approx(np.sqrt(np.sum(w * (g.graft_force - ref) ** 2) / np.sum(w)), rel=1e-9)
    assert np.isfinite(got).sum() >= 2


def test_expected_rms_weighs_the_angles_as_the_objective_does(demo):
    """The expected error with unequal angle weights, knee by knee against Davies on each sampled knee's own
    intact motion: sqrt(sum w (F - F_ref)^2 / sum w)."""
    from planner.planning.problem import ObjectiveSpec

    prob, res = demo
    w = np.linspace(0.2, 2.0, len(prob.flexion)) ** 2
    prob = replace(prob, objective=ObjectiveSpec(weights=tuple(w)))
    t = prob.knee.from_file_frame(res.tibial_insertion_tibia)
    f = prob.knee.from_file_frame(res.femoral_insertion_femur)
    got = expected_rms(prob, t[None], f[None], 1e-3, 2, seed=3)
    flex = np.asarray(prob.flexion)
    for s in range(2):
        knee = perturbed_knee(prob.knee, 1e-3, 3 * 7919 + s)
        motion = KneeMotion(knee)
        ref = davies_forces(knee, motion.poses(flex), prob.load)[0][:, 0]
        g = solve_graft(knee, t, f, flex, intact=motion)
        want = np.sqrt(np.sum(w * (g.graft_force - ref) ** 2) / np.sum(w))
        assert got["per_knee"][s, 0] == pytest.approx(want, abs=1e-6)


def test_perturbed_knees_keep_each_fibres_reference_strain_and_each_concave_contact_closed():
    """lenhart2015 (55 fibres, a femoral sphere in a concave tibial sphere and a sphere on a plane): every fibre
    end and contact centre moves by sigma, each fibre keeps its reference strain at the reference pose (its slack
    length re-derived from the moved ends), and the concave contact stays closed there (R_t = r + |c - s|)."""
    import warnings

    from anatomy import load_knee
    from anatomy.geometry import SphereOnSphere

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("lenhart2015")
    moves = []
    for s in range(6):
        k = perturbed_knee(knee, 1e-3, s)
        for a, b in zip(k.fibres, knee.fibres):
            moves += [a.femur - b.femur, a.tibia - b.tibia]
            assert np.linalg.norm(a.femur - a.tibia) / a.slack_length - 1.0 == pytest.approx(b.reference_strain, abs=1e-12)
            assert (a.name, a.ligament, a.stiffness) == (b.name, b.ligament, b.stiffness)
        for a, b in zip(k.contacts, knee.contacts):
            if isinstance(b, SphereOnSphere):
                moves += [a.sphere_centre_femur - b.sphere_centre_femur, a.tibial_centre_tibia - b.tibial_centre_tibia]
                assert a.radius == b.radius
                assert a.tibial_radius == pytest.approx(a.radius + np.linalg.norm(a.sphere_centre_femur - a.tibial_centre_tibia), abs=1e-15)
    moves = np.array(moves)
    assert np.std(moves) == pytest.approx(1e-3, rel=0.05) and abs(np.mean(moves)) < 1e-4


def test_each_sampled_pair_weighs_its_two_grid_cells_areas(demo):
    """The valley's centre weighs a pair by the area it stands for: the product of its two cells' areas, each the
    square of its grid's spacing, measured here from the sampled points themselves (coarse grids, then the local
    ones around the optimum)."""
    from planner.planning.zone import sample

    prob, res = demo
    opt_t, opt_f = res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"]
    x, w = sample(PlanModel(prob), opt_t, opt_f)
    blocks = np.split(np.arange(len(w)), np.flatnonzero(np.diff(w) != 0) + 1)
    assert len(blocks) == 2  # the coarse pairs, then the local ones

    def spacing(pts):
        u = np.unique(np.round(pts[:, 0], 12))
        return float(np.min(np.diff(u)))

    for rows in blocks:
        area = spacing(x[rows, :2]) ** 2 * spacing(x[rows, 2:]) ** 2
        np.testing.assert_allclose(w[rows], area, rtol=1e-6)  # (the spacings measured to 1e-12 m)
    local = x[blocks[1]]
    assert np.min(np.linalg.norm(local[:, :2] - opt_t, axis=1)) < 1e-12  # centred on the optimum


def test_the_coarse_grid_covers_each_region_on_a_lattice_centred_on_its_box(demo):
    """Each region's coarse grid: about the asked number of centres, every one where the tunnel fits, on a square
    lattice through the outline's box centre (so a mirrored knee samples the mirrored points), and every
    tunnel-fitting point of an independent fine grid of the box within one cell diagonal of a sampled centre."""
    from planner.planning.zone import COARSE, _coarse

    prob, _ = demo
    n = COARSE[prob.mode]
    for which, region in (("tibial", prob.tibial_region), ("femoral", prob.femoral_region)):
        g, area = _coarse(prob, which, region, n)
        h = np.sqrt(area)
        lo, hi = region.base.bounding_box()
        assert 0.5 * n <= len(g) <= 2 * n
        assert np.all(fits(region, g, prob.aperture(which)))
        k = (g - 0.5 * (lo + hi)) / h
        np.testing.assert_allclose(k, np.round(k), atol=1e-9)
        fine = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60)), -1).reshape(-1, 2)
        fine = fine[fits(region, fine, prob.aperture(which))]
        gap = np.min(np.linalg.norm(fine[:, None, :] - g[None], axis=2), axis=1)
        assert len(fine) > 0 and np.max(gap) <= h * np.sqrt(2) + 1e-12


def test_expected_rms_counts_the_failed_knees_and_keeps_the_first_reason(demo, monkeypatch):
    """Two of four sampled knees fail (their errors' first lines differ): the count is 2, the reason the first
    failure's first line, and the mean is over the two knees that held (recomputed here from per_knee)."""
    import planner.planning.uncertainty as unc
    from anatomy import AclplanError

    prob, res = demo
    real, calls = unc._forces, []

    def flaky(problem, t, f, cache, s):
        calls.append(s)
        if s in (1, 3):
            raise AclplanError(f"sampled knee {s} fails\nsecond line")
        return real(problem, t, f, cache, s)

    monkeypatch.setattr(unc, "_forces", flaky)
    t = prob.knee.from_file_frame(res.tibial_insertion_tibia)[None]
    f = prob.knee.from_file_frame(res.femoral_insertion_femur)[None]
    out = unc.expected_rms(prob, t, f, prob.landmark_sigma, 4, prob.seed, {})
    assert calls == [0, 1, 2, 3] and out["failed"] == 2 and out["reason"] == "sampled knee 1 fails"
    assert np.all(np.isnan(out["per_knee"][[1, 3]])) and np.all(np.isfinite(out["per_knee"][[0, 2]]))
    assert out["mean"][0] == pytest.approx(0.5 * (out["per_knee"][0, 0] + out["per_knee"][2, 0]), rel=1e-14)


def _recommend_with(demo, monkeypatch, towards):
    """zone_and_recommendation on the demo with _towards_centre replaced by ``towards(centre, member, e_opt)``."""
    import planner.planning.zone as zone

    prob, res = demo
    monkeypatch.setattr(zone, "_towards_centre", lambda model, centre, member, e_opt, n, cache, cap=np.inf:
                        towards(centre, member, e_opt))
    return prob, zone.zone_and_recommendation(PlanModel(prob), res.point_optimum["tibial_uv"], res.point_optimum["femoral_uv"])


def test_where_no_point_towards_the_centre_is_no_worse_the_chosen_pair_and_its_own_expected_error_are_reported(demo, monkeypatch):
    """No point of the segment no worse than the optimum: the recommendation is the admissible pair nearest the centre,
    the method says so, and the expected error reported for it is that pair's own, recomputed here in a fresh call
    (the same seed and knees, no cache)."""
    prob, z = _recommend_with(demo, monkeypatch, lambda centre, member, e_opt: (member, None, 0.0))
    assert z["method"].startswith("of the ") and "sampled pairs no worse in expectation than the point optimum" in z["method"]
    rt, rf = prob.tibial_region, prob.femoral_region
    x = np.vstack([z["recommended"], np.asarray(z["recommended"])])  # one pair (twice: a 2-row call like the planner's)
    e = expected_rms(prob, rt.plane.to_bone(x[:, :2]), rf.plane.to_bone(x[:, 2:]), prob.landmark_sigma,
                     prob.landmark_samples or SAMPLES[prob.mode], prob.seed)["mean"][0]
    assert z["expected"]["mean"][1] == pytest.approx(e, abs=1e-9)
    assert z["expected"]["mean"][1] <= z["expected"]["mean"][0] + 1e-12


def test_where_the_centre_itself_is_no_worse_the_method_names_the_centre(demo, monkeypatch):
    prob, z = _recommend_with(demo, monkeypatch, lambda centre, member, e_opt: (centre, e_opt, 1.0))
    assert z["method"].startswith("the centre of the ") and np.allclose(z["recommended"], z["centre"], atol=1e-15)
    prob, z = _recommend_with(demo, monkeypatch, lambda centre, member, e_opt: (0.5 * (centre + member), e_opt, 0.5))
    assert z["method"].startswith("the point 0.5 of the way")


def test_a_centre_without_weight_is_the_last_row():
    """_nearest_centre with every weight zero (a zone of the optimum alone, whose appended row weighs nothing): the
    centre is the last row (the optimum) and so is the member returned."""
    from planner.planning.zone import _nearest_centre

    x = np.array([[0.0, 0, 0, 0], [1e-3, 0, 0, 0], [2e-3, 1e-3, 0, 0]])
    member, centre = _nearest_centre(x, np.zeros(3))
    assert np.array_equal(centre, x[-1]) and np.array_equal(member, x[-1])
    member, centre = _nearest_centre(x, np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(centre, [0.5e-3, 0, 0, 0], atol=1e-18)


def test_the_landmark_noise_studys_blocks_and_target_line():
    """block_p95: numpy's interpolated 95th percentile of each whole block of 20, by hand (0..19 -> 18.05); fewer than
    two blocks give none.  The table says the target is met overall and in how many blocks it is not."""
    import importlib

    study = importlib.import_module("studies.landmark_noise.run")
    d = list(range(20)) + [x + 100.0 for x in range(20)] + [1.0] * 5  # a partial third block is left out
    assert study.block_p95(d) == pytest.approx([18.05, 118.05]) and study.block_p95(list(range(39))) == []
    stats = lambda p95, blocks: {"median": 1.0, "p95": p95, "max": 9.0, "p95_blocks": blocks}  # noqa: E731
    case = {"seeds": 60, "noise_mm": 0.5, "frame": "scan", "expected_gain_N": None,
            "recommended_tibial_mm": stats(2.98, [3.10, 2.31, 3.49]), "recommended_femoral_mm": stats(2.1, [2.3, 1.9, 2.6]),
            "optimum_tibial_mm": stats(4.8, []), "optimum_femoral_mm": stats(4.5, [])}
    text = study.table({"target_mm": 3.0, "cases": {"p": case}})
    assert "tibial 3.10 / 2.31 / 3.49   femoral 2.30 / 1.90 / 2.60" in text
    assert "target: 95th percentile <= 3 mm: met (2.98 mm); not in 2 of 3 blocks of 20" in text
    case["recommended_tibial_mm"] = stats(2.5, [2.4, 2.3, 2.9])
    assert study.table({"target_mm": 3.0, "cases": {"p": case}}).endswith("met (2.50 mm)")
