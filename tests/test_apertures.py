"""Tunnels as apertures: exact signed distances (numpy and CasADi) and plans whose whole tunnel fits."""

from dataclasses import replace

import numpy as np
import pytest

from planner.planning.apertures import _ellipse_expr, ellipse_signed_distance, fits, signed_distance
from planner.planning.regions import Ellipse, Polygon

ELLIPSES = [Ellipse(np.array([1e-3, -2e-3]), np.array([1.0, 0.3]), (0.015, 0.009)),
            Ellipse(np.zeros(2), np.array([0.0, 1.0]), (0.005, 0.011))]


@pytest.mark.parametrize("e", ELLIPSES)
def test_ellipse_signed_distance_equals_a_dense_boundary_search(e):
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.uniform(-0.02, 0.02, (200, 2)), e.centre, e.centre + 3e-3 * e.axis])  # incl. the major axis
    boundary = e.boundary(np.linspace(0.0, 2 * np.pi, 100001))
    brute = np.array([np.min(np.linalg.norm(boundary - p, axis=1)) for p in pts]) * np.where(e.contains(pts, 0.0), -1, 1)
    assert np.allclose(ellipse_signed_distance(e, pts), brute, atol=5e-9)


@pytest.mark.parametrize("e", ELLIPSES)
def test_casadi_distance_equals_numpy_and_its_gradient_the_differences(e):
    import casadi as ca

    x = ca.MX.sym("x", 2)
    d = _ellipse_expr(ca, e, x)
    fn = ca.Function("d", [x], [d, ca.gradient(d, x)])
    rng = np.random.default_rng(1)
    for p in rng.uniform(-0.02, 0.02, (40, 2)):
        v, g = fn(p)
        h = 1e-7
        fd = [(ellipse_signed_distance(e, p + h * u)[0] - ellipse_signed_distance(e, p - h * u)[0]) / (2 * h) for u in np.eye(2)]
        assert float(v) == pytest.approx(ellipse_signed_distance(e, p)[0], abs=1e-9)
        assert np.allclose(np.array(g).ravel(), fd, atol=1e-6)


def test_polygon_signed_distance_by_hand():
    sq = Polygon(np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]]))
    got = signed_distance(sq, np.array([[0.005, 0.005], [0.002, 0.005], [0.013, 0.005], [0.013, 0.014]]))
    assert np.allclose(got, [-0.005, -0.002, 0.003, 0.005], atol=1e-15)


def _problem():
    from planner.app.case import load_case, points_case_path

    text = points_case_path().read_text().replace('knee = "feikes2003"', 'knee = "sancisi2017"')
    text = text.replace("semi_axes_mm = [15.0, 9.0]", "semi_axes_mm = [25.0, 16.0]")
    text = text.replace("semi_axes_mm = [11.0, 5.0]", "semi_axes_mm = [18.0, 10.0]")
    text = text.replace("tunnel_apertures = false", "tunnel_apertures = true")
    text = text.replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90:15"\ntunnel_diameter_mm = [9.0, 8.0]')
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "case.toml"
        p.write_text(text)
        return replace(load_case(p).problem, recommendation="optimum")


def test_the_whole_tunnel_fits_and_the_plan_beats_a_dense_search_of_feasible_centres():
    """With apertures the plan's tunnels (9 mm tibial, 8 mm femoral) lie in their regions and clear of
    the native footprints, and no pair of a dense grid of such centres does better."""
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    prob = replace(_problem(), robust=False)
    model = PlanModel(prob)
    res = solve_plan(prob, model)
    rt, rf = prob.tibial_region, prob.femoral_region
    assert fits(rt, res.tibial_uv, 4.5e-3, 1e-9)[0] and fits(rf, res.femoral_uv, 4.0e-3, 1e-9)[0]
    assert not fits(rt, res.tibial_uv, 4.5e-3 + 1e-4)[0] or not fits(rf, res.femoral_uv, 4.0e-3 + 1e-4)[0]  # active
    grids = []
    for region, r in ((rt, 4.5e-3), (rf, 4.0e-3)):
        lo, hi = region.base.bounding_box()
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 90), np.linspace(lo[1], hi[1], 90)), -1).reshape(-1, 2)
        grids.append(g[fits(region, g, r)])
    it, jf = (a.ravel() for a in np.meshgrid(np.arange(len(grids[0])), np.arange(len(grids[1])), indexing="ij"))
    dense = model.deviation(rt.plane.to_bone(grids[0])[it], rf.plane.to_bone(grids[1])[jf])
    assert res.deviation <= np.min(dense) + 1e-9
    assert any("tunnel's edge touches" in w for w in res.warnings)


