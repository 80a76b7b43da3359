"""A graft in the compliant knee (exact path): fixed with its pretension, evaluated over flexion."""

import math

import numpy as np
import pytest

from conftest import load_quiet
from planner.graft.compliant_graft import CompliantGraftError, compliant_graft
from planner.graft.exact import native_insertions

pytestmark = pytest.mark.slow  # an IPOPT solve per state, a root search per graft


@pytest.fixture(scope="module")
def knee():
    return load_quiet("sancisi2017")


def test_pretension_is_what_the_fixed_graft_carries_at_fixation(knee):
    t, f = native_insertions(knee)
    r = compliant_graft(knee, t, f, np.radians([15.0, 30.0, 60.0]), pretension=90.0)
    assert r.pretension == pytest.approx(90.0, abs=1e-6) and r.ok.all()
    assert np.all(r.graft_force >= 0) and np.all(r.att > 0)
    assert 0.03 < r.slack_length < 0.05


def test_more_pretension_less_laxity(knee):
    t, f = native_insertions(knee)
    att = [compliant_graft(knee, t, f, [math.radians(30.0)], pretension=p).att[0] for p in (30.0, 90.0, 150.0)]
    assert att[0] > att[1] > att[2]


@pytest.mark.parametrize("kw, match", [({"stiffness": 0.0}, "stiffness"), ({"pretension": -1.0}, "pretension"),
                                       ({"fixation": math.radians(150.0)}, "fixation")])
def test_bad_graft_fields(knee, kw, match):
    t, f = native_insertions(knee)
    with pytest.raises(CompliantGraftError, match=match):
        compliant_graft(knee, t, f, [0.5], **kw)


def test_casadi_function_equals_the_exact_path_and_its_derivatives_the_differences(knee):
    """The compliant graft as a CasADi Function: equal to the exact path, exact derivatives (implicit
    function theorem) equal to central finite differences in insertions, pretension, fixation, stiffness."""
    import casadi as ca

    from planner.graft.compliant_functions import build
    from planner.graft.compliant_graft import DEFAULT_STIFFNESS, exact_states

    t, f = native_insertions(knee)
    t, f = t + np.array([1e-3, 0.0, -1e-3]), f + np.array([0.0, 1e-3, 0.0])
    grid = np.radians([0.0, 30.0, 60.0, 90.0])
    fn, n = build(knee, grid)
    guess = exact_states(knee, t, f, grid)
    z0 = np.concatenate([t, f, [90.0, math.radians(30.0), DEFAULT_STIFFNESS]])

    def call(z):
        out = fn(tibial_insertion_tibia=z[:3], femoral_insertion_femur=z[3:6], pretension=z[6], fixation=z[7],
                 stiffness=z[8], guess=guess)
        return np.concatenate([np.array(out["graft_force"]).ravel(), np.array(out["att"]).ravel()])

    exact = compliant_graft(knee, t, f, grid)
    np.testing.assert_allclose(call(z0)[:n], exact.graft_force, atol=1e-6)
    np.testing.assert_allclose(call(z0)[n:], exact.att, atol=1e-9)
    zs = ca.MX.sym("z", 9)
    out = fn(zs[:3], zs[3:6], zs[6], zs[7], zs[8], guess)
    jac = np.array(ca.Function("j", [zs], [ca.jacobian(ca.vertcat(out[0].T, out[1].T), zs)])(z0))
    steps = [1e-6] * 6 + [1e-4, 1e-6, 1.0]
    for k, h in enumerate(steps):
        zp, zm = z0.copy(), z0.copy()
        zp[k] += h
        zm[k] -= h
        fd = (call(zp) - call(zm)) / (2 * h)
        scale = np.maximum(np.abs(fd), np.array([1.0] * n + [1e-3] * n))
        np.testing.assert_allclose(jac[:, k] / scale, fd / scale, atol=2e-4)


def test_a_graft_without_pretension_is_just_taut_in_the_function_the_batch_and_the_exact_path(knee):
    """Pretension 0: the graft's slack length is its length in the fixation state (any longer one would carry no
    force either) -- in the CasADi Function (its last equation the strain instead of the force), the batch and the
    exact path alike: forces to 1e-6 N, slack lengths to 1e-10 m."""
    from planner.graft.compliant_batch import CompliantBatch
    from planner.graft.compliant_functions import build
    from planner.graft.compliant_graft import DEFAULT_STIFFNESS

    t, f = native_insertions(knee)
    grid = np.radians([0.0, 30.0, 60.0, 90.0])
    fix = math.radians(30.0)
    exact = compliant_graft(knee, t, f, grid, pretension=0.0)
    res = CompliantBatch(knee, grid, fix).solve(t[None], f[None], DEFAULT_STIFFNESS, 0.0)
    assert exact.ok.all() and res.ok.all()
    assert res.slack_length[0] == pytest.approx(res.fixation_length[0], abs=1e-12)
    assert exact.slack_length == pytest.approx(res.slack_length[0], abs=1e-10)
    np.testing.assert_allclose(res.graft_force[0], exact.graft_force, atol=1e-6)
    fn, n = build(knee, grid)
    out = fn(tibial_insertion_tibia=t, femoral_insertion_femur=f, pretension=0.0, fixation=fix, stiffness=DEFAULT_STIFFNESS,
             guess=res.states[0] * (1 + 1e-4))
    assert float(out["ok"]) > 0.5
    np.testing.assert_allclose(np.array(out["graft_force"]).ravel(), exact.graft_force, atol=1e-6)
