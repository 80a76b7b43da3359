"""The plan's cautions about landmark error (planner.planning.summary.landmark_cautions): what the verdict's checks,
made at the landmarks as laid, do not say."""

from types import SimpleNamespace

import numpy as np

from planner.planning.summary import landmark_cautions

PROB = SimpleNamespace(max_rms_force_error=10.0)


def _zone(rec, failed, samples=4, reason="the intact compliant knee fails at 45 deg"):
    return {"expected": {"mean": np.array([38.06, rec]), "samples": samples, "sigma": 1e-3, "failed": failed,
                         "reason": reason}}


def test_an_expected_force_match_beyond_the_limit_on_few_knees_gives_two_cautions_with_their_figures():
    """lenhart2015_compliant's situation: ACCEPTABLE at the landmarks as laid, 35.52 N expected at the recommendation
    under 1 mm landmark error against the 10 N limit, 3 of 4 sampled knees failed."""
    got = landmark_cautions(PROB, _zone(35.52, 3))
    assert len(got) == 2
    assert got[0].startswith("under landmark error (1 mm SD, 1 of 4 sampled knees)")
    assert "35.52 N, beyond the verdict's force-match limit of 10 N" in got[0]
    assert got[1].startswith("3 of the 4 knees") and "(the intact compliant knee fails at 45 deg)" in got[1]
    assert got[1].endswith("rests on 1")


def test_no_caution_where_the_expectation_keeps_the_limit_on_at_least_half_the_knees():
    assert landmark_cautions(PROB, _zone(9.99, 2)) == []
    assert landmark_cautions(PROB, _zone(10.0, 0)) == []  # at the limit: the verdict's own "at most"
    assert len(landmark_cautions(PROB, _zone(10.01, 0))) == 1
    assert landmark_cautions(PROB, None) == [] and landmark_cautions(PROB, {}) == []  # no zone, no expectation
    only = landmark_cautions(PROB, _zone(np.nan, 4))  # every knee failed: no expected error, the failures said
    assert len(only) == 1 and only[0].startswith("4 of the 4 knees") and only[0].endswith("rests on 0")


def test_the_bundled_demo_plan_has_no_landmark_caution():
    """The rigid demo's recommendation keeps the limit in expectation on every sampled knee (README: 59 of 61 noisy
    plans ACCEPTABLE): its cautions name nothing of landmark error."""
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    plan = solve_plan(load_case().problem)
    e = plan.zone.get("expected") if plan.zone else None
    assert e is not None and e["failed"] == 0
    assert not any("landmark" in w for w in plan.warnings)