def test_a_region_too_small_for_the_tunnel_is_a_named_failure():
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan
    from planner.planning.problem import PlanError

    prob = replace(_problem(), femoral_tunnel_diameter=15e-3)
    with pytest.raises(PlanError, match="no 15 mm tunnel fits the femoral region clear of its excluded areas"):
        solve_plan(prob, PlanModel(prob))


@pytest.mark.parametrize("text, match", [("tunnel_diameter_mm = [9.0]", "tunnel_diameter_mm"),
                                         ("tunnel_diameter_mm = [9.0, 20.0]", "must lie in \\[3, 15\\]"),
                                         ("tunnel_apertures = 1", "tunnel_apertures")])
def test_bad_tunnel_fields(tmp_path, text, match):
    from planner.app.case import CaseError, load_case, points_case_path

    p = tmp_path / "case.toml"
    p.write_text(points_case_path().read_text().replace("tunnel_apertures = false", text))
    with pytest.raises(CaseError, match=match):
        load_case(p)


def test_case_files_plan_tunnels_by_default_and_the_points_case_cannot_hold_them(tmp_path):
    """Tunnels, not points, unless a case says otherwise: the demo plans tunnels; the original method's
    case (whose areas were drawn for points) with apertures on is the named failure "no 9 mm tunnel fits"."""
    from planner.app.case import load_case, points_case_path
    from planner.planning.multistart import solve_plan
    from planner.planning.problem import PlanError

    assert load_case().problem.tunnel_apertures and not load_case(points_case_path()).problem.tunnel_apertures
    p = tmp_path / "case.toml"
    p.write_text(points_case_path().read_text().replace("tunnel_apertures = false\n", ""))
    prob = load_case(p).problem
    assert prob.tunnel_apertures and prob.tunnel_radius("femoral") == pytest.approx(4.5e-3)
    with pytest.raises(PlanError, match="no 9 mm tunnel fits the (tibial|femoral) region clear of its excluded areas"):
        solve_plan(prob)


@pytest.mark.slow
def test_polygon_base_and_exclusion_apertures_against_a_dense_search():
    """A polygon region with a polygon exclusion: the planned tunnels fit (exactly, corners included)
    and no dense-grid pair of fitting centres does better."""
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan
    from planner.planning.regions import Region

    prob = replace(_problem(), robust=False, tunnel_diameter=6e-3, femoral_tunnel_diameter=6e-3)
    rt = prob.tibial_region
    base = Polygon(np.array([[-0.022, -0.013], [0.022, -0.013], [0.022, 0.013], [-0.022, 0.013]]))
    hole = Polygon(np.array([[-0.006, -0.004], [0.008, -0.005], [0.009, 0.004], [-0.007, 0.005]]))
    prob = replace(prob, tibial_region=Region(rt.name, rt.frame, rt.plane, base, (hole,)))
    model = PlanModel(prob)
    res = solve_plan(prob, model)
    assert fits(prob.tibial_region, res.tibial_uv, 3e-3, 1e-9)[0] and fits(prob.femoral_region, res.femoral_uv, 3e-3, 1e-9)[0]
    grids = []
    for region in (prob.tibial_region, prob.femoral_region):
        lo, hi = region.base.bounding_box()
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 80), np.linspace(lo[1], hi[1], 80)), -1).reshape(-1, 2)
        grids.append(g[fits(region, g, 3e-3)])
    it, jf = (a.ravel() for a in np.meshgrid(np.arange(len(grids[0])), np.arange(len(grids[1])), indexing="ij"))
    dense = model.deviation(prob.tibial_region.plane.to_bone(grids[0])[it], prob.femoral_region.plane.to_bone(grids[1])[jf])
    assert res.deviation <= np.min(dense) + 1e-9


def test_points_mode_says_how_much_of_each_tunnel_leaves_its_region():
    from planner.app.case import load_case, points_case_path
    from planner.planning.multistart import solve_plan
    from planner.planning.summary import tunnel_outside

    prob = replace(load_case(points_case_path()).problem, robust=False)
    res = solve_plan(prob)
    frac = tunnel_outside(prob, "tibial", prob.tibial_region, res.tibial_uv)
    assert 0.2 < frac < 0.8  # the point plan sits on the excluded footprint's edge: about half its tunnel is in it
    check = next(c for c in res.checks if c.key == "tunnel_tibial")
    assert not check.passed and check.value == pytest.approx(frac) and not res.acceptable
    assert any(w.startswith(f"the 9 mm tibial tunnel leaves its region: {frac:.0%} of it") for w in res.warnings)


