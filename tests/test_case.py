import numpy as np
import pytest

from anatomy import KneeDataError
from planner.app.case import CaseError, load_case, points_case_path

DEMO = points_case_path().read_text()  # the original method's case: the texts edited below


def write(tmp_path, text):
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


def test_demo_case_loads():
    case = load_case()
    p = case.problem
    assert p.knee.name == "feikes2003" and p.mode == "native"
    assert len(p.flexion) == 19 and np.degrees(p.flexion[-1]) == pytest.approx(90.0)
    assert len(p.tibial_region.exclusions) == 1 and len(p.femoral_region.exclusions) == 1
    # the native insertions are excluded: the typical clinical case
    from planner.graft.exact import native_insertions

    t0, f0 = native_insertions(p.knee)
    assert not p.tibial_region.contains(p.tibial_region.plane.to_plane(t0))
    assert not p.femoral_region.contains(p.femoral_region.plane.to_plane(f0))


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace('schema = "aclplan-case/1"', 'schema = "case/0"'), "schema"),
    (lambda t: t.replace('mode = "native" ', 'mode = "elastic" '), "'mode'"),
    (lambda t: t.replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90"'), "flexion_deg"),
    (lambda t: t.replace('knee = "feikes2003"', 'knee = "nosuch.toml"'), "no such knee file"),
    (lambda t: t.replace("semi_axes_mm = [15.0, 9.0]", "semi_axes_mm = [15.0]"), "semi_axes_mm"),
    (lambda t: t.replace('shape = "ellipse"', 'shape = "circle"', 1), "'shape'"),
    (lambda t: t.replace("[femoral_region]", "[femoral_zone]"), "unknown field 'femoral_zone'"),
    (lambda t: t.replace("radius_mm = 2.0", "radius_mm = -2.0"), "radius_mm"),
    (lambda t: t.replace("semi_axes_mm = [15.0, 9.0]", "semi_axes_mm = [9.0, 4.0]"), "region is empty"),
    (lambda t: t + '\n[reference]\nflexion_deg = [0.0, 60.0]\nforce_N = [80.0, 60.0]\n', "covers 0-60 deg"),
    (lambda t: t + '\n[[candidate]]\ntibial_mm = [30.0, -15.2, 0.0]\nfemoral_mm = [-30.0, 12.7, 5.0]\n',
     "tibial insertion lies 15.000 mm outside the tibial region"),
    (lambda t: t + '\n[[candidate]]\ntibial_mm = [12.0, -14.2, 0.0]\nfemoral_mm = [-30.0, 12.7, 5.0]\n',
     "off the tibial region's plane"),
    (lambda t: t.replace("[objective]", "[objective]\nweights = [1.0, 2.0]"), "weights"),
    (lambda t: t.replace("[objective]", "[objective]\nweights = [" + ", ".join(["-1.0"] + ["1.0"] * 18) + "]"),
     "'weights' must be non-negative and not all zero"),
    (lambda t: t.replace("[objective]", "[objective]\nweights = [" + ", ".join(["0.0"] * 19) + "]"),
     "'weights' must be non-negative and not all zero"),
    (lambda t: t.replace("tibial_region]", "tibial_regio]", 1), "unknown field"),
    (lambda t: t + "\n[[[", "malformed TOML"),
])
def test_bad_cases_name_the_field(tmp_path, edit, match):
    p = write(tmp_path, edit(DEMO))
    with pytest.raises((CaseError, KneeDataError), match=match) as info:
        load_case(p)
    assert "\n" not in str(info.value)


def test_custom_plane_polygon_and_reference(tmp_path):
    text = DEMO.replace('''[tibial_region]
shape = "ellipse"
centre_mm = [0.0, 0.0]
axis = [1.0, 0.0]
semi_axes_mm = [15.0, 9.0]
exclude_native = true''', '''[tibial_region]
plane = "custom"
origin_mm = [0.0, -15.2, 0.0]
axis_u = [1.0, 0.0, 0.0]
axis_v = [0.0, 0.0, 1.0]
shape = "polygon"
vertices_mm = [[-14, -8], [14, -8], [14, 8], [-14, 8]]
[[tibial_region.exclude]]
shape = "native"
native_scale = 1.2''') + '''
[reference]
flexion_deg = [0.0, 90.0]
force_N = [90.0, 45.0]
source = "test curve"

[[candidate]]
name = "surgeon"
tibial_mm = [12.0, -15.2, 0.0]
femoral_mm = [-22.69, 6.55, 5.0]
'''
    case = load_case(write(tmp_path, text))
    p = case.problem
    assert p.tibial_region.base.kind == "polygon"
    assert p.tibial_region.exclusions[0].semi_axes[0] == pytest.approx(9.2e-3 * 1.2)
    np.testing.assert_allclose(p.reference, np.interp(np.degrees(p.flexion), [0, 90], [90, 45]))
    assert p.reference_label == "test curve"
    assert case.problem.candidates[0].name == "surgeon"


def test_the_case_load_point_is_read_in_mm_and_a_footprint_plane_is_u_long_axis_v_normal_cross_u(tmp_path):
    """load_point_mm = [5, -30, 2] is (0.005, -0.030, 0.002) m in the tibia frame (a right knee); the tibial
    footprint's plane of feikes2003 (normal +Y, long axis +X) has v = normal x u = -Z, by hand."""
    from planner.app.case import demo_case_path, footprint_plane

    text = demo_case_path().read_text()
    assert "load_point_mm" not in text
    text = text.replace("load_N = 110.0", "load_N = 110.0\nload_point_mm = [5.0, -30.0, 2.0]", 1)
    p = load_case(write(tmp_path, text)).problem
    np.testing.assert_allclose(p.load.point_tibia, [0.005, -0.030, 0.002], atol=1e-15)
    plane = footprint_plane(p.knee, "tibial")
    np.testing.assert_allclose(plane.e_u, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(plane.e_v, [0.0, 0.0, -1.0], atol=1e-15)


def test_weights_below_one_and_the_objectives_defaults(tmp_path):
    """Weights need only be non-negative with one positive (0.5 and 0 are weights); without them the objective weighs
    every angle alike, has no isometry or ATT term and allows compression."""
    p = load_case(write(tmp_path, DEMO)).problem
    assert p.objective.weights is None and p.objective.att_weight == 0.0 and p.objective.isometry_weight == 0.0
    assert not p.objective.tension_only and p.objective.kind == "least_squares"
    w = [0.5] * 18 + [0.0]
    q = load_case(write(tmp_path, DEMO.replace("[objective]", "[objective]\nweights = [" + ", ".join(map(str, w)) + "]"))).problem
    assert q.objective.weights == tuple(w)
