"""The batched damped Newton (planner.model.batch_newton) against a state-by-state damped Newton written here: the same
iterates whether the step halvings are tried one call at a time or several in one call."""

import math

import numpy as np
import pytest

from planner.model import batch_newton as bn


def _reference(x0, tol):
    """Newton on atan(x) = 0 from x0, halving the step until |r|^2 drops by the Armijo factor (the smallest step
    taken anyway), one trial at a time: (x, iterations)."""
    x, its = x0, 0
    for _ in range(bn.NEWTON_MAX_ITER):
        r = math.atan(x)
        if abs(r) < tol:
            return x, its
        dx, m0 = -r * (1.0 + x * x), r * r
        for k in range(bn.LINE_SEARCH_STEPS):
            alpha = 0.5 ** k
            if math.atan(x + alpha * dx) ** 2 <= (1.0 - 1e-4 * alpha) * m0 or k == bn.LINE_SEARCH_STEPS - 1:
                x = x + alpha * dx
                break
        its += 1
    return x, its


def test_the_batched_backtracking_takes_each_states_own_steps(monkeypatch):
    """atan(x) = 0 from 1.0-20.0: undamped Newton diverges beyond 1.39, so the states need from none to several halvings
    per step, and few states are left at the end (their halvings then tried four at once).  Every state's root and its
    extras equal the state-by-state reference's to the last bit, with the halvings tried several at once or one at a
    time; the former in fewer calls."""
    x0 = np.linspace(1.0, 20.0, 40)

    def run():
        calls = []

        def fun(z, idx):
            calls.append(idx.copy())
            x = z[:, 0]
            return np.arctan(x)[:, None], (1.0 / (1.0 + x * x))[:, None, None], {"x": x.copy(), "who": idx.astype(float)}

        z, done, store = bn.newton(fun, x0[:, None], np.ones(1), tol=1e-12)
        assert done.all()
        np.testing.assert_array_equal(store["x"], z[:, 0])  # the extras are the returned state's
        np.testing.assert_array_equal(store["who"], np.arange(len(x0)))
        return z[:, 0], calls

    ref = [_reference(x, 1e-12) for x in x0]
    assert max(its for _, its in ref) >= 5
    together, calls = run()
    np.testing.assert_array_equal(together, [x for x, _ in ref])
    assert any(len(np.unique(c)) < len(c) for c in calls)  # a state's several halvings in one call
    monkeypatch.setattr(bn, "TRIALS_AT_ONCE", 1)
    alone, calls_alone = run()
    np.testing.assert_array_equal(alone, together)
    assert all(len(np.unique(c)) == len(c) for c in calls_alone) and len(calls) < len(calls_alone)


@pytest.mark.parametrize("compiled", [True, False])
def test_the_line_search_weighs_the_residuals_by_their_scales(compiled, monkeypatch):
    """(The steps by the compiled small solver, and by numpy's LAPACK where nothing compiles.)  Two uncoupled equations atan(x) = 0 and 1e-5 atan(y) = 0 (a gap [m] beside a force [N]), scales (1, 1e5): one step
    length for both, accepted on the scaled residuals' squared norm atan(x)^2 + atan(y)^2.  From y far out (undamped
    Newton diverges beyond |y| = 1.39) the y equation needs the halvings; weighed unscaled (or by 1/scale) it would be
    left out of the merit and the full steps taken.  The iterates equal a state-by-state reference's written here."""
    x0, y0 = np.linspace(0.1, 0.5, 6), np.linspace(3.0, 12.0, 6)

    def reference(x, y):
        for _ in range(bn.NEWTON_MAX_ITER):
            if max(abs(math.atan(x)), abs(math.atan(y))) < 1e-12:
                return x, y
            dx, dy, m0 = -math.atan(x) * (1 + x * x), -math.atan(y) * (1 + y * y), math.atan(x) ** 2 + math.atan(y) ** 2
            for k in range(bn.LINE_SEARCH_STEPS):
                a = 0.5 ** k
                if math.atan(x + a * dx) ** 2 + math.atan(y + a * dy) ** 2 <= (1 - 1e-4 * a) * m0 or k == bn.LINE_SEARCH_STEPS - 1:
                    x, y = x + a * dx, y + a * dy
                    break
        raise AssertionError("the reference did not converge")

    def fun(z, idx):
        x, y = z[:, 0], z[:, 1]
        jac = np.zeros((len(z), 2, 2))
        jac[:, 0, 0], jac[:, 1, 1] = 1 / (1 + x * x), 1e-5 / (1 + y * y)
        return np.column_stack([np.arctan(x), 1e-5 * np.arctan(y)]), jac, {}

    from planner.model import helpers

    if not compiled:
        monkeypatch.setattr(helpers, "_helper", lambda name: None)
    z, done, _ = bn.newton(fun, np.column_stack([x0, y0]), np.array([1.0, 1e5]), tol=1e-12)
    assert done.all()
    np.testing.assert_allclose(z, [reference(x, y) for x, y in zip(x0, y0)], rtol=0, atol=1e-15)


def test_the_kept_extras_are_each_states_last_accepted_evaluations():
    """The Newton's extras, kept by reference and gathered once at the end: each state's rows from the last
    evaluation that stored it (all rows of a first evaluation, picked rows of later trial evaluations, repeats of a
    state in one of them), NaN for a state never stored; the "unsettled" marks current at every step."""
    kept = bn._Kept(5)
    kept.keep(np.arange(4), {"a": np.arange(4.0)[:, None] * [1.0, 2.0], "unsettled": np.zeros(4)}, slice(None))
    assert kept.unsettled.tolist()[:4] == [0.0] * 4 and math.isnan(kept.unsettled[4])
    trial = {"a": 10 + np.arange(6.0)[:, None] * [1.0, 2.0], "unsettled": np.array([0, 1, 0, 1, 0, 1.0])}
    kept.keep(np.array([2, 0]), trial, np.array([5, 1]))  # state 2 from trial row 5, state 0 from row 1
    assert kept.unsettled.tolist()[:4] == [1.0, 0.0, 1.0, 0.0]
    kept.keep(np.array([2]), {"a": np.array([[-1.0, -2.0]]), "unsettled": np.zeros(1)}, np.array([0]))
    out = kept.gathered()
    np.testing.assert_array_equal(out["a"][:4], [[11.0, 12.0], [1.0, 2.0], [-1.0, -2.0], [3.0, 6.0]])
    assert np.isnan(out["a"][4]).all() and out["unsettled"][:4].tolist() == [1.0, 0.0, 0.0, 0.0]