def _dense_best(model, prob, r, apertures, n=70):
    grids = []
    for region in (prob.tibial_region, prob.femoral_region):
        lo, hi = region.base.bounding_box()
        g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)), -1).reshape(-1, 2)
        grids.append(g[fits(region, g, r)] if apertures else g[region.contains(g)])
    it, jf = (a.ravel() for a in np.meshgrid(np.arange(len(grids[0])), np.arange(len(grids[1])), indexing="ij"))
    return float(np.min(model.deviation(prob.tibial_region.plane.to_bone(grids[0])[it],
                                        prob.femoral_region.plane.to_bone(grids[1])[jf])))


def _open_problem(apertures):
    from planner.planning.multistart import solve_plan
    from planner.planning.regions import Region

    prob = replace(_problem(), robust=False, tunnel_diameter=5e-3, femoral_tunnel_diameter=5e-3, tunnel_apertures=apertures)
    rt, rf = prob.tibial_region, prob.femoral_region
    prob = replace(prob, tibial_region=Region(rt.name, rt.frame, rt.plane, rt.base, ()),
                   femoral_region=Region(rf.name, rf.frame, rf.plane, rf.base, ()))
    return prob, solve_plan(prob)


def _check_against_dense(prob, apertures):
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    model = PlanModel(prob)
    res = solve_plan(prob, model)
    r = 2.5e-3 if apertures else 0.0
    ok = lambda reg, uv: fits(reg, uv, r, 1e-9)[0] if apertures else reg.contains(uv, 1e-9)  # noqa: E731
    assert ok(prob.tibial_region, res.tibial_uv) and ok(prob.femoral_region, res.femoral_uv)
    assert not res.solver.fallback_used
    assert res.deviation <= _dense_best(model, prob, r, apertures) + 1e-9
    return res, r


@pytest.mark.slow
@pytest.mark.parametrize("apertures", [True, False])
@pytest.mark.parametrize("hole", [False, True])
def test_non_convex_outlines_against_a_dense_search(apertures, hole):
    """An L-shaped tibial region (as a hand-drawn outline may be) whose missing quadrant holds the optimum
    of the open problem, optionally minus a U-shaped area: the plan's tunnel (or point) lies in it against
    the non-convex outline (an active constraint), IPOPT's optimum is the plan, and no dense-grid pair
    does better."""
    from planner.planning.regions import Region

    prob, free = _open_problem(apertures)
    c = free.tibial_uv - 3e-3  # the L's reflex corner: the open optimum lies in its missing quadrant
    ell = c + np.array([[-14, -9], [10, -9], [10, 0], [0, 0], [0, 9], [-14, 9]]) * 1e-3
    u = c + np.array([[-13, -8], [-10, -8], [-10, 3], [-7, 3], [-7, -8], [-4, -8], [-4, 6], [-13, 6]]) * 1e-3
    base, holes = Polygon(ell), ((Polygon(u),) if hole else ())
    assert not base.convex and not Polygon(u).convex
    rt = prob.tibial_region
    res, r = _check_against_dense(replace(prob, tibial_region=Region(rt.name, rt.frame, rt.plane, base, holes)), apertures)


@pytest.mark.parametrize("apertures", [True, False])
def test_the_nlp_constraints_of_every_piece_are_the_exact_region(apertures):
    """Each convex piece's IPOPT constraints (g <= 0), evaluated at many points, hold only where the
    independent membership (signed distances, the even-odd rule) says the tunnel (or point) may go, and
    everywhere in the piece -- for a non-convex outline, a non-convex excluded area and a clip; the pieces
    together cover the whole region."""
    import casadi as ca

    from planner.planning.apertures import constraints
    from planner.planning.nlp import region_constraints
    from planner.planning.regions import Clip, Plane, Region

    ell = np.array([[-14, -9], [10, -9], [10, 0], [0, 0], [0, 9], [-14, 9]]) * 1e-3
    u = np.array([[-13, -8], [-10, -8], [-10, 3], [-7, 3], [-7, -8], [-4, -8], [-4, 6], [-13, 6]]) * 1e-3
    region = Region("r", "tibia", Plane([0, 0, 0], [1, 0, 0], [0, 0, 1]), Polygon(ell), (Polygon(u),),
                    clips=(Clip([0.3, 1.0], 4e-3, "a rim"),))
    r = 1.5e-3 if apertures else 0.0
    x = ca.MX.sym("uv", 2)
    pts = np.random.default_rng(5).uniform([-0.016, -0.011], [0.012, 0.011], (6000, 2))
    want = fits(region, pts, r) if apertures else region.contains(pts)
    covered = np.zeros(len(pts), bool)
    for piece in region.pieces():
        g = constraints(ca, region, x, r, piece) if apertures else region_constraints(region, x, piece)
        fun = ca.Function("g", [x], [ca.vertcat(*g)])
        gv = np.array(fun.map(len(pts))(pts.T)).T
        feasible = np.all(gv <= 1e-12, axis=1)
        assert not np.any(feasible & ~want)  # sound: what IPOPT may take lies in the region
        assert np.all(feasible[want & piece.contains(pts, tol=-1e-9)])  # and nothing of the piece is lost
        covered |= feasible
    np.testing.assert_array_equal(covered, want)  # together: the whole region


