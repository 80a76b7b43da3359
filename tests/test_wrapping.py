"""Fibres over wrap objects: the shortest path around a cylinder (closed form) against an independent
discretised shortest path, its hand-written derivatives against differences and CasADi's automatic
ones, the batch's wrapped terms against the CasADi model, and the lengths against OpenSim 4.6 itself."""

import sys
from pathlib import Path

import numpy as np
import pytest

from planner.model import compliant_kkt as kkt
from planner.model import wrap_terms
from planner.model.backend import NUMPY, casadi_ops
from planner.model.elements import cylinder_path, rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from opensim_peer import lenhart_or_skip, random_poses  # noqa: E402

R = 0.018


def _cases():
    """End points (mm -> m) around a cylinder of radius 18 mm: wraps both ways, with axial offsets, a grazing
    one and straight ones."""
    rows = [((30, 5, 0), (-20, 25, 0)), ((30, -5, 10), (-25, -20, -15)), ((0, 40, -30), (10, -35, 25)),
            ((25, 20, 5), (-25, 20, -5)), ((40, 0, 0), (0, 40, 40)), ((30, 30, 0), (30, -30, 0)),
            ((50, 10, 0), (40, 30, 5)), ((25, 0, 0), (0, 25, 0))]
    return [(np.array(a) * 1e-3, np.array(b) * 1e-3) for a, b in rows]


