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
    with pytest.raises(RegionError, match=r"edge 2-3 meets edge 4-1 near \(u, v\) = \(1.00, 1.00\) mm"):  # a bow tie
        Polygon(np.array([[0, 0], [2, 0], [0, 2], [2, 2]]) * MM)
    with pytest.raises(RegionError, match="3 finite"):
        Polygon(np.array([[0, 0], [1, 0]]))
    with pytest.raises(RegionError, match="positive"):
        Ellipse([0, 0], [1, 0], (1.0, -1.0))
    with pytest.raises(RegionError, match="parallel"):
        Plane([0, 0, 0], [1, 0, 0], [2, 0, 0])


def jittered_ellipse(seed, n=40, jitter=0.5 * MM):
    """An outline drawn by hand: an ellipse's points, each moved by up to ``jitter`` (seldom convex)."""
    rng = np.random.default_rng(seed)
    phi = 2 * math.pi * np.arange(n) / n
    r = 1.0 + rng.uniform(-1, 1, n) * jitter / (12 * MM)
    return np.column_stack([16 * MM * r * np.cos(phi), 10 * MM * r * np.sin(phi)])


L_SHAPE = np.array([[0, 0], [20, 0], [20, 8], [8, 8], [8, 20], [0, 20]]) * MM


@pytest.mark.parametrize("outline", [L_SHAPE] + [jittered_ellipse(s) for s in range(4)])
def test_non_convex_polygons_against_an_independent_point_in_polygon(outline):
    from matplotlib.path import Path

    poly = Polygon(outline)
    assert not poly.convex
    lo, hi = poly.bounding_box()
    g = np.random.default_rng(3).uniform(lo - 2 * MM, hi + 2 * MM, (20000, 2))
    want = Path(outline).contains_points(g)
    np.testing.assert_array_equal(poly.contains(g), want)
    # the convex parts tile it: convex, areas add up, every inside point in exactly one part
    assert all(p.convex for p in poly.parts) and len(poly.parts) >= 2
    assert sum(p.area for p in poly.parts) == pytest.approx(poly.area, rel=1e-12)
    counts = sum(p.contains(g, tol=-1e-12).astype(int) for p in poly.parts)
    assert np.all(counts[want & (poly.signed_distance(g) < -1e-9)] == 1) and np.all(counts[~want] == 0)
    # signed distance: minus the distance to the nearest of a dense set of outline points inside
    edge = np.vstack([a + np.linspace(0, 1, 400)[:, None] * (b - a) for a, b in poly.edges])
    brute = np.min(np.linalg.norm(g[:300, None] - edge[None], axis=2), axis=1) * np.where(want[:300], -1, 1)
    np.testing.assert_allclose(poly.signed_distance(g[:300]), brute, atol=0.02 * MM)


def test_a_region_on_a_non_convex_outline():
    r = Region("L", "tibia", PLANE, Polygon(L_SHAPE), (Ellipse([4 * MM, 4 * MM], [1, 0], (2 * MM, 1.5 * MM)),))
    g = r.grid(800)
    assert len(g) > 500 and np.all(r.contains(g))
    assert not r.contains([15 * MM, 15 * MM]) and r.contains([15 * MM, 4 * MM]) and not r.contains([4 * MM, 4 * MM])
    pieces = r.pieces()
    for x in g[::7]:  # every region point lies in a convex piece, and no piece leaves the region
        assert any(p.contains(x, tol=1e-12) for p in pieces)
    for p in pieces:
        lo, hi = p.base.bounding_box()
        s = np.random.default_rng(1).uniform(lo, hi, (4000, 2))
        assert np.all(r.contains(s[p.contains(s, tol=-1e-12)], tol=1e-9))
    x = np.array([15 * MM, 15 * MM])  # nearest point: the reflex corner region
    assert r.distance(x) == pytest.approx(brute_distance(r, x), abs=1e-6)


def test_clips_cut_the_region():
    from planner.planning.regions import Clip

    r = Region("ring-clipped", "tibia", PLANE, ring().base, ring().exclusions, clips=(Clip([0.0, 1.0], 5 * MM, "roof"),))
    assert r.contains([12 * MM, 0.0]) and not r.contains([0.0, 7 * MM]) and r.contains([0.0, -7 * MM])
    g = r.grid(400)
    assert np.all(g[:, 1] <= 5 * MM + 1e-15)
    x = np.array([0.0, 8 * MM])  # above the clip line, inside the base: nearest on the line y = 5 mm
    assert r.nearest(x)[1] == pytest.approx(5 * MM, abs=1e-12)
    assert all(np.all(p.normals[:1] @ [0, 1] >= 0.999) for p in r.pieces())  # every piece carries the clip


