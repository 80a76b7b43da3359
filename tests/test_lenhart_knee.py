"""The bundled measured knee lenhart2015: built by the importer from the vendored model and meshes (and up to
date), its strands as published, its contact fits and landmarks recomputed here from the meshes, and its rigid
version moving over 0-90 deg near the compliant knee's passive motion."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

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
