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
