"""The bundled measured knee lenhart2015: built by the importer from the vendored model and meshes (and up to
date), its strands as published, its contact fits and landmarks recomputed here from the meshes, and its rigid
version moving over 0-90 deg near the compliant knee's passive motion."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from anatomy.io import bundled_path
from conftest import load_quiet

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "anatomy" / "sources" / "lenhart2015"


@pytest.fixture(scope="module")
def knee():
    return load_quiet("lenhart2015")


@pytest.mark.slow
def test_the_bundled_file_is_what_the_builder_makes():
    from studies.lenhart2015.make_knee import OUT, build

    assert OUT.read_text() == build(), "regenerate: python -m studies.lenhart2015.make_knee"


def test_licence_and_notice_travel_with_the_data():
    notice = (SOURCE / "NOTICE").read_text()
    assert "OpenSim-JAM" in notice and "Apache" in notice and "meshes" in notice
    assert "Apache License" in (SOURCE / "LICENSE").read_text()
    assert "SHA-256" in (ROOT / "anatomy" / "data" / "lenhart2015.toml").read_text()


def test_the_strands_are_the_published_ones(knee):
    """Every Blankevoort1991Ligament of the .osim that joins femur and tibia, stiffness and slack length as
    written in the XML (read here by a regular expression, not the importer)."""
    text = (SOURCE / "lenhart2015.osim").read_text()
    fibres = {f.name: f for f in knee.fibres}
    assert len(fibres) == 55
    for name, f in fibres.items():
        block = text[text.index(f'<Blankevoort1991Ligament name="{name}">'):]
        block = block[:block.index("</Blankevoort1991Ligament>")]
        k = float(re.search(r"<linear_stiffness>([^<]+)<", block).group(1))
        l0 = float(re.search(r"<slack_length>([^<]+)<", block).group(1))
        assert f.stiffness == k and f.slack_length == pytest.approx(l0, rel=1e-9, abs=1e-12)
    assert {f.wrap for f in knee.fibres} == {"", "Capsule_r", "Med_Lig_r", "Med_LigP_r"}
    assert knee.wraps["Capsule_r"].kind == "cylinder" and knee.wraps["Capsule_r"].side == "femur"


def test_contact_fits_recomputed_from_the_meshes(knee):
    """The file's spheres and plane against the mesh triangles of the documented regions, recomputed here: RMS
    residuals as the file's comments state, and the gap at the MRI pose (frames coinciding)."""
    from anatomy import mesh_fits as mf
    from anatomy.meshes import read_stl

    fem = read_stl(SOURCE / "meshes" / "lenhart2015-R-femur-subchondral-bone.stl")
    cart = read_stl(SOURCE / "meshes" / "lenhart2015-R-tibia-cartilage.stl")
    med, lat = knee.contacts
    for c, side in ((med, "medial"), (lat, "lateral")):
        z = fem.centroids[:, 2] * (1 if side == "lateral" else -1)
        n = fem.normals
        pts = fem.centroids[(z > 12e-3) & ((n[:, 1] < -0.5) | (n[:, 0] < -0.5)) & (fem.centroids[:, 0] < 25e-3)
                            & (fem.centroids[:, 1] < 12e-3)]
        res = np.linalg.norm(pts - c.sphere_centre_femur, axis=1) - (c.radius - mf.CARTILAGE)
        assert abs(np.mean(res)) < 0.05e-3 and np.sqrt(np.mean(res ** 2)) < 1.6e-3
    top = cart.centroids[cart.normals[:, 1] > 0.7]
    medial = top[top[:, 2] < -5e-3]
    disc = medial[np.hypot(*(medial[:, [0, 2]] - medial[:, [0, 2]].mean(axis=0)).T) < 12e-3]
    res = med.tibial_radius - np.linalg.norm(disc - med.tibial_centre_tibia, axis=1)
    assert np.sqrt(np.mean(res ** 2)) < 0.7e-3 and med.tibial_radius > 0.04  # concave, R ~ 54 mm
    gap_m = med.tibial_radius - np.linalg.norm(med.sphere_centre_femur - med.tibial_centre_tibia) - med.radius
    gap_l = lat.plane_normal_tibia @ (lat.sphere_centre_femur - lat.plane_point_tibia) - lat.radius
    assert -2.0e-3 < gap_m < 0.0 and -2.0e-3 < gap_l < 0.0  # the MRI pose: cartilage in contact, the fits overlap ~1-2 mm
    text = (ROOT / "anatomy" / "data" / "lenhart2015.toml").read_text()
    assert f"medial {gap_m * 1e3:.2f} mm, lateral {gap_l * 1e3:.2f} mm" in text


def test_landmarks_and_the_native_footprint_in_the_clinical_grids(knee):
    """Plateau depth against Staeubli and Rauschning (51.0 +- 5.8 mm, clinical_criteria.md [T2]); Blumensaat's line
    at the laid 37.5 deg to the shaft; where the native ACL centre then falls (printed: the laid roof is not this
    knee's own, which the meshes do not show)."""
    from planner.planning.clinical import LateralView, tibial_percent

    lm = knee.landmarks
    depth = np.linalg.norm(lm["plateau_anterior_tibia"] - lm["plateau_posterior_tibia"])
    assert 0.0452 <= depth <= 0.0568
    view = LateralView(knee)
    assert math.degrees(math.acos(-view.line[1])) == pytest.approx(37.5, abs=1e-6) and view.line[0] > 0  # rising posteriorly
    t, h = view.coordinates(knee.footprints["femoral"].centre)
    tib = tibial_percent(knee, knee.footprints["tibial"].centre)
    print(f"native ACL: femoral {100 * t / view.length:.1f} % depth (from the deep end), {100 * h / view.height:.1f} % "
          f"height (Bernard and Hertel: 24.8 %, 28.5 %); tibial {tib['ap_depth_percent_from_anterior']:.1f} % AP "
          f"(Amis-Jakob 40.9 %), {tib['ml_width_percent_from_medial']:.1f} % ML")
    assert 0 < h < view.height and 0 < t < view.length  # below the laid roof, within the grid