def _inside_polygon(p, v):
    """Ray casting (an independent point-in-polygon test)."""
    inside = False
    for k in range(len(v)):
        (x1, y1), (x2, y2) = v[k - 1], v[k]
        if (y1 > p[1]) != (y2 > p[1]) and p[0] < x1 + (p[1] - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def test_ear_clipping_cuts_random_star_shaped_outlines_into_triangles_that_tile_them():
    """Random simple outlines (star-shaped, 12-20 vertices with radii from 0.2 to 1, many reflex corners): the
    triangles are counter-clockwise, their areas sum to the outline's (shoelace) and each lies inside it (its
    centroid and the midpoints of its edges, by ray casting)."""
    from planner.planning.shapes import triangulate

    rng = np.random.default_rng(4)
    for _ in range(30):
        n = int(rng.integers(12, 21))
        phi = np.sort(rng.uniform(0, 2 * np.pi, n))
        v = np.column_stack([np.cos(phi), np.sin(phi)]) * rng.uniform(0.2, 1.0, n)[:, None]
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        tris = triangulate(v)
        assert len(tris) == n - 2
        tri_area = [0.5 * ((v[b] - v[a])[0] * (v[c] - v[a])[1] - (v[b] - v[a])[1] * (v[c] - v[a])[0]) for a, b, c in tris]
        assert min(tri_area) > 0 and sum(tri_area) == pytest.approx(area, rel=1e-12)
        for a, b, c in tris:
            for p in ((v[a] + v[b] + v[c]) / 3, 0.5 * (v[a] + v[b]) * 0.999 + 0.001 * v[c],
                      0.5 * (v[b] + v[c]) * 0.999 + 0.001 * v[a], 0.5 * (v[c] + v[a]) * 0.999 + 0.001 * v[b]):
                assert _inside_polygon(p, v)


def test_an_outline_whose_edges_overlap_along_a_line_is_refused_as_crossing_itself():
    """Edge 4-5 runs back along edge 1-2 from beyond its end (overlapping its last mm): no proper crossing of
    the two, only a collinear overlap, found first; named as the outline crossing itself."""
    spike = (np.array([[0.0, 0.0], [4.0, 0.0], [6.0, 1.0], [5.0, 0.0], [3.0, 0.0], [0.0, 2.0]]) + [10.0, 5.0]) * 1e-3
    with pytest.raises(RegionError, match="the outline crosses itself: edge 1-2 meets edge 4-5"):
        Polygon(spike)


def test_a_plane_normalises_its_axes_and_makes_them_orthogonal():
    p = Plane(np.zeros(3), np.array([2.0, 0.0, 0.0]), np.array([1.0, 3.0, 0.0]))
    np.testing.assert_allclose(p.e_u, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(p.e_v, [0.0, 1.0, 0.0], atol=1e-15)


def test_corners_of_a_circle_bitten_by_a_square_and_of_two_crossing_squares_by_hand():
    """A 10 mm circle whose right end a square [8, 12] x [-3, 3] mm bites off: the square's vertices and the two points
    where its top and bottom edges cross the circle, (sqrt(91), +-3) mm (its left edge, x = 8, meets the circle at
    y = +-6, outside the square).  Two squares [-10, 10]^2 and [5, 15] x [-2, 2]: their vertices and (10, +-2)."""
    sq = Polygon(np.array([[8, -3], [12, -3], [12, 3], [8, 3]]) * MM)
    r = Region("bite", "tibia", PLANE, Ellipse([0, 0], [1, 0], (10 * MM, 10 * MM)), (sq,))
    got = r.corners()
    meet = got[~np.any(np.all(np.isclose(got[:, None], sq.vertices[None], atol=1e-12), axis=2), axis=1)]
    assert len(got) == 6 and len(meet) == 2
    np.testing.assert_allclose(sorted(meet.tolist(), key=lambda p: p[1]), [[math.sqrt(91) * MM, -3 * MM],
                                                                            [math.sqrt(91) * MM, 3 * MM]], atol=1e-9)
    bar = Polygon(np.array([[5, -2], [15, -2], [15, 2], [5, 2]]) * MM)
    s = Region("sq", "femur", PLANE, Polygon(np.array([[-10, -10], [10, -10], [10, 10], [-10, 10]]) * MM), (bar,))
    got = s.corners()
    assert len(got) == 10
    np.testing.assert_allclose(sorted(got[-2:].tolist(), key=lambda p: p[1]), [[10 * MM, -2 * MM], [10 * MM, 2 * MM]],
                               atol=1e-15)
