"""Fibres over an ellipsoid fixed in the tibia (planner.model.ellipsoid_wrap): the path against an independent
discretised shortest path (IPOPT), its derivatives against differences, continuity where wrapping begins,
invariance under a rigid motion, the element model in numbers and in CasADi expressions, and the batch."""

import numpy as np
import pytest

from planner.model import ellipsoid_kernels as ek
from planner.model import ellipsoid_wrap as ew
from planner.model.backend import NUMPY, casadi_ops
from planner.model.elements import EllipsoidLink, evaluate, groups_numpy, groups_symbolic, rotation

MED_LIG = np.array([30.0, 18.0, 12.0]) * 1e-3  # lenhart2015's Med_Lig_r semi-axes
MED_LIGP = np.array([25.0, 5.4, 5.3]) * 1e-3  # and Med_LigP_r's, long and thin


def _cases():
    """(a, b, semi) in mm -> m: gentle and deep wraps over both ellipsoids, oblique ones, ends near the tips."""
    rows = [((5, 25, 0), (-8, -25, 4), MED_LIG), ((20, 22, 3), (-15, -24, -2), MED_LIG), ((0, 30, 10), (2, -30, 12), MED_LIG),
            ((-25, 15, 8), (25, -20, 9), MED_LIG), ((10, 8, 1), (-12, -9, 2), MED_LIGP), ((18, 6, -3), (-20, -7, 2), MED_LIGP),
            ((2, 10, 3), (-3, -10, 4), MED_LIGP), ((28, 0, 10), (-28, 0, 9), MED_LIG)]
    return [(np.array(a) * 1e-3, np.array(b) * 1e-3, s) for a, b, s in rows]