def test_the_rigid_version_moves_over_0_90_near_the_compliant_passive_motion(knee):
    from planner.model.isometric import passive_motion
    from planner.model.kinematics import KneeMotion

    motion = KneeMotion(knee)
    lo, hi = motion.reachable_range
    assert lo <= 0.0 and hi >= math.radians(90)
    flex = np.radians(np.arange(0, 95, 5))
    states = passive_motion(knee, flex)
    dist = [np.linalg.norm(p.p - s.q[2:5]) for p, s in zip(motion.poses(flex), states)]
    assert max(dist) < 6e-3  # the drawer's "held at rest" allowance
    for lig in knee.ligaments:  # each link is (nearly) isometric along the compliant motion
        lengths = [np.linalg.norm(lig.femur - (s.q[2:5] + s.R @ lig.tibia)) for s in states]
        assert max(lengths) - min(lengths) < 3e-3 and abs(lengths[0] - lig.length) < 1e-9


def test_the_knee_written_as_a_left_knee_reads_back_with_the_same_strands_and_wraps(knee, tmp_path):
    """lenhart2015 written as a LEFT knee (its file mirrored in z: points, wrap centres and axes) and read back: the
    loader's right-knee frame holds the same geometry, so every strand -- the 24 over cylinders and ellipsoids
    included -- has the same length at 200 random poses (to the file's 9 digits)."""
    from dataclasses import replace

    from anatomy.writer import knee_toml
    from planner.model import compliant_kkt as kkt

    path = tmp_path / "left.toml"
    path.write_text(knee_toml(replace(knee, side="left", mirrored=True), ["lenhart2015 as a left knee"]))
    text = path.read_text()
    assert 'side = "left"' in text
    left = load_quiet(str(path))
    assert left.mirrored and [f.name for f in left.fibres] == [f.name for f in knee.fibres]
    rng = np.random.default_rng(5)
    n = 200
    theta = rng.uniform(0.0, math.radians(100.0), n)
    q = np.column_stack([rng.uniform(-0.09, 0.09, (n, 2)), rng.uniform(-0.006, 0.006, (n, 3))])
    a = kkt.fibre_lengths(kkt.Fixed.of(knee, knee.fibres), theta, q)
    b = kkt.fibre_lengths(kkt.Fixed.of(left, left.fibres), theta, q)
    wrapped = [i for i, f in enumerate(knee.fibres) if f.wrap]
    assert len(wrapped) == 24
    straight = kkt.fibre_lengths(kkt.Fixed.of(knee, tuple(replace(f, wrap="") for f in knee.fibres)), theta, q)
    assert np.max(np.abs(a - straight)[:, wrapped]) > 1e-4  # the wraps bend these paths at these poses
    np.testing.assert_allclose(b, a, atol=1e-10, rtol=0)


@pytest.mark.parametrize("bad", ["[25, 5.4]", "[25, -5.4, 5.3]", "[25, 5.4, 5.3, 1]", "[25, 0, 5.3]"])
def test_an_ellipsoid_wrap_needs_three_positive_semi_axes(tmp_path, bad):
    from anatomy import KneeDataError, load_knee

    text = bundled_path("lenhart2015").read_text().replace("semi_axes = [25, 5.4, 5.3]", f"semi_axes = {bad}", 1)
    (tmp_path / "k.toml").write_text(text)
    with pytest.raises(KneeDataError, match="semi_axes") as err:
        load_knee(tmp_path / "k.toml")
    assert "\n" not in str(err.value)


def test_the_compliance_load_point_and_a_fibres_default_reference_strain_read_in_si(tmp_path):
    """load_point_mm = [5, -100, 2] reads as (0.005, -0.1, 0.002) m; a fibre given neither reference_strain nor
    slack_length is at zero strain at the reference pose: its slack length is the distance of its listed points."""
    from anatomy import load_knee

    text = bundled_path("lenhart2015").read_text().replace("load_point_mm = [0, 0, 0]", "load_point_mm = [5, -100, 2]", 1)
    first = text.index("[[fibre]]")
    head, fibre = text[:first], text[first:]
    for key in ("reference_strain", "slack_length"):
        line = next(x for x in fibre.splitlines() if x.startswith(key))
        fibre = fibre.replace(line + "\n", "", 1)
    (tmp_path / "k.toml").write_text(head + fibre)
    k = load_knee(tmp_path / "k.toml")
    np.testing.assert_allclose(k.compliance.load_point_tibia, [0.005, -0.1, 0.002], atol=1e-15)
    fb = k.fibres[0]
    assert fb.name == "MCLd1" and fb.reference_strain == 0.0
    assert fb.slack_length == pytest.approx(np.linalg.norm(np.subtract([-1.7455, -0.45737, -37.269],
                                                                       [-0.21515, -31.853, -31.379])) * 1e-3, abs=1e-12)
