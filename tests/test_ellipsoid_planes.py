"""The planes of the paths over tibial ellipsoids as unknowns of the compliant graft's rootfinder
(planner.model.ellipsoid_wrap.plane_terms, planner.model.compliant.plane_functions): at the planes the numpy
iteration settles on (central differences of the length), the plane equations (CasADi's derivative) vanish and
the state's stationarity equals that of the expression with the iteration unrolled; the graft Function built on
them gives the numpy batch's forces and ATTs and its derivatives equal the batch's differences."""

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from opensim_peer import random_poses  # noqa: E402


@pytest.fixture(scope="module")
def lenhart():
    from anatomy import load_knee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_knee("lenhart2015")


def _ends(knee, ck, pose):
    """(a, b, semi) of every fibre over a tibial ellipsoid at pose (flexion, beta, gamma, p), their frames, by
    hand: the femoral insertion seen from the tibia, both in the ellipsoid's axes."""
    from planner.model.elements import rotation
    from planner.model.backend import NUMPY

    r = rotation(NUMPY, pose[0], pose[1], pose[2], knee.reference_flexion)
    rows = []
    for e in ck.elements:
        if e.kind == "ellipsoid_tibia":
            axes = np.array([e.wrap_x, e.wrap_y, e.wrap_z])
            b_tib = r.T @ (e.femur - pose[3:])
            rows.append((axes @ (e.tibia - e.wrap_centre), axes @ (b_tib - e.wrap_centre), e.wrap_semi_axes))
    return (np.array(x) for x in zip(*rows))


def test_the_plane_equations_vanish_at_the_settled_planes_and_the_state_is_the_unrolled_one(lenhart):
    from planner.model.compliant import CompliantKnee, parameters
    from planner.model.ellipsoid_wrap import crosses, settled_planes
    from planner.model.backend import NUMPY

    import casadi as ca

    from planner.model import compliant_kkt as kkt

    ck = CompliantKnee(lenhart)
    state, guess = ck.plane_functions
    assert ck.n_planes == 16
    fixed = kkt.Fixed.of(lenhart, ck.fibres)
    sym = [ca.MX.sym(n, *state.size_in(i)) for i, n in enumerate(("q", "p", "lam", "planes"))]
    eq_sym = state(*sym)[1]
    equations = ca.Function("e", sym, [eq_sym])
    slope = ca.Function("de", sym, [ca.jacobian(eq_sym, sym[3])])
    lam = np.array([40.0, 25.0])[:len(lenhart.contacts)]
    crossing = 0
    for pose in random_poses(8, seed=5):
        a, b, semi = _ends(lenhart, ck, pose)
        psi = settled_planes(a, b, semi)
        q = np.concatenate([pose[1:3], pose[3:]])
        c = np.array([0.1, 1.0, 0.05]) / np.linalg.norm([0.1, 1.0, 0.05])
        p = parameters(lenhart, ck.fibres, pose[0], compression=fixed.compression, comp_direction=c)
        out = state(q=q, p=p, lam=lam, planes=psi)
        cut = crosses(NUMPY, a, b, semi).astype(bool)
        crossing += cut.sum()
        eq = np.array(out["plane_equations"]).ravel()
        # dL/dpsi [m/rad] at the settled planes: the numpy iteration's central differences (1e-3 rad) put its plane
        # about h^2 L'''/6 off the zero of CasADi's exact derivative (a few 1e-9 m/rad here; the length moves ~1e-18 m)
        assert np.max(np.abs(eq[cut]), initial=0.0) < 1e-8
        for _ in range(2):  # Newton on CasADi's own plane equations from there: the rootfinder's planes
            psi = psi - np.linalg.solve(np.array(slope(q, p, lam, psi)), np.array(equations(q, p, lam, psi)).ravel())
        out = state(q=q, p=p, lam=lam, planes=psi)
        assert np.max(np.abs(np.array(out["plane_equations"]).ravel()[cut]), initial=0.0) < 1e-15
        # the stationarity at fixed planes (envelope theorem) against the numpy batch's hand-written terms (the plane's
        # dependence on the ends by the implicit function theorem) and the expression with the iteration unrolled
        r_numpy = kkt.kkt(fixed, pose[:1], q[None], lam[None], np.zeros(1), np.zeros((1, 3)), c[None])["r"][0, :5]
        np.testing.assert_allclose(np.array(out["residual"]).ravel(), r_numpy, rtol=0, atol=1e-8)
        ref = ck.evaluate(q=q, p=p, lam=lam)
        np.testing.assert_allclose(np.array(out["residual"]).ravel(), np.array(ref["residual"]).ravel(), rtol=0, atol=1e-8)
        np.testing.assert_allclose(np.array(out["strain"]).ravel(), np.array(ref["strain"]).ravel(), rtol=0, atol=1e-13)
        # a plane off the settled one lengthens a crossing path (the least length) and leaves the equation non-zero
        moved = state(q=q, p=p, lam=lam, planes=psi + 0.05)
        assert np.all(np.array(moved["strain"]).ravel()[[i for i, e in enumerate(ck.elements) if e.kind == "ellipsoid_tibia"]][cut]
                      > np.array(out["strain"]).ravel()[[i for i, e in enumerate(ck.elements) if e.kind == "ellipsoid_tibia"]][cut])
        assert np.all(np.abs(np.array(moved["plane_equations"]).ravel()[cut]) > 1e-7)
        start = np.array(guess(q, p)).ravel()
        # the rootfinder's start: the guess's plane and five safeguarded Newton steps, near the settled plane
        assert np.max(np.abs(start[cut] - psi[cut])) < 1e-5 and np.all(np.isfinite(start))
    assert crossing >= 16


def test_the_graft_function_over_ellipsoid_planes_equals_the_batch_and_its_differences(lenhart):
    import casadi as ca

    from planner.graft.compliant_batch import CompliantBatch
    from planner.graft.compliant_functions import build
    from planner.graft.exact import native_insertions

    grid, fix = np.radians([0.0, 20.0, 40.0]), math.radians(30.0)
    batch = CompliantBatch(lenhart, grid, fix)
    t, f = native_insertions(lenhart)
    rng = np.random.default_rng(1)
    tt, ff = t + rng.uniform(-2e-3, 2e-3, (2, 3)), f + rng.uniform(-2e-3, 2e-3, (2, 3))
    res = batch.solve(tt, ff, 171e3, 90.0)
    assert res.ok.all()
    fn, n = build(lenhart, grid, 110.0)
    for i in range(2):
        out = fn(tt[i], ff[i], 90.0, fix, 171e3, res.states[i])
        assert float(out[2]) == 1.0
        np.testing.assert_allclose(np.array(out[0]).ravel(), res.graft_force[i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.array(out[1]).ravel(), res.att[i], rtol=0, atol=1e-9)
        assert np.array(out[3]).shape[0] == res.states.shape[1]  # the states keep the batch's layout (no planes)
    x = ca.MX.sym("t", 3)
    jac = np.array(ca.Function("j", [x], [ca.jacobian(fn(x, ff[0], 90.0, fix, 171e3, res.states[0])[0], x)])(tt[0]))
    h = 1e-6
    fd = np.column_stack([(batch.solve(tt[:1] + h * e, ff[:1], 171e3, 90.0).graft_force[0]
                           - batch.solve(tt[:1] - h * e, ff[:1], 171e3, 90.0).graft_force[0]) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-2 * np.abs(fd).max() * 1e-3)
