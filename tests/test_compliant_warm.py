"""The warm-started compliant graft Function IPOPT calls (planner.graft.compliant_warm): the same numbers as the
Function it wraps and as the numpy batch, exact reverse derivatives, a point once solved solved again, and a
Newton that cannot converge reported as inf (never a number)."""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from planner.app.case import load_case
from planner.graft.compliant_functions import build
from planner.graft.compliant_warm import WarmGraft
from planner.planning.model import PlanModel

DEMO = __import__("pathlib").Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "sancisi2017_compliant.toml"


@pytest.fixture(scope="module")
def knee():
    prob = load_case(DEMO).problem
    prob = replace(prob, flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])), screening_points=5, max_starts=1)
    model = PlanModel(prob)
    ev = model.compliant
    fn, n = build(ev.knee, ev.flexion, prob.load.force)
    pt = lambda region, uv: region.plane.to_bone(np.asarray(uv) * 1e-3)  # noqa: E731
    return prob, ev, fn, n, pt


def _pair(prob, pt, dt=(0.0, 0.0)):
    return pt(prob.tibial_region, np.array([-9.0, 3.0]) + dt), pt(prob.femoral_region, np.array([8.0, 2.0]))


def test_values_equal_the_batch_and_derivatives_the_differences(knee):
    prob, ev, fn, n, pt = knee
    g = prob.graft
    t, f = _pair(prob, pt)
    batch = ev.evaluate(t[None], f[None])
    assert batch.ok.all()
    w = WarmGraft("warm_test", fn, n)
    force, att = (np.array(o).ravel() for o in w(t, f, g.pretension, prob.fixation, g.stiffness, batch.states.ravel()))
    assert np.allclose(force, batch.graft_force[0], rtol=0, atol=1e-6) and np.allclose(att, batch.att[0], rtol=0, atol=1e-9)
    # the reverse sweep: d/d(t, f, pretension) of a weighted sum, against central differences of the batch
    T, F, P = ca.MX.sym("t", 3), ca.MX.sym("f", 3), ca.MX.sym("p")
    wf = np.linspace(1.0, 2.0, n)
    o = w(T, F, P, prob.fixation, g.stiffness, batch.states.ravel())
    s = ca.mtimes(o[0], wf) + 1e3 * ca.mtimes(o[1], wf)
    grad = np.array(ca.Function("g", [T, F, P], [ca.gradient(s, ca.vertcat(T, F, P))])(t, f, g.pretension)).ravel()

    def batch_s(x):
        r = ev.evaluate(x[:3][None], x[3:6][None], pretension=x[6])
        return float(r.graft_force[0] @ wf + 1e3 * r.att[0] @ wf)

    x0 = np.concatenate([t, f, [g.pretension]])
    for i, h in ((0, 1e-6), (1, 1e-6), (3, 1e-6), (5, 1e-6), (6, 1e-3)):
        e = np.zeros(7)
        e[i] = h
        fd = (batch_s(x0 + e) - batch_s(x0 - e)) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-3)


def test_a_point_once_solved_is_solved_again_and_a_failed_newton_is_inf(knee):
    prob, ev, fn, n, pt = knee
    g = prob.graft
    t0, f0 = _pair(prob, pt)
    t1, _ = _pair(prob, pt, (2.5, -1.5))
    good = ev.evaluate(t0[None], f0[None]).states.ravel()
    bad = np.zeros_like(good)  # no state at all: the Newton cannot start from here
    w = WarmGraft("warm_test2", fn, n)
    call = lambda t, guess: np.array(w(t, f0, g.pretension, prob.fixation, g.stiffness, guess)[0]).ravel()  # noqa: E731
    assert np.all(np.isinf(call(t0, bad)))  # not a number: inf, never a finite force
    a = call(t0, good)
    b = call(t1, bad)  # 2.9 mm away, started from t0's states (the given guess alone fails)
    ref = ev.evaluate(t1[None], f0[None])
    assert np.allclose(b, ref.graft_force[0], rtol=0, atol=1e-6)
    assert np.array_equal(call(t0, bad), a)  # back at t0: its own states, the same numbers
    w.reset()
    assert np.all(np.isinf(call(t1, bad)))  # forgotten: the bad guess alone again


