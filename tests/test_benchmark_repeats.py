"""The benchmark's repeated batch solves: the figure is the median of the solves, and a batch solving the same pairs
again gives the same numbers (what it keeps of one solve for the next changes no result)."""

import math

import numpy as np


def test_time_batch_reports_the_median_of_its_solves_and_each_solve_gives_the_same_forces(sancisi, monkeypatch):
    from planner.graft import compliant_batch as cb
    from studies.benchmark_compliant import time_batch

    grid = np.radians([0.0, 30.0, 60.0])
    solved = []
    original = cb.CompliantBatch.solve

    def spy(self, *args, **kwargs):
        res = original(self, *args, **kwargs)
        solved.append(res)
        return res

    monkeypatch.setattr(cb.CompliantBatch, "solve", spy)
    setup, rate, res, (tt, ff), rates = time_batch(sancisi, grid, 6, repeats=3)
    assert len(rates) == 3 and len(solved) == 3 and res is solved[-1]
    assert rate == sorted(rates)[1] and setup > 0.0 and all(r > 0.0 for r in rates)
    assert tt.shape == ff.shape == (6, 3) and res.ok.all()
    for other in solved[:-1]:  # the same pairs solved again: the same numbers, to the bit
        np.testing.assert_array_equal(other.graft_force, res.graft_force)
        np.testing.assert_array_equal(other.ok, res.ok)
    fresh = cb.CompliantBatch(sancisi, grid, math.radians(30.0)).solve(tt, ff, 171e3, 90.0)  # a batch of its own
    np.testing.assert_allclose(fresh.graft_force, res.graft_force, rtol=0.0, atol=1e-9)
