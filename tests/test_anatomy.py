
import tomllib

import numpy as np
import pytest

import anatomy
from anatomy import KneeDataError, load_knee, parse_knee

FEIKES_TOML = """
schema = "knee/1"
name = "t"
side = "right"
length_unit = "mm"
[[ligament]]
name = "ACL"
femur = [-27.8, 12.7, 5.0]
tibia = [0.0, -15.2, 0.0]
[[ligament]]
name = "PCL"
femur = [-20.6, -4.3, -15.7]
tibia = [-30.3, -23.7, -2.4]
[[ligament]]
name = "MCL"
femur = [-9.7, 10.2, -42.3]
tibia = [1.2, -67.2, -3.6]
[[contact]]
name = "medial"
kind = "sphere_on_plane"
sphere_centre_femur = [-5.0, 0.6, -22.3]
plane_point_tibia = [-5.0, -20.2, -22.3]
plane_normal_tibia = [0.0, 1.0, 0.0]
[[contact]]
name = "lateral"
kind = "sphere_on_plane"
sphere_centre_femur = [5.0, -0.6, 22.3]
plane_point_tibia = [5.0, -20.2, 22.3]
plane_normal_tibia = [0.0, 1.0, 0.0]
"""


def write(tmp_path, text, name="knee.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bundled_names():
    assert {"feikes2003", "sancisi2017"} <= set(anatomy.bundled_knees())


def test_feikes_lengths_are_reference_distances(feikes):
    # values written beside the data (feikes2003.toml comments): 39.702, 25.443, 87.220 mm; 20.8, 19.6 mm
    lengths = {lig.name: lig.length * 1e3 for lig in feikes.ligaments}
    assert lengths["ACL"] == pytest.approx(39.702, abs=5e-4)
    assert lengths["PCL"] == pytest.approx(25.443, abs=5e-4)
    assert lengths["MCL"] == pytest.approx(87.220, abs=5e-4)
    assert feikes.element("medial").radius == pytest.approx(20.8e-3, abs=1e-9)
    assert feikes.element("lateral").radius == pytest.approx(19.6e-3, abs=1e-9)
    assert feikes.element_names == ("ACL", "PCL", "MCL", "medial", "lateral")


def test_sancisi_given_lengths_and_normalised_normals(tmp_path):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the file's normals are written normalised
        k = load_knee("sancisi2017")
    assert k.element("ACL").length == pytest.approx(40.53e-3)
    assert k.element("medial").radius == pytest.approx(32.32e-3)
    source = {"medial": [0.0675, 0.9896, -0.1273], "lateral": [-0.0881, 0.9942, 0.0617]}  # the source's 4 decimals
    for c in k.contacts:
        assert np.linalg.norm(c.plane_normal_tibia) == pytest.approx(1.0, abs=1e-15)
        want = np.array(source[c.name]) / np.linalg.norm(source[c.name])
        np.testing.assert_allclose(c.plane_normal_tibia, want, atol=1e-9)
    # a file whose normal is not normalised still loads, normalised, with a warning naming the field
    from anatomy.io import bundled_path

    raw = tmp_path / "raw.toml"
    raw.write_text(bundled_path("sancisi2017").read_text().replace("[0.0674976477, 0.9895655142, -0.1272955638]",
                                                                   "[0.0675, 0.9896, -0.1273]"))
    with pytest.warns(UserWarning, match="plane_normal_tibia has norm 1.0000348"):
        load_knee(raw)


def test_geometry_is_frozen(feikes):
    with pytest.raises(Exception):
        feikes.name = "x"
    with pytest.raises(ValueError):
        feikes.ligaments[0].femur[0] = 1.0


def test_units_converted(tmp_path):
    mm = parse_knee(tomllib.loads(FEIKES_TOML))
    text_m = FEIKES_TOML.replace('length_unit = "mm"', 'length_unit = "m"')
    import re

    text_m = re.sub(r"-?\d+\.\d+", lambda m: repr(float(m.group()) / 1000.0), text_m)
    text_m = text_m.replace("[0.0, 0.001, 0.0]", "[0.0, 1.0, 0.0]")  # normals carry no unit
    m = load_knee(write(tmp_path, text_m))
    for a, b in zip(mm.elements, m.elements):
        assert a.name == b.name
    assert m.element("ACL").length == pytest.approx(mm.element("ACL").length, rel=1e-12)


def test_left_knee_is_mirrored_in_z(tmp_path):
    import re

    def flip(match):
        x, y, z = (float(v) for v in match.group(1).split(","))
        return f"[{x}, {y}, {-z}]"

    left = re.sub(r"\[(-?[\d.]+, -?[\d.]+, -?[\d.]+)\]", flip, FEIKES_TOML).replace('side = "right"', 'side = "left"')
    k_left = load_knee(write(tmp_path, left))
    k_right = load_knee(write(tmp_path, FEIKES_TOML, "right.toml"))
    assert k_left.mirrored and not k_right.mirrored
    for a, b in zip(k_left.elements, k_right.elements):
        for field in ("femur", "tibia", "sphere_centre_femur", "plane_point_tibia"):
            if hasattr(a, field):
                np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-15)