def test_pairs_answered_before_come_from_the_memo_as_copies(knee, monkeypatch):
    prob, _, _, _, pt = knee
    ev = PlanModel(prob).compliant  # a fresh evaluator (its own memo)
    pairs = [_pair(prob, pt, d) for d in ((0.0, 0.0), (1.0, 0.5), (-1.0, 1.0))]
    t, f = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    three = ev.evaluate(t, f)
    calls = []
    batch = ev.batch(prob.fixation)
    monkeypatch.setattr(type(batch), "solve", lambda self, *a: calls.append(a) or pytest.fail("batched again"))
    # the second pair alone, its insertions through a millimetre round trip (last bits changed): from the memo
    one = ev.evaluate((t[1] / 1e-3 * 1e-3)[None], f[1][None])
    assert not calls and np.array_equal(one.graft_force[0], three.graft_force[1]) and np.array_equal(one.states[0], three.states[1])
    one.graft_force[0, 0] = -1.0  # a caller's change never reaches the memo
    assert ev.evaluate(t[1][None], f[1][None]).graft_force[0, 0] == three.graft_force[1, 0]
    monkeypatch.undo()
    # another pretension is another pair: batched (and equal to the batch's own answer for it)
    other = ev.evaluate(t[1][None], f[1][None], pretension=prob.graft.pretension + 10.0)
    ref = ev.batch(prob.fixation).solve(t[1][None], f[1][None], prob.graft.stiffness, prob.graft.pretension + 10.0)
    assert np.allclose(other.graft_force, ref.graft_force, rtol=0, atol=1e-9)
    assert not np.allclose(other.graft_force, three.graft_force[1])


def test_the_full_jacobian_several_reverse_sweeps_at_once_equals_the_differences(knee):
    """ca.jacobian of the n forces asks for several adjoint directions in one call (nadj > 1)."""
    prob, ev, fn, n, pt = knee
    g = prob.graft
    t, f = _pair(prob, pt)
    w = WarmGraft("warm_test3", fn, n)
    x = ca.MX.sym("x", 3)
    o = w(x, f, g.pretension, prob.fixation, g.stiffness, ev.evaluate(t[None], f[None]).states.ravel())
    jac = np.array(ca.Function("j", [x], [ca.jacobian(o[0], x)])(t))
    h = 1e-6
    fd = np.array([(ev.evaluate((t + h * e)[None], f[None]).graft_force[0] - ev.evaluate((t - h * e)[None], f[None]).graft_force[0])
                   / (2 * h) for e in np.eye(3)]).T
    assert jac.shape == (n, 3) and np.max(np.abs(jac - fd)) <= 1e-5 * np.max(np.abs(fd))


@pytest.mark.slow
def test_a_plan_with_warm_starts_equals_the_plan_with_every_newton_from_the_batch(knee, monkeypatch):
    """The same small compliant plan twice: IPOPT through WarmGraft, and through the rootfinder Function alone (every
    Newton from the batch's guess, the path before the warm starts): the same insertions, J and graft."""
    from planner.planning import compliant_eval
    from planner.planning.multistart import solve_plan

    prob = replace(knee[0], max_starts=2, recommendation="optimum")
    warm = solve_plan(prob)
    monkeypatch.setattr(compliant_eval, "WARM_START", False)
    cold = solve_plan(prob)
    assert warm.success and cold.success
    assert warm.deviation == pytest.approx(cold.deviation, rel=1e-7)
    assert np.allclose(warm.tibial_uv, cold.tibial_uv, atol=1e-7) and np.allclose(warm.femoral_uv, cold.femoral_uv, atol=1e-7)
    assert np.allclose(warm.graft.force, cold.graft.force, atol=1e-4) and np.allclose(warm.graft.att, cold.graft.att, atol=1e-9)