def _polyline(a, b, semi, n=160):
    """An independent shortest path: n vertices constrained outside the ellipsoid (sum (x / s)^2 >= 1),
    minimising the discrete energy sum |d|^2 with IPOPT; its length (chords: a little below the true one)."""
    import casadi as ca

    k = 1e3  # mm
    x = ca.SX.sym("x", 3, n)
    pts = ca.horzcat(ca.DM(a * k), x, ca.DM(b * k))
    seg = [pts[:, i + 1] - pts[:, i] for i in range(n + 1)]
    g = ca.vertcat(*[ca.sumsqr(x[:, i] / ca.DM(semi * k)) for i in range(n)])
    solver = ca.nlpsol("poly", "ipopt", {"x": ca.vec(x), "f": sum(ca.sumsqr(d) for d in seg), "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    t = np.linspace(0, 1, n + 2)[1:-1, None]
    x0 = ((1 - t) * a + t * b) / semi
    x0 *= np.maximum(1.0, 1.05 / np.linalg.norm(x0, axis=1))[:, None]
    sol = solver(x0=(x0 * semi * k).T.ravel(order="F"), lbg=1.0, ubg=np.inf)
    assert solver.stats()["success"]
    length = sum(ca.sqrt(ca.sumsqr(d)) for d in seg)
    return float(ca.Function("L", [x], [length])(ca.reshape(sol["x"], 3, n))) / k


def test_the_path_is_the_shortest_path_outside_the_ellipsoid():
    """Where the segment passes through the ellipsoid the path is never shorter than the independent shortest
    path (less its chords' error) and longer by micrometres: measured 0.01-0.08 um on the gentle wraps, 1.7-18 um
    on the deeper ones (5 mm around; the least planar path is not quite the surface's geodesic, and it is
    the path OpenSim takes); a segment clear of it, or an end inside it, is the straight line."""
    excess = []
    for a, b, s in _cases():
        length = ew.path_lengths(a, b, s)[0]
        straight = np.linalg.norm(a - b)
        assert length > straight + 1e-6  # every case wraps
        poly = _polyline(a, b, s)
        excess.append(length - poly)
    excess = np.array(excess) * 1e3
    print("least planar path - discretised shortest path [mm]:", np.round(excess, 5))
    assert excess.min() > -2e-4 and excess.max() < 0.025
    assert np.sort(excess)[3] < 1e-3  # the gentler half within a micrometre
    clear = (np.array([40e-3, 25e-3, 0.0]), np.array([-40e-3, 25e-3, 0.0]), MED_LIG)
    inside = (np.array([0.0, 0.0, 0.0]), np.array([0.0, 40e-3, 0.0]), MED_LIG)
    for a, b, s in (clear, inside):
        assert ew.path_lengths(a, b, s)[0] == pytest.approx(np.linalg.norm(a - b), abs=1e-15)


def test_the_paths_derivatives_equal_differences():
    """path_terms' gradient and Hessian (CasADi's derivatives at the settled plane, by the implicit function theorem) against
    central differences of the lengths alone (numbers, the full iteration)."""
    e = 1e-7
    for a, b, s in _cases()[:6]:
        length, g, h = ew.path_terms(a, b, s, hessian=True)
        assert length[0] == pytest.approx(ew.path_lengths(a, b, s)[0], abs=1e-14)
        gd = [(ew.path_lengths(a, b + e * u, s)[0] - ew.path_lengths(a, b - e * u, s)[0]) / (2 * e) for u in np.eye(3)]
        hd = np.array([(ew.path_terms(a, b + e * u, s)[1][0] - ew.path_terms(a, b - e * u, s)[1][0]) / (2 * e) for u in np.eye(3)])
        np.testing.assert_allclose(g[0], gd, atol=1e-7)
        np.testing.assert_allclose(h[0], hd, atol=2e-5 * np.abs(h[0]).max())
        np.testing.assert_allclose(h[0], h[0].T, atol=1e-9 * np.abs(h[0]).max())
        # nearly a taut string's unit vector (exactly one for a geodesic; the least planar path: measured <= 1.6e-4 here)
        assert np.linalg.norm(g[0]) == pytest.approx(1.0, abs=5e-4)


def test_the_length_is_continuous_with_its_slope_where_wrapping_begins():
    """b moves so that the segment goes from clear of the ellipsoid to through it: no jump, no kink."""
    zs = np.linspace(12.6e-3, 11.6e-3, 401)  # the segment's deepest point crosses the surface (semi-axis 12 mm)
    a = np.column_stack([np.full_like(zs, 3e-3), np.full_like(zs, 25e-3), zs])
    bs = np.column_stack([np.full_like(zs, -4e-3), np.full_like(zs, -25e-3), zs + 0.2e-3])
    lengths, grads = ew.path_terms(a, bs, MED_LIG)
    straight = np.linalg.norm(bs - a, axis=1)
    assert np.any(lengths > straight + 1e-9) and np.any(np.abs(lengths - straight) < 1e-15)
    step = zs[0] - zs[1]
    assert np.max(np.abs(np.diff(lengths))) < 2 * step
    assert np.max(np.abs(np.diff(np.diff(lengths)))) < 1e-3 * step
    assert np.max(np.linalg.norm(np.diff(grads, axis=0), axis=1)) < 2e-3


def _link(a_t, f_femur, centre, axes, semi):
    return EllipsoidLink("x", f_femur, a_t, 0.0, centre, *axes, semi)


def _rot(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


KNEE_LIKE = dict(a_t=np.array([-14e-3, -60e-3, -27e-3]), f_femur=np.array([2.9e-3, -0.7e-3, -38e-3]),
                 centre=np.array([1e-3, -34.6e-3, -18.7e-3]), axes=_rot([0.2, 1.0, 0.3], 0.25), semi=MED_LIG)


def _pose(theta=0.35, beta=0.02, gamma=-0.05, p=(2e-3, -1e-3, 0.5e-3)):
    return rotation(NUMPY, theta, beta, gamma), np.array(p)


def test_the_element_is_frame_invariant_and_its_line_is_the_virtual_work_of_its_length():
    """One rigid rotation Q of everything (both frames' data, and the pose R -> Q R Q', p -> Q p) keeps h; the
    unit force line (direction u at point x, the femur frame) gives dh = -(u . dp + (x cross u) . w) for a
    small twist of the tibia (dp, w), checked by differences of h."""
    r, p = _pose()
    el = _link(**KNEE_LIKE)
    groups = groups_numpy((el,))
    h, u, x = (v[0] for v in evaluate(groups, r, p, 1))
    assert h > np.linalg.norm(KNEE_LIKE["f_femur"] - (p + r @ KNEE_LIKE["a_t"])) + 1e-6  # it wraps here
    q = _rot([0.3, -0.5, 0.8], 0.7)
    turned = _link(q @ KNEE_LIKE["a_t"], q @ KNEE_LIKE["f_femur"], q @ KNEE_LIKE["centre"], KNEE_LIKE["axes"] @ q.T, MED_LIG)
    assert evaluate(groups_numpy((turned,)), q @ r @ q.T, q @ p, 1)[0][0] == pytest.approx(h, abs=1e-13)
    e = 1e-7
    for k in range(3):
        dp = e * np.eye(3)[k]
        hp = evaluate(groups, r, p + dp, 1)[0][0]
        hm = evaluate(groups, r, p - dp, 1)[0][0]
        assert (hp - hm) / (2 * e) == pytest.approx(-u[k], abs=1e-7)
        w = np.eye(3)[k]
        hp = evaluate(groups, _rot(w, e) @ r, _rot(w, e) @ p, 1)[0][0]
        hm = evaluate(groups, _rot(w, -e) @ r, _rot(w, -e) @ p, 1)[0][0]
        assert (hp - hm) / (2 * e) == pytest.approx(-np.cross(x, u)[k], abs=1e-7)


def test_the_element_in_casadi_expressions_equals_the_numbers():
    import casadi as ca

    el = _link(**KNEE_LIKE)
    ops = casadi_ops()
    geo = ca.SX.sym("g", len(geometry_vector_of(el)) + 1)  # the element's parameters, then theta_ref
    groups, theta_ref = groups_symbolic(ops, ("ellipsoid_tibia",), geo)
    th, be, ga, p = ca.SX.sym("th"), ca.SX.sym("be"), ca.SX.sym("ga"), ca.SX.sym("p", 3)
    h, u, x = evaluate(groups, rotation(ops, th, be, ga, theta_ref), p, 1, ops)
    f = ca.Function("f", [geo, th, be, ga, p], [h, u, x])
    for pose in ((0.35, 0.02, -0.05, (2e-3, -1e-3, 0.5e-3)), (1.2, -0.03, 0.1, (-3e-3, -4e-3, 1e-3))):
        r, pv = _pose(*pose)
        ref = evaluate(groups_numpy((el,)), r, pv, 1)
        got = f(np.append(geometry_vector_of(el), 0.0), *pose[:3], pv)
        for mine, theirs in zip(got, ref):
            np.testing.assert_allclose(np.array(mine).ravel(), np.asarray(theirs).ravel(), atol=1e-12)


def geometry_vector_of(el):
    from planner.model.elements import KINDS

    return np.concatenate([np.atleast_1d(np.asarray(getattr(el, attr), float)) for _, attr, _ in KINDS[el.kind].params])


def test_a_plane_that_does_not_settle_is_an_error_or_nan_never_a_length():
    """A segment through the middle of a long MCL ellipsoid (25 x 5.4 x 5.3 mm; a state a batched Newton met while
    sampling a lenhart2015 plan's placement error): in the plane of least length its ends lie on opposite sides of
    the circle (angle ~pi), where the arc's side -- chosen by the lesser angle in the sphere map -- flips and the
    planar length jumps (by 0.08 mm here), so Newton's method on the plane cannot settle.  path_terms raises a
    WrapError, or with unsettled="nan" gives NaN for that row (the batch then backtracks or reports the state as not
    converged) and the other rows' terms unchanged (to rounding: the compiled kernel's vector lanes and its scalar
    remainder round the sines apart by an ulp)."""
    bad_a = np.array([-0.0036032402770774, -0.00230170244904077, -0.00602420960307051])
    bad_b = np.array([0.01951337687666237, 0.03688785849684061, 0.09629853349549228])
    semi = np.array([0.025, 0.0054, 0.0053])
    with pytest.raises(ew.WrapError, match="did not settle"):
        ew.path_terms(bad_a, bad_b, semi)
    good_a, good_b = np.array([0.0, 0.0, -0.02]), np.array([0.002, 0.008, 0.03])
    ref = ew.path_terms(good_a, good_b, semi, hessian=True)
    got = ew.path_terms(np.array([good_a, bad_a]), np.array([good_b, bad_b]), np.array([semi, semi]), hessian=True,
                        unsettled="nan")
    for r, g in zip(ref, got):
        np.testing.assert_allclose(g[0], r[0], rtol=1e-12, atol=1e-12 * np.abs(r[0]).max())
        assert np.all(np.isnan(g[1]))
    assert ref[0][0] > np.linalg.norm(good_b - good_a) + 1e-6  # the good row does wrap


def test_the_six_node_rule_is_the_arc_to_a_forty_node_rule():
    """path_terms' length, gradient and Hessian (the arc on GL_NODES' 6 nodes) against CasADi's derivatives of the
    planar length on a 40-node Gauss rule at the same settled plane, reduced by the implicit function theorem here,
    on the gentle and deep wraps of the cases: lengths within 1e-10 m (3.4e-11 measured; 4 nodes: 8e-9), gradients
    within 1e-7 and Hessians within 1e-6 of their largest entry (3.0e-8 and 2.5e-7 measured)."""
    import casadi as ca

    from planner.model.backend import casadi_ops

    assert len(ew.GL_NODES) == 6
    ops = casadi_ops()
    a_, b_, s_, psi_ = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("s", 3), ca.SX.sym("psi")
    length = ew.planar_length(ops, a_.T, b_.T, s_.T, psi_, ew._frame(ops, a_.T / s_.T, b_.T / s_.T),
                              np.polynomial.legendre.leggauss(40))
    h, g = ca.hessian(length, ca.vertcat(b_, psi_))
    fine = ca.Function("fine", [a_, b_, s_, psi_], [length, g, h])
    worst = np.zeros(3)
    for a, b, s in _cases():
        got_l, got_g, got_h = ew.path_terms(a, b, s, hessian=True)
        psi = ew.settled_planes(a, b, s)
        l40, g40, h40 = (np.array(v) for v in fine(a, b, s, psi[0]))
        reduced = h40[:3, :3] - np.outer(h40[:3, 3], h40[3, :3]) / h40[3, 3]
        grad = g40[:3, 0] - g40[3, 0] * h40[:3, 3] / h40[3, 3]
        worst = np.maximum(worst, [abs(got_l[0] - l40.item()), np.abs(got_g[0] - grad).max() / np.abs(grad).max(),
                                   np.abs(got_h[0] - reduced).max() / np.abs(reduced).max()])
    assert worst[0] < 1e-10 and worst[1] < 1e-7 and worst[2] < 1e-6, worst


def test_the_polygon_bound_is_a_path_clear_of_the_ellipsoid_and_a_hand_derivation():
    """polygon_bound (the batch's test that a crossing path is slack): on a sphere of radius rho, with the ends at
    (d, 0, -y) and (d, 0, y) rho, the tangents meet on the x axis at 1 / T_x (T_x = (d + h y) / (d^2 + y^2),
    h = sqrt(d^2 + y^2 - 1): a hand derivation by symmetry) and the bound is 2 rho |(1 / T_x - d, y)|; on every case
    it is no shorter than the independent discretised shortest path (the polygon is a path that clears the
    ellipsoid) nor than the model's path, and infinite (no bound) where the segment passes through the centre; its
    CasADi form gives the same numbers."""
    import casadi as ca

    rho, d, y = 0.02, 0.3, 2.0
    tx = (d + np.sqrt(d * d + y * y - 1.0) * y) / (d * d + y * y)
    a, b = np.array([[d, 0.0, -y]]) * rho, np.array([[d, 0.0, y]]) * rho
    assert ek.polygon_bound(NUMPY, a, b, np.full((1, 3), rho))[0] == pytest.approx(2 * rho * np.hypot(1 / tx - d, y),
                                                                                  rel=1e-14)
    a_, b_, s_ = ca.SX.sym("a", 1, 3), ca.SX.sym("b", 1, 3), ca.SX.sym("s", 1, 3)
    symbolic = ca.Function("bound", [a_, b_, s_], [ek.polygon_bound(casadi_ops(), a_, b_, s_)])
    for a, b, s in _cases():
        a2, b2, s2 = (np.atleast_2d(v) for v in (a, b, s))
        bound = ek.polygon_bound(NUMPY, a2, b2, s2)[0]
        assert bound >= ew.path_lengths(a2, b2, s2)[0] - 1e-15
        assert bound >= _polyline(a, b, s) - 1e-9
        assert float(symbolic(a2, b2, s2)) == pytest.approx(bound, rel=1e-14)
    through = (np.array([[-40e-3, 0.0, 0.0]]), np.array([[40e-3, 0.0, 0.0]]), np.atleast_2d(MED_LIG))
    assert np.isinf(ek.polygon_bound(NUMPY, *through)[0])