def test_sphere_on_sphere_radius_defaults(tmp_path):
    text = FEIKES_TOML.replace('''kind = "sphere_on_plane"
sphere_centre_femur = [-5.0, 0.6, -22.3]
plane_point_tibia = [-5.0, -20.2, -22.3]
plane_normal_tibia = [0.0, 1.0, 0.0]''', '''kind = "sphere_on_sphere"
sphere_centre_femur = [-5.0, 0.6, -22.3]
tibial_centre_tibia = [-5.0, 40.6, -22.3]
radius = 20.0''')
    k = load_knee(write(tmp_path, text))
    c = k.element("medial")
    assert c.kind == "sphere_on_sphere"
    assert c.centre_distance == pytest.approx(40e-3)
    assert c.tibial_radius == pytest.approx(60e-3)


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace('schema = "knee/1"', 'schema = "knee/9"'), "schema"),
    (lambda t: t.replace('length_unit = "mm"', 'length_unit = "inch"'), "length_unit"),
    (lambda t: t.replace('side = "right"', 'side = "up"'), "side"),
    (lambda t: t.replace("femur = [-27.8, 12.7, 5.0]\n", ""), "'femur'"),
    (lambda t: t.replace("femur = [-27.8, 12.7, 5.0]", "femur = [-27.8, 12.7]"), "'femur'"),
    (lambda t: t.replace("femur = [-27.8, 12.7, 5.0]", "femur = [-27.8, nan, 5.0]"), "non-finite"),
    (lambda t: t.replace("femur = [-27.8, 12.7, 5.0]", "femur = [0.0, -15.2, 0.0]"), "coincide"),
    (lambda t: t.replace("tibia = [0.0, -15.2, 0.0]", "tibia = [0.0, -15.2, 0.0]\nlength = -3.0"), "'length'"),
    (lambda t: t.replace("plane_normal_tibia = [0.0, 1.0, 0.0]", "plane_normal_tibia = [0.0, 0.0, 0.0]", 1), "zero vector"),
    (lambda t: t.replace('kind = "sphere_on_plane"', 'kind = "hinge"', 1), "'kind'"),
    (lambda t: t.replace('name = "PCL"', 'name = "ACL"'), "duplicate"),
    (lambda t: t.replace('name = "PCL"', 'name = "PCL"\ncolour = "red"'), "unknown field 'colour'"),
    (lambda t: t.split("[[contact]]")[0], "exactly 5 constraints"),
    (lambda t: t + "\n[[[broken", "malformed TOML"),
])
def test_bad_files_give_one_line_errors(tmp_path, edit, match):
    p = write(tmp_path, edit(FEIKES_TOML))
    with pytest.raises(KneeDataError, match=match) as info:
        load_knee(p)
    assert "\n" not in str(info.value)
    assert str(p) in str(info.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(KneeDataError, match="no such"):
        load_knee(tmp_path / "nope.toml")
    with pytest.raises(KneeDataError, match="not a bundled knee"):
        load_knee("nosuchknee")


def test_unnormalised_normal_warns(tmp_path):
    p = write(tmp_path, FEIKES_TOML.replace("plane_normal_tibia = [0.0, 1.0, 0.0]", "plane_normal_tibia = [0.0, 2.0, 0.0]", 1))
    with pytest.warns(UserWarning, match="normalised"):
        k = load_knee(p)
    assert k.element("medial").radius == pytest.approx(20.8e-3)


def test_footprint_axes_are_unit_and_perpendicular_to_the_normal(tmp_path):
    """A footprint's long axis is the file's direction with its component along the normal removed, normalised
    (feikes2003's femoral axis [0.64, -0.77, 0] has norm 1.0012; here also one tilted out of its plane)."""
    k = load_knee("feikes2003")
    fem = k.footprints["femoral"]
    np.testing.assert_allclose(fem.axis_long, np.array([0.64, -0.77, 0.0]) / np.hypot(0.64, 0.77), atol=1e-15)
    text = FEIKES_TOML + ("[footprint.tibial]\ncentre = [0.0, -15.2, 0.0]\naxis_long = [2.0, 0.5, 0.0]\n"
                          "normal = [0.0, 1.0, 0.0]\nsemi_axes = [9.2, 4.6]\n")
    tib = load_knee(write(tmp_path, text)).footprints["tibial"]
    np.testing.assert_allclose(tib.axis_long, [1.0, 0.0, 0.0], atol=1e-15)  # the normal is Y