@pytest.mark.slow
@pytest.mark.parametrize("apertures", [True, False])
def test_clips_against_a_dense_search(apertures):
    """A femoral region clipped 2 mm short of the open problem's optimum: the plan lies on the clip."""
    from planner.planning.regions import Clip, Region

    prob, free = _open_problem(apertures)
    rf = prob.femoral_region
    clip = Clip([0.0, -1.0], -(free.femoral_uv[1] + 2e-3 + (2.5e-3 if apertures else 0.0)), "a wall")  # v >= v_open + 2 mm
    res, r = _check_against_dense(replace(prob, femoral_region=Region(rf.name, rf.frame, rf.plane, rf.base, (), clips=(clip,))),
                                  apertures)
    assert res.femoral_uv[1] == pytest.approx(-clip.offset + r, abs=1e-6)


def test_the_nlp_constraints_of_a_convex_outline_with_an_elliptic_exclusion_are_the_exact_region():
    """A convex polygon outline (its half-planes moved in by the radius) and an excluded ellipse: the IPOPT
    constraints hold exactly where the independent membership (signed distances) lets a 2 mm tunnel go."""
    import casadi as ca

    from planner.planning.apertures import constraints
    from planner.planning.regions import Plane, Region

    pent = Polygon(np.array([[-14, -9], [10, -9], [14, 2], [0, 10], [-14, 6]]) * 1e-3)
    hole = Ellipse(np.array([-2e-3, 0.0]), np.array([1.0, 0.0]), np.array([4e-3, 2.5e-3]))
    region = Region("r", "tibia", Plane([0, 0, 0], [1, 0, 0], [0, 0, 1]), pent, (hole,))
    assert pent.convex
    r = 2e-3
    x = ca.MX.sym("uv", 2)
    pts = np.random.default_rng(7).uniform([-0.016, -0.011], [0.016, 0.012], (5000, 2))
    want = fits(region, pts, r)
    covered = np.zeros(len(pts), bool)
    for piece in region.pieces():
        fun = ca.Function("g", [x], [ca.vertcat(*constraints(ca, region, x, r, piece))])
        feasible = np.all(np.array(fun.map(len(pts))(pts.T)).T <= 1e-12, axis=1)
        assert not np.any(feasible & ~want)
        covered |= feasible
    np.testing.assert_array_equal(covered, want)
    assert want.sum() > 500 and (~want).sum() > 500


def test_the_fraction_of_a_tunnel_outside_its_region_is_the_circular_segments_area():
    """A 9 mm tunnel whose centre lies r/2 inside a straight limit of its region: the fraction reported outside is
    the circular segment's share of the disc, (acos(1/2) - sqrt(3)/4) / pi = 0.1955 (by hand; 400 evenly spread
    points estimate it within 1.5 %), half of it when the centre is on the line, none a radius inside it."""
    from planner.app.case import load_case
    from planner.planning.regions import Clip, Region
    from planner.planning.summary import tunnel_outside

    prob = load_case().problem
    r = prob.tunnel_radius("tibial")
    assert r == pytest.approx(4.5e-3)
    rt = prob.tibial_region
    base = Ellipse(np.zeros(2), np.array([1.0, 0.0]), np.array([0.05, 0.04]))
    for d, want in ((0.5 * r, (np.arccos(0.5) - np.sqrt(3.0) / 4.0) / np.pi), (0.0, 0.5), (r + 1e-6, 0.0)):
        region = Region(rt.name, rt.frame, rt.plane, base, (), clips=(Clip(np.array([1.0, 0.0]), 0.002 + d, "a limit"),))
        assert tunnel_outside(prob, "tibial", region, np.array([0.002, 0.001])) == pytest.approx(want, abs=0.015)
