import json

import numpy as np
import pytest

from conftest import lateral_by_hand, run_cli
from planner.app.case import demo_case_path

pytestmark = pytest.mark.slow  # runs the installed commands and the studies


@pytest.fixture(scope="module")
def plan_doc():
    r = run_cli("plan", "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_plan_json_document(plan_doc):
    d = plan_doc
    for key in ("mode", "tibial_insertion_tibia_mm", "femoral_insertion_femur_mm", "flexion_deg", "graft_force_N",
                "reference_force_N", "graft_length_change_mm", "deviation", "placement_error", "solver", "screening"):
        assert key in d
    assert d["mode"] == "native"
    assert len(d["flexion_deg"]) == len(d["graft_force_N"]) == len(d["reference_force_N"]) == 19
    s = d["solver"]
    assert s["starts"] >= 4 and s["best"] is not None and s["spread"] >= 0
    assert d["verdict"]["status"] == "ACCEPTABLE" and d["verdict"]["side"] == "RIGHT" and not d["verdict"]["reasons"]
    assert not s["fallback_to_screening"] and s["ipopt_best"] <= s["best_screened"]
    assert d["point_optimum"]["deviation"] <= s["best_screened"] and not d["point_optimum"]["is_the_recommendation"]
    z = d["near_optimal_zone"]
    assert z["expected_under_landmark_error"]["recommended_rms_N"] <= z["expected_under_landmark_error"]["optimum_rms_N"]
    for bone in ("tibial", "femoral"):  # the zone's extent: its farthest member from the recommendation, in mm
        far = np.max(np.linalg.norm(np.array(z[f"{bone}_plane_mm"]) - d[f"{bone}_insertion_plane_mm"], axis=1))
        assert z["extent_from_recommendation_mm"][bone == "femoral"] == pytest.approx(far, abs=1e-5) and far > 0.5
    assert 1000 <= len(d["screening"]) <= 5000
    assert "clinical" in d and 0 < d["clinical"]["tibial"]["ap_depth_percent_from_anterior"] < 100
    # the deviation is what the two force curves say
    f, ref = np.array(d["graft_force_N"]), np.array(d["reference_force_N"])
    assert d["deviation"] == pytest.approx(np.sum((f - ref) ** 2) / np.sum(ref ** 2), rel=1e-9)
    # with the intact ACL as the reference, the reference is the simulate command's ACL force
    sim = json.loads(run_cli("simulate", "--json", "--flexion-deg", "0:90:5").stdout)
    np.testing.assert_allclose(ref, sim["forces_N"]["ACL"], atol=1e-9)


def test_screening_pairs_can_be_recomputed(plan_doc, feikes):
    """Anyone can recompute the screened deviations: here with the per-pair Davies path."""
    from planner.graft.exact import solve_graft
    from planner.model.kinematics import KneeMotion

    motion = KneeMotion(feikes)
    th = np.radians(plan_doc["flexion_deg"])
    ref = np.array(plan_doc["reference_force_N"])
    rows = [r for r in plan_doc["screening"] if r["deviation"] is not None]  # the pairs that keep the clinical limits
    assert len(rows) < len(plan_doc["screening"])  # others break them (null), e.g. the roof
    for k in np.linspace(0, len(rows) - 1, 4).astype(int):
        row = rows[k]
        g = solve_graft(feikes, np.array(row["tibial_mm"]) * 1e-3, np.array(row["femoral_mm"]) * 1e-3, th, intact=motion)
        assert row["deviation"] == pytest.approx(np.sum((g.graft_force - ref) ** 2) / np.sum(ref ** 2), rel=1e-6)


def test_plan_text_and_out(tmp_path):
    out = tmp_path / "plan"
    r = run_cli("plan", str(demo_case_path()), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "Recommended insertions" in r.stdout and "placement error" in r.stdout and "% AP depth" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == [".aclplan-output", "forces.png", "isometry.png", "plan.json",
                                                     "plan.mrk.json", "plan_forces.csv", "regions.png",
                                                     "report.html", "screening.csv"]
    page = (out / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count("data:image/png;base64,") == 3
    assert 'src="http' not in page and "<link" not in page and "<script src" not in page  # self-contained
    assert "Drill here" in page and "SHA-256" in page and "@media print" in page
    mk = json.loads((out / "plan.mrk.json").read_text())["markups"][0]  # a bundled knee: the knee frame, said so
    assert "not a scan frame" in mk["name"] and mk["controlPoints"][0]["label"] == "plan tibial insertion"
    plan = json.loads((out / "plan.json").read_text())
    assert mk["controlPoints"][0]["position"] == pytest.approx(plan["tibial_insertion_tibia_mm"], abs=1e-6)


def test_reconstructed_mode_small_case(tmp_path):
    text = demo_case_path().read_text().replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90:30"')
    text += "\n[screening]\npoints_per_region = 16\nmax_starts = 2\n"
    text = text.replace("robust = true", "robust = false")
    case = tmp_path / "small.toml"
    case.write_text(text)
    r = run_cli("plan", str(case), "--mode", "reconstructed", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["mode"] == "reconstructed"
    np.testing.assert_allclose(d["graft_length_change_mm"], 0.0, atol=1e-8)  # the graft is a constraint


@pytest.mark.parametrize("text, match", [
    ('schema = "aclplan-case/1"\n', "missing table [tibial_region]"),
    ("not toml at all [", "malformed TOML"),
])
def test_bad_case_files(tmp_path, text, match):
    case = tmp_path / "bad.toml"
    case.write_text(text)
    out = tmp_path / "out"
    r = run_cli("plan", str(case), "--out", str(out))
    assert r.returncode == 2
    assert match in r.stderr and "Traceback" not in r.stderr
    assert len([l for l in r.stderr.splitlines() if l.startswith("aclplan: error")]) == 1
    assert not out.exists() or not any(out.iterdir())


def test_missing_case_file(tmp_path):
    r = run_cli("plan", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "no such case file" in r.stderr


def test_zero_load_is_a_clear_error(tmp_path):
    case = tmp_path / "zero.toml"
    case.write_text(demo_case_path().read_text().replace("load_N = 110.0", "load_N = 0.0"))
    r = run_cli("plan", str(case))
    assert r.returncode == 2 and "reference force is zero" in r.stderr and "Traceback" not in r.stderr


def _graft_lengths(motion, prob, t, f):
    """(the graft's length at each angle of the grid, at fixation) [m] on the intact poses, by hand: |R t + p - f|."""
    lfix = np.linalg.norm(motion.pose(prob.fixation).tibia2femur(t) - f)
    return np.array([np.linalg.norm(p.tibia2femur(t) - f) for p in motion.poses(np.asarray(prob.flexion))]), lfix


def test_a_candidates_json_curves_by_hand():
    """A surgeon's candidate beside the demo plan: its force by the per-pair Davies path, its length change over
    the grid from the intact poses by hand (|R t + p - f| minus the length at fixation), its RMS force error, in
    the JSON's units (N, mm)."""
    from dataclasses import replace

    from planner.app.case import load_case
    from planner.app.plan_doc import to_dict
    from planner.graft.exact import solve_graft
    from planner.model.kinematics import KneeMotion
    from planner.planning.multistart import solve_plan
    from planner.planning.problem import Candidate

    prob = load_case().problem
    t, f = np.array([0.004, -0.0152, 0.003]), np.array([-0.025, 0.008, 0.005])
    prob = replace(prob, robust=False, recommendation="optimum", candidates=(Candidate("surgeon", t, f),))
    doc = to_dict(solve_plan(prob))
    (c,) = doc["candidates"]
    motion = KneeMotion(prob.knee)
    g = solve_graft(prob.knee, t, f, np.asarray(prob.flexion), fixation=prob.fixation, intact=motion)
    lengths, lfix = _graft_lengths(motion, prob, t, f)
    assert c["name"] == "surgeon" and c["success"]
    np.testing.assert_allclose(c["graft_force_N"], g.graft_force, atol=1e-8)
    np.testing.assert_allclose(c["graft_length_change_mm"], (lengths - lfix) * 1e3, rtol=0, atol=1e-9)
    ref = np.array(doc["reference_force_N"])
    assert c["rms_force_error_N"] == pytest.approx(np.sqrt(np.mean((g.graft_force - ref) ** 2)), rel=1e-9)
    np.testing.assert_allclose(c["tibial_insertion_tibia_mm"], t * 1e3, atol=1e-9)
    fm = next(k for k in doc["verdict"]["checks"] if k["criterion"] == "force_match")
    assert fm["value"] == pytest.approx(doc["objective"]["rms_force_error_N"], abs=1e-6) and fm["unit"] == "N"
    assert fm["value"] == pytest.approx(np.sqrt(np.mean((np.array(doc["graft_force_N"]) - ref) ** 2)), abs=1e-6)


def test_the_json_documents_lengths_and_limits_in_mm_by_hand():
    """The demo plan's JSON: the limits in the case's own figures (mm), the graft's length at fixation and its
    change over the grid from the intact poses by hand (|R t + p - f|), in mm."""
    from dataclasses import replace

    from planner.app.case import load_case
    from planner.app.plan_doc import to_dict
    from planner.model.kinematics import KneeMotion
    from planner.planning.multistart import solve_plan

    prob = replace(load_case().problem, robust=False, recommendation="optimum", roof_clearance=0.5e-3)
    res = solve_plan(prob)
    doc = to_dict(res)
    lim = doc["clinical_limits"]
    assert lim["roof_clearance_mm"] == 0.5
    assert lim["roof_clearance_mm"] == pytest.approx(prob.roof_clearance * 1e3, abs=1e-9)
    assert lim["back_wall_mm"] == pytest.approx(prob.back_wall * 1e3, abs=1e-9)
    assert lim["max_shortening_mm"] == pytest.approx(prob.max_shortening * 1e3, abs=1e-9) and prob.max_shortening == 1e-3
    t, f = prob.tibial_region.plane.to_bone(res.tibial_uv), prob.femoral_region.plane.to_bone(res.femoral_uv)
    lengths, lfix = _graft_lengths(KneeMotion(prob.knee), prob, t, f)
    assert doc["graft_length_at_fixation_mm"] == pytest.approx(lfix * 1e3, abs=1e-6)
    np.testing.assert_allclose(doc["graft_length_change_mm"], (lengths - lfix) * 1e3, rtol=0, atol=1e-6)
    # the graft's and tunnels' diameters as the case gives them; the back wall left behind the femoral tunnel by
    # hand on the lateral view (the centre's depth from the deep border minus the tunnel's half-width along the line)
    assert lim["graft_diameter_mm"] == pytest.approx(2e3 * prob.graft_radius, abs=1e-9) and 5 < lim["graft_diameter_mm"] < 12
    deep, line, *_ = lateral_by_hand(prob.knee)
    e_u, e_v = prob.femoral_region.plane.e_u[:2], prob.femoral_region.plane.e_v[:2]
    wall = (f[:2] - deep) @ line - prob.tunnel_radius("femoral") * np.hypot(line @ e_u, line @ e_v)
    assert doc["clinical"]["back_wall_mm"] == pytest.approx(wall * 1e3, abs=1e-9)
    assert doc["clinical"]["required_back_wall_mm"] == pytest.approx(2.0, abs=1e-12)
    # the text a surgeon reads: the verdict first, then each passed check with its figure and limit in its unit
    from planner.app.plan_text import text

    lines = text(doc).splitlines()
    assert lines[0] == "VERDICT: ACCEPTABLE -- RIGHT knee: every clinical check passed"
    c = {k["criterion"]: k for k in doc["verdict"]["checks"]}
    want = [f"roof impingement (Howell) in maximal extension ({c['roof']['value']:.2f} mm, at least 0.5 mm)",
            f"femoral back wall ({c['back_wall']['value']:.2f} mm, at least 2 mm)",
            "tibial tunnel inside its region (0 % outside)", "femoral tunnel inside its region (0 % outside)",
            f"graft tension over flexion (shortens {c['slack']['value']:.2f} mm, at most 1 mm)",
            f"force match (RMS {c['force_match']['value']:.2f} N, at most 10 N)"]
    assert lines[1] == "  passed: " + "; ".join(want)
    assert c["roof"]["value"] == pytest.approx(res.clinical["roof_clearance_mm"], abs=1e-6)
    # its table reads back as the JSON's curves (to the printed 0.01), and its evidence counts the screening
    head = next(i for i, l in enumerate(lines) if l.split()[:2] == ["flexion_deg", "graft_N"])
    rows = [l for l in lines[head + 1:] if l.strip() and not set(l.strip()) <= set("- ")][:len(doc["flexion_deg"])]
    table = np.array([[float(x) for x in l.split()] for l in rows])
    force, ref = np.array(doc["graft_force_N"]), np.array(doc["reference_force_N"])
    np.testing.assert_allclose(table, np.column_stack([doc["flexion_deg"], force, ref, force - ref,
                                                       doc["graft_length_change_mm"]]), atol=0.0051)
    assert f"screening: {len(doc['screening'])} pairs" in text(doc) and len(doc["screening"]) > 100