def _polyline(y, z, radius, n=200):
    """An independent shortest path: n vertices constrained outside the cylinder, minimising the discrete
    energy sum |d|^2 (whose minimiser is the shortest path, evenly spaced) with IPOPT; its length (the
    chords cut the surface by at most R (1 - cos(dpsi / 2)), so it lies a little below the true one)."""
    import casadi as ca

    s = 1e3  # work in mm
    x = ca.SX.sym("x", 3, n)
    pts = ca.horzcat(ca.DM(y * s), x, ca.DM(z * s))
    seg = [pts[:, k + 1] - pts[:, k] for k in range(n + 1)]
    energy = sum(ca.sumsqr(d) for d in seg)
    length = sum(ca.sqrt(ca.sumsqr(d)) for d in seg)
    g = ca.vertcat(*[x[0, k] ** 2 + x[1, k] ** 2 for k in range(n)])
    solver = ca.nlpsol("poly", "ipopt", {"x": ca.vec(x), "f": energy, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    t = np.linspace(0, 1, n + 2)[1:-1, None]
    x0 = (1 - t) * y * s + t * z * s
    rho = np.hypot(x0[:, 0], x0[:, 1])
    x0[:, :2] *= np.maximum(1.0, 1.05 * radius * s / rho)[:, None]
    sol = solver(x0=x0.T.ravel(order="F"), lbg=(radius * s) ** 2, ubg=np.inf)
    assert solver.stats()["success"]
    return float(ca.Function("L", [x], [length])(ca.reshape(sol["x"], 3, n))) / s


def test_the_cylinder_path_is_the_shortest_path_outside_the_cylinder():
    wraps = 0
    for y, z in _cases():
        length, _ = cylinder_path(NUMPY, y[None], z[None], np.array([R]))
        straight = np.linalg.norm(y - z)
        poly = _polyline(y, z, R)
        wrapped = length[0] > straight + 1e-12
        wraps += wrapped
        assert wrapped == (poly > straight + 1e-7)  # it wraps exactly when the independent path has to
        assert -1e-10 <= length[0] - poly <= 3e-7, (y, z, length[0], poly)  # [m]: within 0.3 um, never below
    assert wraps == 4


def test_an_end_inside_the_cylinder_gives_the_straight_line():
    """As OpenSim does: a strand whose end lies inside the cylinder is straight, its gradient the unit chord --
    here a segment across the axis (a path outside would have to wrap)."""
    y, z = np.array([[0.010, 0.005, 0.002]]), np.array([[-0.030, -0.010, -0.004]])  # y 11.2 mm from the axis
    for a, b in ((y, z), (z, y)):  # the inner end first, then last
        length, grad = cylinder_path(NUMPY, a, b, np.array([R]))
        chord = a[0] - b[0]
        assert length[0] == pytest.approx(np.linalg.norm(chord), abs=1e-15)
        np.testing.assert_allclose(grad[0], chord / np.linalg.norm(chord), atol=1e-15)


def test_the_cylinder_paths_derivatives_equal_differences_and_automatic_ones():
    import casadi as ca

    ys, zs = np.array([c[0] for c in _cases()]), np.array([c[1] for c in _cases()])
    rad = np.full(len(ys), R)
    length, grad, hess = wrap_terms.cylinder_path_terms(ys, zs, rad)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (cylinder_path(NUMPY, ys + e, zs, rad)[0] - cylinder_path(NUMPY, ys - e, zs, rad)[0]) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(grad, axis=1), 1.0, atol=1e-12)  # a unit tangent
    ops = casadi_ops()
    y, z = ca.SX.sym("y", 1, 3), ca.SX.sym("z", 1, 3)
    ln, _ = cylinder_path(ops, y, z, ca.DM([R]))
    fn = ca.Function("f", [y, z], [ln, ca.gradient(ln, y), ca.hessian(ln, y)[0]])
    for i in range(len(ys)):
        lv, gv, hv = (np.array(v) for v in fn(ys[i][None], zs[i][None]))
        assert lv.item() == pytest.approx(length[i], abs=1e-15)
        np.testing.assert_allclose(gv.ravel(), grad[i], atol=1e-13)
        np.testing.assert_allclose(hv, hess[i], atol=1e-9 * max(1.0, np.abs(hv).max()))


def test_the_wrapped_length_is_continuous_with_its_slope_where_wrapping_begins():
    """Move one end across the tangent plane through the other: the path starts wrapping at phi = 0, where
    length and gradient must not jump."""
    z = np.array([[-0.040, 0.025, 0.005]])
    ts = np.linspace(0.010, 0.013, 3001)  # the segment from (40, t, 0) mm clears the cylinder from t ~ 11.5 mm
    ys = np.column_stack([np.full_like(ts, 0.040), ts, np.zeros_like(ts)])
    lengths, grads = cylinder_path(NUMPY, ys, np.repeat(z, len(ts), axis=0), np.full(len(ts), R))
    straight = np.linalg.norm(ys - z, axis=1)
    wrapped = lengths > straight + 1e-15
    assert 100 < wrapped.sum() < len(wrapped) - 100  # the sweep crosses the onset
    step = ts[1] - ts[0]
    assert np.max(np.abs(np.diff(lengths))) < 1.01 * step  # a 1 um step moves the length by at most 1 um
    assert np.max(np.abs(np.diff(np.diff(lengths)))) < 1e-3 * step  # no kink: the slope changes smoothly
    assert np.max(np.linalg.norm(np.diff(grads, axis=0), axis=1)) < 1e-3


def test_batch_terms_of_wrapped_fibres_equal_casadi_automatic_derivatives(lenhart_imported):
    """The Lenhart knee's pCAP wraps over the femoral cylinder: residual, Hessian and strains of random
    states of the hand-written batch equal CasADi's automatic derivatives of the element model."""
    from planner.model.compliant import CompliantKnee, parameters

    knee = lenhart_imported
    ck = CompliantKnee(knee)
    fixed = kkt.Fixed.of(knee, ck.fibres)
    assert fixed.wrapped is not None and len(fixed.wrapped.slack) == 8
    rng = np.random.default_rng(11)
    m = 8
    theta = rng.uniform(0.0, 1.6, m)
    q = np.column_stack([rng.normal(0, 0.05, (m, 2)), rng.normal(0, 0.003, (m, 3))])
    lam, load, d, c = rng.uniform(0, 50, (m, 2)), rng.uniform(0, 100, m), rng.normal(size=(m, 3)), rng.normal(size=(m, 3))
    out = kkt.kkt(fixed, theta, q, lam, load, d, c)
    pcap = [i for i, f in enumerate(ck.fibres) if f.ligament == "pCAP"]
    wrapped = 0
    for i in range(m):
        p = parameters(knee, ck.fibres, theta[i], force=load[i], point=knee.compliance.load_point_tibia, direction=d[i],
                       compression=knee.compliance.joint_compression, comp_direction=c[i])
        ref = ck.evaluate(q=q[i], p=p, lam=lam[i])
        hess = np.array(ref["hessian"])
        np.testing.assert_allclose(out["r"][i, :5], np.array(ref["residual"]).ravel(), rtol=1e-10, atol=1e-8)
        # 1e-7: the batch differentiates the ellipsoid paths at their settled plane by the implicit function
        # theorem, CasADi the unrolled Newton iteration on the finite-difference slope (planes apart by ~1e-11 m)
        np.testing.assert_allclose(out["hessian"][i], hess, rtol=1e-7, atol=1e-10 * np.abs(hess).max())
        np.testing.assert_allclose(out["strain"][i], np.array(ref["strain"]).ravel(), atol=1e-13)
        x = q[i, 2:, None] + rotation(NUMPY, theta[i], q[i, 0], q[i, 1]) @ np.array([f.tibia for f in ck.fibres]).T
        straight = np.linalg.norm(np.array([f.femur for f in ck.fibres]).T - x, axis=0)
        wrapped += int(np.any((1 + out["strain"][i, pcap]) * fixed.wrapped.slack > straight[pcap] + 1e-9))
    assert wrapped >= 3  # the states exercise the wrapped branch


def test_wrapped_lengths_against_opensim(lenhart_imported):
    """At 60 random poses: the pCAP strands over the femoral cylinder against OpenSim's own path.  Where OpenSim
    does not wrap they agree to 1e-6 mm; where it wraps, OpenSim's path (tangent points from each end's own
    perpendicular foot on the axis, its tangency adjustment skipped outside visualisation) is never shorter
    than the exact shortest path and longer by the residual printed (median ~0.001 mm, max ~0.1 mm).  The
    ellipsoid-wrapped MCL strands (the least planar path, :mod:`planner.model.ellipsoid_wrap`) agree to < 0.05 mm
    (measured max ~0.01 mm), and exactly where neither wraps."""
    from planner.model import fibres as law
    from planner.model.compliant import fibre_elements
    from planner.model.elements import evaluate, groups_numpy

    knee = lenhart_imported
    fibres = knee.fibres
    poses = random_poses(60)
    peer = lenhart_or_skip(poses, [f.name for f in fibres])
    elements = fibre_elements(fibres, knee.wraps)
    groups = groups_numpy(elements)
    mine = np.array([evaluate(groups, rotation(NUMPY, q[0], q[1], q[2]), q[3:], len(elements))[0] for q in poses])
    theirs = np.array(peer["lengths"])
    diff = theirs - mine
    cyl = np.array([f.wrap == "Capsule_r" for f in fibres])
    straight = np.array([not f.wrap for f in fibres])
    assert np.max(np.abs(diff[:, straight])) < 1e-9
    x = np.array([[q[3:] + rotation(NUMPY, q[0], q[1], q[2]) @ f.tibia for f in fibres] for q in poses])
    line = np.linalg.norm(x - np.array([f.femur for f in fibres])[None], axis=2)
    over = cyl[None] & (mine > line + 1e-12)
    assert over.sum() > 100  # most pCAP states wrap
    assert np.max(np.abs(diff[cyl[None] & ~over])) < 1e-9
    d = diff[over] * 1e3
    assert d.min() > -1e-6 and np.percentile(d, 95) < 0.06 and d.max() < 0.12
    print(f"pCAP over Capsule_r: {over.sum()} wrapped states, OpenSim longer by median {np.median(d):.4f}, "
          f"p95 {np.percentile(d, 95):.4f}, max {d.max():.4f} mm")
    k = np.array([f.stiffness for f in fibres])
    l0 = np.array([f.slack_length for f in fibres])
    f_mine = law.force(mine / l0 - 1.0, k)
    np.testing.assert_allclose(f_mine[:, straight], np.array(peer["forces"])[:, straight], rtol=1e-9, atol=1e-6)
    df = np.abs(np.array(peer["forces"]) - f_mine)[:, cyl]
    assert np.all(df <= (k / l0)[cyl] * np.abs(diff[:, cyl]) + 1e-6)  # forces differ by at most k / L0 x the length
    ell = np.array([f.wrap in ("Med_Lig_r", "Med_LigP_r") for f in fibres])
    wraps = ell[None] & (mine > line + 1e-12)
    assert wraps.sum() > 300 and np.max(np.abs(diff[ell[None] & ~wraps])) < 1e-9  # MCLs, MCLp wrap; MCLd never here
    e = diff[wraps] * 1e3
    assert np.max(np.abs(e)) < 0.05  # the bound
    print(f"MCL strands over the tibial ellipsoids: {wraps.sum()} wrapped states, OpenSim - ours median "
          f"{np.median(e):.4f}, max |.| {np.max(np.abs(e)):.4f} mm (straight lines would be off by up to "
          f"{np.max(np.abs(theirs - line)[wraps]) * 1e3:.2f} mm)")


def test_vectorised_fibre_lengths_equal_the_element_model(lenhart_imported):
    """The benchmark's vectorised lengths (every strand, every pose at once) equal the element model per pose."""
    from planner.model.compliant import CompliantKnee, fibre_elements
    from planner.model.elements import evaluate, groups_numpy

    knee = lenhart_imported
    fibres = CompliantKnee(knee).fibres
    poses = random_poses(25, seed=3)
    q = np.column_stack([poses[:, 1:3], poses[:, 3:]])
    got = kkt.fibre_lengths(kkt.Fixed.of(knee, fibres), poses[:, 0], q)
    elements = fibre_elements(fibres, knee.wraps)
    groups = groups_numpy(elements)
    ref = np.array([evaluate(groups, rotation(NUMPY, t[0], t[1], t[2]), t[3:], len(elements))[0] for t in poses])
    np.testing.assert_allclose(got, ref, atol=1e-15)
    # every wrapped strand is wrapped (none is reported as a straight line)
    from planner.model.compliant import straightened

    assert sum(1 for f in fibres if f.wrap) == 24 and straightened(knee, fibres) == ()
