"""Patient-specific knees from scan landmarks (``aclplan knee build``) and plans back to the scan."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from anatomy.build import BuildError
from anatomy.fits import FitError, fit_outline, fit_plane, fit_sphere
from anatomy.markups import MarkupsError, read_markups
from anatomy.patient import build_knee, similarity
from anatomy.synthetic import SUPINE, markups_document
from conftest import load_quiet, random_rotation, run_cli
from planner.app.plan_markups import from_scan, to_scan
from planner.model.simulate import simulate

GRID = np.radians(np.arange(0.0, 91.0, 15.0))


def write(tmp_path, doc, name="p.mrk.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


@pytest.fixture(scope="module")
def feikes():
    return load_quiet("feikes2003")


# -- fits ------------------------------------------------------------------------------------
def test_sphere_plane_and_outline_fits_recover_known_shapes():
    rng = np.random.default_rng(0)
    c, r = np.array([0.01, -0.02, 0.03]), 0.021
    d = rng.normal(size=(30, 3))
    d[:, 1] = -np.abs(d[:, 1])  # a cap, as picked on a condyle
    pts = c + r * d / np.linalg.norm(d, axis=1)[:, None]
    s = fit_sphere(pts)
    assert np.allclose(s.centre, c, atol=1e-12) and s.radius == pytest.approx(r, abs=1e-12) and s.rms < 1e-12
    noisy = fit_sphere(pts + 2e-4 * rng.normal(size=pts.shape))
    assert np.linalg.norm(noisy.centre - c) < 1e-3 and abs(noisy.radius - r) < 1e-3 and 1e-4 < noisy.rms < 3e-4
    n = np.array([0.1, 1.0, 0.2]) / np.linalg.norm([0.1, 1.0, 0.2])
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    plane = c + rng.normal(size=(8, 1)) * u + rng.normal(size=(8, 1)) * v
    p = fit_plane(plane)
    assert abs(abs(p.normal @ n) - 1) < 1e-12 and p.rms < 1e-12
    # noisy: the RMS distance to the fitted plane is the least singular value of the centred points over sqrt(N)
    bumpy = plane + 3e-4 * rng.normal(size=(8, 1)) * n
    q = fit_plane(bumpy)
    assert q.rms == pytest.approx(np.linalg.svd(bumpy - bumpy.mean(axis=0))[1][2] / np.sqrt(8), rel=1e-9)
    assert 5e-5 < q.rms < 1e-3
    phi = 2 * math.pi * np.arange(24) / 24
    e = fit_outline(c + 9e-3 * np.cos(phi)[:, None] * u + 4e-3 * np.sin(phi)[:, None] * v)
    assert e.semi_axes == pytest.approx((9e-3, 4e-3), rel=1e-12) and abs(abs(e.axis_long @ u) - 1) < 1e-12


@pytest.mark.parametrize("fit, pts, match", [
    (fit_sphere, np.eye(3), "at least 4"), (fit_plane, np.eye(3)[:2], "at least 3"),
    (fit_plane, np.outer(np.arange(5.0), [1.0, 2.0, 3.0]), "collinear"),
    (fit_sphere, np.column_stack([np.random.default_rng(1).normal(size=(6, 2)), np.zeros(6)]), "coplanar"),
    (fit_sphere, np.column_stack([np.random.default_rng(2).normal(size=(6, 2)), np.zeros(6)]) + [10.0, 10.0, 5.0], "coplanar"),
    (fit_sphere, np.full((5, 3), 0.02), "coincide"),
    (fit_plane, np.outer(np.arange(5.0), [1.0, 2.0, 3.0]) + [4.0, -7.0, 2.0], "collinear")])
def test_fits_refuse_points_that_do_not_determine_the_shape(fit, pts, match):
    with pytest.raises(FitError, match=match):
        fit(pts)


def test_the_fewest_points_that_determine_a_sphere_and_a_plane_are_enough():
    """Four points of a sphere (radius 2 about (1, 2, 3), a regular tetrahedron's corners) give it exactly; three
    points give their plane."""
    tet = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / math.sqrt(3.0)
    sp = fit_sphere(np.array([1.0, 2.0, 3.0]) + 2.0 * tet)
    np.testing.assert_allclose(sp.centre, [1, 2, 3], atol=1e-9)
    assert sp.radius == pytest.approx(2.0, abs=1e-9)
    pl = fit_plane([[0.0, 0, 1], [1, 0, 1], [0, 1, 1]])
    np.testing.assert_allclose(np.abs(pl.normal), [0, 0, 1], atol=1e-12)
    assert pl.rms == pytest.approx(0.0, abs=1e-15)


def test_similarity_transform_is_exact_on_a_similar_copy():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(6, 3))
    rot, t = random_rotation(rng), rng.normal(size=3)
    s, r, tt = similarity(src, 1.3 * src @ rot.T + t)
    assert s == pytest.approx(1.3, rel=1e-12) and np.allclose(r, rot, atol=1e-12) and np.allclose(tt, t, atol=1e-12)


# -- frame invariance -------------------------------------------------------------------------
@pytest.mark.parametrize("seed, side, system, units", [(0, "right", "LPS", "mm"), (1, "left", "RAS", "um"),
                                                         pytest.param(2, "right", "RAS", "um", marks=pytest.mark.slow),
                                                         pytest.param(3, "left", "LPS", "mm", marks=pytest.mark.slow)])
def test_knee_from_exact_landmarks_is_the_same_knee(tmp_path, feikes, seed, side, system, units):
    """Any rigid placement in the scanner, LPS or RAS, mm or um, right or mirrored left: the built knee
    has the original's forces to 1e-6 relative (the original mirrored for a left knee: same numbers)."""
    rng = np.random.default_rng(seed)
    doc = markups_document(feikes, random_rotation(rng), rng.normal(0, 0.2, 3), side, system, units)
    built = build_knee(read_markups(write(tmp_path, doc)))
    assert built.side_detected == side and built.knee.side == side
    assert built.scan_flexion == pytest.approx(feikes.reference_flexion, abs=1e-9)
    a, b = simulate(feikes, GRID), simulate(built.knee, GRID)
    assert np.allclose(b.forces, a.forces, rtol=1e-6, atol=1e-6 * np.abs(a.forces).max())
    for w, fp in feikes.footprints.items():
        got = built.knee.footprints[w]
        assert np.allclose(got.centre, fp.centre, atol=1e-9) and np.allclose(got.axis_long, fp.axis_long, atol=1e-9)
        assert np.allclose(got.semi_axes, fp.semi_axes, rtol=1e-9)


@pytest.mark.slow
def test_the_plan_on_a_built_knee_is_the_plan_on_the_original(tmp_path, feikes):
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    rng = np.random.default_rng(5)
    doc = markups_document(feikes, random_rotation(rng), rng.normal(0, 0.2, 3), "left", "RAS", "mm")
    knee = build_knee(read_markups(write(tmp_path, doc))).knee
    prob = load_case().problem
    built_prob = replace(prob, knee=knee)
    a, b = solve_plan(prob), solve_plan(built_prob)
    assert b.deviation == pytest.approx(a.deviation, rel=1e-6)
    # the left knee's file frame is the right one's mirror image
    assert np.allclose(b.tibial_insertion_tibia * [1, 1, -1], a.tibial_insertion_tibia, atol=1e-8)
    assert np.allclose(b.femoral_insertion_femur * [1, 1, -1], a.femoral_insertion_femur, atol=1e-8)


def test_noisy_landmarks_give_a_nearby_knee(tmp_path, feikes):
    """0.5 mm of noise on every landmark: insertions within 2 mm, the ACL force within 15 N (measured
    worst of five seeds: 7.5 N of 151 N; the rigid model is that sensitive, see studies.sensitivity)."""
    doc = markups_document(feikes, SUPINE, np.zeros(3), "right", noise=0.5e-3, rng=np.random.default_rng(11))
    knee = build_knee(read_markups(write(tmp_path, doc))).knee
    for lig, orig in zip(knee.ligaments, feikes.ligaments):
        assert np.linalg.norm(lig.femur - orig.femur) < 2e-3 and np.linalg.norm(lig.tibia - orig.tibia) < 2e-3
    a, b = simulate(feikes, GRID), simulate(knee, GRID)
    assert np.max(np.abs(a.forces[:, 0] - b.forces[:, 0])) < 15.0


def test_scan_flexion_is_measured_and_becomes_the_reference(tmp_path, feikes):
    from planner.model.kinematics import KneeMotion

    pose = KneeMotion(feikes).pose(math.radians(20.0))
    doc = markups_document(feikes, SUPINE, np.zeros(3), "right", pose=(pose.R, pose.p))
    built = build_knee(read_markups(write(tmp_path, doc)))
    assert math.degrees(built.scan_flexion) == pytest.approx(20.0, abs=1e-6)


# -- template, markups back ---------------------------------------------------------------------
def test_template_fills_missing_landmarks_and_says_so(tmp_path, feikes):
    doc = markups_document(feikes, SUPINE, np.zeros(3), "left")
    cps = doc["markups"][0]["controlPoints"]
    doc["markups"][0]["controlPoints"] = [c for c in cps if c["label"] not in ("MCL_femur", "MCL_tibia", "PCL_tibia")]
    with pytest.raises(BuildError, match="missing landmarks: pcl_tibia, mcl_femur, mcl_tibia"):
        build_knee(read_markups(write(tmp_path, doc)), side="left")
    built = build_knee(read_markups(write(tmp_path, doc)), template=feikes, side="left")
    assert set(built.from_template) >= {"mcl_femur", "mcl_tibia", "pcl_tibia"}
    assert any("FROM THE TEMPLATE" in line and "mcl_femur" in line for line in built.provenance)
    a, b = simulate(feikes, GRID), simulate(built.knee, GRID)  # the template is the same knee: exact
    assert np.allclose(b.forces, a.forces, rtol=1e-6, atol=1e-6 * np.abs(a.forces).max())
    assert len(built.knee.fibres) == len(feikes.fibres)


@pytest.mark.parametrize("system, units", [("LPS", "mm"), ("RAS", "um")])
def test_plan_markups_round_trip_to_the_scan_frame(tmp_path, feikes, system, units):
    from anatomy.markups import ScanFrame, fiducials_document

    rng = np.random.default_rng(4)
    doc = markups_document(feikes, random_rotation(rng), rng.normal(0, 0.1, 3), "left", system, units)
    built = build_knee(read_markups(write(tmp_path, doc)))
    scan = built.knee.scan
    x = rng.normal(0, 0.02, (5, 3))
    assert np.allclose(from_scan(scan, to_scan(scan, x)), x, atol=1e-12)
    # the ACL's femoral insertion goes back to where it was picked
    picked = read_markups(write(tmp_path, doc)).fiducials()["ACL_femur"]
    acl = built.knee.to_file_frame(built.knee.ligaments[0].femur)
    assert np.allclose(to_scan(scan, acl)[0], picked, atol=1e-12)
    out = write(tmp_path, fiducials_document({"p": to_scan(scan, acl)[0]}, ScanFrame(system, units), "plan"), "plan.mrk.json")
    back = read_markups(out)
    assert back.frame == ScanFrame(system, units) and np.allclose(back.fiducials()["p"], picked, atol=1e-12)


def _same_document(a, b, where):
    """Two JSON documents equal: the same structure and strings, numbers to 1e-12 relative."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _same_document(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same_document(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12), (where, a, b)
    else:
        assert a == b, where


@pytest.mark.slow
def test_example_patient_end_to_end(tmp_path):
    """The shipped example is what its script makes (its numbers to 1e-12 relative: the pose's last bits differ between
    processors); build -> plan -> plan.mrk.json in the scan frame."""
    from studies.example_patient.make import HERE, make

    files = make(tmp_path)
    for f in files:
        made, shipped = f.read_text(), (HERE / "data" / f.name).read_text()
        if f.suffix == ".json":
            _same_document(json.loads(made), json.loads(shipped), f.name)
        else:
            assert made == shipped, f.name
    r = run_cli("knee", "build", str(tmp_path / "patient.mrk.json"), "--out", str(tmp_path / "patient.toml"))
    assert r.returncode == 0, r.stderr
    assert "left knee" in r.stdout and "scan flexion 5.0" in r.stdout
    r = run_cli("plan", str(tmp_path / "case.toml"), "--out", str(tmp_path / "plan"))
    assert r.returncode == 0, r.stderr
    plan = json.loads((tmp_path / "plan" / "plan.json").read_text())
    mk = read_markups(tmp_path / "plan" / "plan.mrk.json")
    assert mk.frame.system == "LPS" and mk.frame.units == "mm"
    from anatomy import load_knee

    knee = load_knee(tmp_path / "patient.toml")
    got = from_scan(knee.scan, mk.fiducials()["plan tibial insertion"])[0] * 1e3
    assert np.allclose(got, plan["tibial_insertion_tibia_mm"], atol=1e-6)


# -- bad input ------------------------------------------------------------------------------------
def _doc(feikes):
    return markups_document(feikes, SUPINE, np.zeros(3), "right")


def _edit_label(doc, old, new=None, **fields):
    for c in doc["markups"][0]["controlPoints"]:
        if c["label"] == old:
            c["label"] = new or old
            c.update(fields)
    return doc


def _shift(doc, label, dx_mm, dy_mm=0.0):
    """Move a point in the scanner (SUPINE: scanner -y is the knee's anterior)."""
    for c in doc["markups"][0]["controlPoints"]:
        if c["label"] == label:
            c["position"] = [c["position"][0] + dx_mm, c["position"][1] + dy_mm, c["position"][2]]
    return doc


def _collinear_plateau(doc):
    pts = [c for c in doc["markups"][0]["controlPoints"] if c["label"].startswith("medial_plateau")]
    for i, c in enumerate(pts):
        c["position"] = [10.0 + i, 20.0 + 2 * i, 30.0 + 3 * i]
    return doc


BAD = [
    (lambda d: "{not json", "malformed JSON"),
    (lambda d: {"markups": [{"type": "ClosedCurve", "controlPoints": []}]}, "no point list"),
    (lambda d: {"markups": [dict(d["markups"][0], coordinateSystem="XYZ")]}, "unknown coordinateSystem"),
    (lambda d: _edit_label(d, "PCL_tibia", "ACL_tibia"), "used twice"),
    (lambda d: {"markups": [dict(d["markups"][0], controlPoints=[c for c in d["markups"][0]["controlPoints"]
                                                              if c["label"] not in ("medial_condyle_1", "medial_condyle_2",
                                                                                     "medial_condyle_3", "medial_condyle_4",
                                                                                     "medial_condyle_5", "medial_condyle_6",
                                                                                     "medial_condyle_7", "medial_condyle_8",
                                                                                     "medial_condyle_9", "medial_condyle_10",
                                                                                     "medial_condyle_11", "medial_condyle_12",
                                                                                     "medial_condyle_13", "medial_condyle_14",
                                                                                     "medial_condyle_15", "medial_condyle_16",
                                                                                     "medial_condyle_17")])]},
     "'medial_condyle': 3 surface points; at least 4"),
    (_collinear_plateau, "medial_plateau: the points are collinear"),
    (lambda d: _edit_label(d, "ACL_tibia", positionStatus="preview"), "'acl_tibia' is not 'defined'"),
    (lambda d: _shift(d, "ACL_tibia", 90.0), "'acl_tibia' lies"),
    (lambda d: _shift(d, "MCL_femur", 0.0, -25.0), "locks at 14.1 deg where 'medial', 'MCL' become dependent"),
]


@pytest.mark.parametrize("edit, match", BAD, ids=["json", "no-list", "system", "duplicate", "few-points", "collinear",
                                                  "undefined", "far", "locks"])
def test_bad_markups_are_one_line_exit_2_no_output(tmp_path, capsys, feikes, edit, match):
    doc = edit(_doc(feikes))
    src = tmp_path / "bad.mrk.json"
    src.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    out = tmp_path / "knee.toml"
    from planner.app.cli import main  # in process (the subprocess path is tested by the CSV and example tests)

    code = main(["knee", "build", str(src), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    errors = [ln for ln in err.splitlines() if ln.startswith("aclplan: error")]
    assert len(errors) == 1 and match in errors[0], err
    assert not out.exists()


def test_side_that_contradicts_the_landmarks(tmp_path, feikes):
    src = write(tmp_path, _doc(feikes))
    with pytest.raises(BuildError, match="--side left contradicts the landmarks: they describe a right knee"):
        build_knee(read_markups(src), side="left")
    with pytest.raises(MarkupsError, match="unknown coordinateUnits"):
        bad = _doc(feikes)
        bad["markups"][0]["coordinateUnits"] = "cm"
        read_markups(write(tmp_path, bad))


def test_csv_landmarks_build_the_same_knee(tmp_path, feikes):
    """A label,x,y,z table (RAS, um here) builds the same knee as the markups (no curves in a CSV: no
    footprints)."""
    doc = markups_document(feikes, SUPINE, np.array([0.05, 0.0, -0.3]), "right", "RAS", "um")
    rows = ["label,x,y,z"] + [f"{c['label']},{c['position'][0]},{c['position'][1]},{c['position'][2]}"
                              for c in doc["markups"][0]["controlPoints"]]
    src = tmp_path / "points.csv"
    src.write_text("\n".join(rows) + "\n")
    out = tmp_path / "knee.toml"
    r = run_cli("knee", "build", str(src), "--out", str(out), "--csv-system", "RAS", "--csv-units", "um", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["side"] == "right" and doc["scan"] == {"coordinate_system": "RAS", "units": "um"} and doc["written"] == str(out)
    from anatomy import load_knee

    knee = load_knee(out)
    a, b = simulate(feikes, GRID), simulate(knee, GRID)
    assert np.allclose(b.forces, a.forces, rtol=1e-6, atol=1e-6 * np.abs(a.forces).max()) and not knee.footprints


def test_a_footprint_outline_may_be_numbered_points_of_the_point_list(tmp_path, feikes):
    doc = markups_document(feikes, SUPINE, np.zeros(3), "right")
    curve = next(m for m in doc["markups"] if m["name"] == "ACL_tibial_footprint")
    doc["markups"].remove(curve)
    doc["markups"][0]["controlPoints"] += [dict(c, label=f"acl_tibial_footprint_{i + 1}")
                                          for i, c in enumerate(curve["controlPoints"])]
    fp = build_knee(read_markups(write(tmp_path, doc))).knee.footprints["tibial"]
    ref = feikes.footprints["tibial"]
    assert np.allclose(fp.centre, ref.centre, atol=1e-9) and np.allclose(fp.semi_axes, ref.semi_axes, rtol=1e-9)


def test_similarity_to_a_mirrored_copy_is_the_best_proper_rotation():
    """A mirror image cannot be reached by a rotation: Umeyama's fit keeps det R = +1 and gives the best proper
    rotation, the one scipy's Kabsch solution (align_vectors) finds, with the scale that is then least squares."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(9)
    src = rng.normal(size=(8, 3)) * [3.0, 2.0, 1.0]
    dst = 1.2 * (src * [-1.0, 1.0, 1.0]) @ random_rotation(rng).T + rng.normal(size=3)
    s, r, t = similarity(src, dst)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    a, b = dst - dst.mean(axis=0), src - src.mean(axis=0)
    kabsch = Rotation.align_vectors(a, b)[0].as_matrix()
    np.testing.assert_allclose(r, kabsch, atol=1e-9)
    rb = b @ r.T
    assert s == pytest.approx(np.sum(a * rb) / np.sum(b * b), rel=1e-9)  # the least-squares scale for that R
    np.testing.assert_allclose(t, dst.mean(axis=0) - s * r @ src.mean(axis=0), atol=1e-12)


def test_knee_build_reports_its_fits_rms_in_mm(tmp_path):
    """The example patient's markups (picked by hand, so the fits leave residuals): `knee build --json` gives each
    fit's RMS in mm, the in-process fits' [m] times 1000."""
    from anatomy.markups import read_markups
    from anatomy.patient import build_knee
    from studies.example_patient.make import HERE

    src = HERE / "data" / "patient.mrk.json"
    r = run_cli("knee", "build", str(src), "--out", str(tmp_path / "p.toml"), "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)["fit_rms_mm"]
    built = build_knee(read_markups(src), None, None, "plane", "patient")
    assert got == pytest.approx({k: v * 1e3 for k, v in built.fits.items()}, rel=1e-9)
    assert max(got.values()) > 0.05


@pytest.mark.parametrize("name", ["feikes2003", "sancisi2017"])
def test_a_knee_scanned_larger_is_the_same_knee_scaled(tmp_path, name):
    """Every markup point scaled by 1.15 about the scanner's origin (a bigger patient of the same shape; no footprint
    curves, so the template -- the same knee -- fills them in, as it fills the fibres): the built knee is the unscaled
    build's similar copy -- every point of the knee file frame, every length, radius, slack length and footprint
    semi-axis x 1.15, the fibres' reference strains and the rigid drawer's forces (a force load at the tibial origin, the
    flexion locked) unchanged -- and the unscaled build is the template itself."""
    s = 1.15
    knee = load_quiet(name)
    doc = markups_document(knee, SUPINE, np.zeros(3), "right")
    doc["markups"] = [m for m in doc["markups"] if m["type"] != "ClosedCurve"]  # the footprints from the template
    big = json.loads(json.dumps(doc))
    for m in big["markups"]:
        for c in m["controlPoints"]:
            c["position"] = [s * v for v in c["position"]]
    a = build_knee(read_markups(write(tmp_path, doc, "a.mrk.json")), template=knee).knee
    b = build_knee(read_markups(write(tmp_path, big, "b.mrk.json")), template=knee).knee
    # the unscaled build is the template knee itself where the template fills in (its footprints, its fibres' lengths)
    for w, fp in knee.footprints.items():
        np.testing.assert_allclose(a.footprints[w].semi_axes, fp.semi_axes, rtol=1e-9)
    for fa, ft in zip(a.fibres, knee.fibres):
        assert fa.slack_length == pytest.approx(ft.slack_length, rel=1e-9)
        assert fa.reference_strain == pytest.approx(ft.reference_strain, abs=1e-9)
    for la, lb in zip(a.ligaments, b.ligaments):
        np.testing.assert_allclose([lb.femur, lb.tibia], s * np.array([la.femur, la.tibia]), atol=1e-9)
        assert lb.length == pytest.approx(s * la.length, rel=1e-9)
    for ca, cb in zip(a.contacts, b.contacts):
        for field in ("radius", "offset", "centre_distance"):
            if hasattr(ca, field):
                assert getattr(cb, field) == pytest.approx(s * getattr(ca, field), rel=1e-9, abs=1e-12)
    for w in a.footprints:
        np.testing.assert_allclose(b.footprints[w].semi_axes, s * np.asarray(a.footprints[w].semi_axes), rtol=1e-9)
        np.testing.assert_allclose(b.footprints[w].centre, s * np.asarray(a.footprints[w].centre), atol=1e-9)
        np.testing.assert_allclose(b.footprints[w].normal, a.footprints[w].normal, atol=1e-9)
        np.testing.assert_allclose(b.footprints[w].axis_long, a.footprints[w].axis_long, atol=1e-9)
    assert len(a.fibres) == len(b.fibres) == len(knee.fibres) > 0
    for fa, fb in zip(a.fibres, b.fibres):
        assert fb.slack_length == pytest.approx(s * fa.slack_length, rel=1e-9)
        assert fb.reference_strain == pytest.approx(fa.reference_strain, abs=1e-9)
        np.testing.assert_allclose([fb.femur, fb.tibia], s * np.array([fa.femur, fa.tibia]), atol=1e-9)
    for k in a.landmarks:
        np.testing.assert_allclose(b.landmarks[k], s * np.asarray(a.landmarks[k]), atol=1e-9)
    fa_, fb_ = simulate(a, GRID).forces, simulate(b, GRID).forces
    assert np.allclose(fb_, fa_, rtol=1e-6, atol=1e-6 * np.abs(fa_).max())
