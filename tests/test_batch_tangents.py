"""The batch's tangents by the implicit function theorem (planner.graft.batch_tangents) against central differences of
whole batch solves (each a Newton from the intact knee, an independent route to the same derivatives), on the generic
knee and on the measured one with its strands over ellipsoids and a cylinder.  (Against the graft Function's exact
Jacobian: tests/test_linearised.py.)"""

import math
import warnings

import numpy as np
import pytest

from anatomy import load_knee
from planner.graft.batch_tangents import tangents
from planner.graft.compliant_batch import CompliantBatch
from planner.graft.exact import native_insertions

K, T = 171e3, 70.0
#: the moves: the tibial insertion along x, the femoral one along (0, 0.6, 0.8), the pretension, the fixation angle
MOVES = np.zeros((4, 8))
MOVES[0, :3], MOVES[1, 3:6], MOVES[2, 6], MOVES[3, 7] = [1.0, 0.0, 0.0], [0.0, 0.6, 0.8], 1.0, 1.0
STEPS = np.array([1e-7, 1e-7, 1e-2, 1e-5])  # the equations' differences (planner.planning.batch_curves.H)
WHOLE = np.array([1e-5, 1e-5, 1e-1, 1e-4])  # whole solves': above their Newton's noise (1e-7 N / step)


def _case(name, grid_deg, fixation_deg, offset=(1e-3, -0.5e-3, 0.7e-3)):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee(name)
    batch = CompliantBatch(knee, np.radians(grid_deg), math.radians(fixation_deg))
    t, f = native_insertions(knee)
    return batch, t + np.asarray(offset), f


def _whole_differences(batch, t, f, moves, steps):
    cols = []
    for mv, h in zip(moves, steps):
        out = []
        for s in (1.0, -1.0):
            r = batch.solve((t + s * h * mv[:3])[None], (f + s * h * mv[3:6])[None], K, T + s * h * mv[6], s * h * mv[7])
            assert r.ok[0]
            out.append(np.concatenate([r.graft_force[0], r.att[0], r.states[0]]))
        cols.append((out[0] - out[1]) / (2.0 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("name, grid, fixation, moves", [
    ("sancisi2017", [0.0, 30.0, 60.0, 90.0], 22.0, [0, 1, 2, 3]),
    ("lenhart2015", [0.0, 10.0, 20.0, 30.0, 40.0, 50.0], 30.0, [0, 1, 3]),
])
def test_the_tangents_equal_whole_solves_differences(name, grid, fixation, moves):
    """d(force, ATT, every state)/d(insertions, pretension, fixation) of one pair: each column within 1e-4 of its
    largest entry of central differences of whole batch solves (their own error ~1e-5: Newton noise over the step and
    the step's square), force and ATT rows and the states' alike."""
    batch, t, f = _case(name, grid, fixation)
    res = batch.solve(t[None], f[None], K, T)
    assert res.ok[0]
    got = tangents(batch, t, f, K, T, 0.0, res.states[0], MOVES[moves], STEPS[moves])
    want = _whole_differences(batch, t, f, MOVES[moves], WHOLE[moves])
    n = len(grid)
    for c in range(len(moves)):
        scale = np.abs(want[:, c]).max()
        assert scale > 0
        for rows, what in ((slice(0, n), "force"), (slice(n, 2 * n), "ATT"), (slice(2 * n, None), "states")):
            err = np.abs(got[rows, c] - want[rows, c]).max()
            assert err <= 1e-4 * max(np.abs(want[rows, c]).max(), 1e-3 * scale), (name, moves[c], what, err)


def test_the_tangents_are_at_the_pairs_own_fixation_offset():
    """A pair solved 3 deg off the batch's fixation (an offset, as the optimiser's fixation moves): its tangents from
    that batch equal those from a batch built at the pair's own fixation, to 1e-6 of each column's largest entry."""
    batch, t, f = _case("sancisi2017", [0.0, 30.0, 60.0, 90.0], 22.0)
    own = CompliantBatch(batch.knee, batch.flexion, math.radians(25.0))
    res = own.solve(t[None], f[None], K, T)
    a = tangents(batch, t, f, K, T, math.radians(3.0), res.states[0], MOVES, STEPS)
    b = tangents(own, t, f, K, T, 0.0, res.states[0], MOVES, STEPS)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.abs(b).max())
