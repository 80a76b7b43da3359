"""The anatomical pictures and the isometry map put things where the clinical numbers say."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def planned():
    from planner.app.case import load_case
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    prob = load_case().problem
    model = PlanModel(prob)
    return solve_plan(prob, model), model


def test_views_place_the_plan_at_its_clinical_position_isotropically(planned):
    """The pictures are in mm on the bone (a tunnel is a circle there) and their grid is the clinical one."""
    from planner.app.anatomy_figures import View

    res, _ = planned
    tib, fem = View(res, "tibial"), View(res, "femoral")
    c = res.clinical
    x, y = tib.percent(tib.uv_xy(res.tibial_uv))[0]
    assert x == pytest.approx(c["tibial"]["ml_width_percent_from_medial"], abs=1e-9)
    assert y == pytest.approx(c["tibial"]["ap_depth_percent_from_anterior"], abs=1e-9)
    x, y = fem.percent(fem.uv_xy(res.femoral_uv))[0]
    assert x == pytest.approx(c["femoral"]["depth_percent_from_deep"], abs=1e-9)
    assert y == pytest.approx(c["femoral"]["height_percent_from_blumensaat"], abs=1e-9)
    for view, uv in ((tib, res.tibial_uv), (fem, res.femoral_uv)):  # a 4.5 mm circle stays a 4.5 mm circle
        pts = view.circle(uv, 4.5e-3)
        r = np.linalg.norm(pts - view.uv_xy(uv)[0], axis=1)
        assert np.allclose(r, 4.5, atol=0.05)


def test_isometry_map_equals_the_batch_length_change(planned):
    from planner.planning.explore import isometry_map

    res, model = planned
    prob = model.problem
    t = prob.tibial_region.plane.to_bone(res.tibial_uv)
    iso = isometry_map(model, t, n=50)
    uv = np.asarray(iso["femoral_uv"])
    f = prob.femoral_region.plane.to_bone(uv)
    _, length, _ = model.batch.evaluate(np.repeat(t[None], len(f), axis=0), f)
    assert np.allclose(iso["length_change_range"], length.max(axis=1) - length.min(axis=1), atol=1e-12)


def test_the_pictures_render(planned):
    from planner.app.anatomy_figures import anatomical_plot, isometry_plot

    res, _ = planned
    for png in (anatomical_plot(res), isometry_plot(res)):
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000
