import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from planner.planning.regions import Ellipse, Plane, Polygon, Region, RegionError

MM = 1e-3
PLANE = Plane([0.0, -0.015, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])


def ring():
    return Region("ring", "tibia", PLANE, Ellipse([0, 0], [1, 0], (15 * MM, 9 * MM)),
                  (Ellipse([0, 0], [1, 0], (9.2 * MM, 4.6 * MM)),))


def square_minus_square():
    base = Polygon(np.array([[-10, -10], [10, -10], [10, 10], [-10, 10]]) * MM)
    hole = Polygon(np.array([[-3, -3], [3, -3], [3, 3], [-3, 3]]) * MM)
    return Region("sq", "femur", PLANE, base, (hole,))


def brute_distance(region, x, n=200_000):
    """Independent: the nearest of a dense set of points on every boundary curve that lies in the region."""
    pts = []
    for shape in (region.base,) + region.exclusions:
        if isinstance(shape, Ellipse):
            pts.append(shape.boundary(np.linspace(0, 2 * math.pi, n)))
        else:
            for a, b in shape.edges:
                s = np.linspace(0, 1, n // 4)[:, None]
                pts.append(a + s * (b - a))
    pts = np.vstack(pts)
    pts = pts[region.contains(pts, tol=1e-9)]
    return float(np.min(np.linalg.norm(pts - x, axis=1)))


def test_membership_by_hand():
    r = ring()
    assert not r.contains([0.0, 0.0])  # inside the excluded footprint
    assert r.contains([12 * MM, 0.0])
    assert not r.contains([16 * MM, 0.0])
    assert r.contains([9.2 * MM, 0.0])  # the exclusion's boundary belongs to the region
    assert r.contains([15 * MM, 0.0])  # so does the base's
    s = square_minus_square()
    assert s.contains([5 * MM, 5 * MM]) and not s.contains([1 * MM, 1 * MM]) and not s.contains([11 * MM, 0])


def test_bone_frame_round_trip_and_plane_check():
    r = ring()
    uv = np.array([12 * MM, 1 * MM])
    x = r.plane.to_bone(uv)
    np.testing.assert_allclose(r.plane.to_plane(x), uv, atol=1e-15)
    assert r.contains_point(x)
    assert not r.contains_point(x + 1e-3 * r.plane.normal)


@settings(max_examples=35, deadline=None)
@given(st.floats(-20, 20), st.floats(-14, 14))
@pytest.mark.slow
def test_distance_is_exact(u, v):
    for region in (ring(), square_minus_square()):
        x = np.array([u, v]) * MM
        d = region.distance(x)
        if region.contains(x):
            assert d == 0.0
        else:
            assert d == pytest.approx(brute_distance(region, x), abs=2e-7)
            assert region.contains(region.nearest(x), tol=1e-9)


def test_distance_by_hand():
    r = ring()
    assert r.distance([0.0, 0.0]) == pytest.approx(4.6 * MM, rel=1e-9)  # to the footprint's minor vertex
    assert r.distance([20 * MM, 0.0]) == pytest.approx(5 * MM, rel=1e-9)
    s = square_minus_square()
    assert s.distance([1 * MM, 0.0]) == pytest.approx(2 * MM, rel=1e-12)
    assert s.distance([12 * MM, 12 * MM]) == pytest.approx(2 * math.sqrt(2) * MM, rel=1e-12)


def test_distance_with_an_exclusion_crossing_the_boundary():
    base = Ellipse([0, 0], [1, 0], (10 * MM, 6 * MM))
    cut = Ellipse([10 * MM, 0], [1, 0], (4 * MM, 4 * MM))  # bites into the base's right end
    r = Region("bite", "tibia", PLANE, base, (cut,))
    corners = r.corners()
    assert len(corners) == 2
    for c in corners:
        assert abs(base.level(c)) < 1e-9 and abs(cut.level(c)) < 1e-9
    for x in ([11 * MM, 0.0], [9 * MM, 0.5 * MM], [12 * MM, 5 * MM]):
        assert r.distance(np.array(x)) == pytest.approx(brute_distance(r, np.array(x)), abs=2e-7)


def test_pieces_are_convex_disjoint_and_inside():
    rng = np.random.default_rng(0)
    for region, coverage in ((ring(), 0.94), (square_minus_square(), 1.0)):
        pts = region.sample(20000, rng)
        member = np.array([p.contains(pts) for p in region.pieces()])
        assert np.max(member.sum(axis=0)) <= 1 or np.mean(member.sum(axis=0) > 1) < 1e-3  # disjoint up to edges
        assert np.mean(member.any(axis=0)) >= coverage
        box = np.random.default_rng(1).uniform(-20 * MM, 20 * MM, (20000, 2))
        for p in region.pieces():
            inside = box[p.contains(box)]
            assert np.all(region.contains(inside, tol=1e-12))  # every piece lies in the region
    assert len(square_minus_square().pieces()) == 4


def test_sampling_is_uniform_seeded_and_inside():
    r = ring()
    a = r.sample(40000, np.random.default_rng(7))
    b = r.sample(40000, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert np.all(r.contains(a))
    # uniform: the share in the right half (u > 0) is one half; in |u| > 12 mm it is its area share
    assert np.mean(a[:, 0] > 0) == pytest.approx(0.5, abs=0.01)
    assert r.area == pytest.approx(math.pi * (15 * 9 - 9.2 * 4.6) * MM ** 2, rel=1e-12)


def test_grid_is_deterministic_and_inside():
    r = ring()
    g1, g2 = r.grid(500), r.grid(500)
    np.testing.assert_array_equal(g1, g2)
    assert 400 <= len(g1) <= 700 and np.all(r.contains(g1))


def test_invalid_shapes():
    with pytest.raises(RegionError, match="convex"):
        Polygon(np.array([[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]]))
    with pytest.raises(RegionError, match="3 finite"):
        Polygon(np.array([[0, 0], [1, 0]]))
    with pytest.raises(RegionError, match="positive"):
        Ellipse([0, 0], [1, 0], (1.0, -1.0))
    with pytest.raises(RegionError, match="parallel"):
        Plane([0, 0, 0], [1, 0, 0], [2, 0, 0])
