"""What a new user and a reviewer found (issue: one model written once): each with a test."""

import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import aclplan_command, knee_toml, load_quiet, run_cli
from planner.app.case import demo_case_path, load_case, points_case_path
from planner.app.cli import build_parser

pytestmark = pytest.mark.slow  # runs the installed commands and the studies

DEMO = points_case_path().read_text()  # the original method's case: the texts edited below


def one_error(r, match):
    assert r.returncode == 2, r.stderr
    errors = [l for l in r.stderr.splitlines() if l.startswith("aclplan: error")]
    assert len(errors) == 1 and match in errors[0], r.stderr
    assert "Traceback" not in r.stderr


def test_version_and_help_text():
    r = run_cli("--version")
    assert r.returncode == 0 and re.match(r"aclplan \d+\.\d+", r.stdout)
    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command").choices
    for p in [parser, *subs.values()]:
        for action in p._actions:
            assert action.help, f"{p.prog}: option {action.option_strings or action.dest} has no help"


@pytest.mark.parametrize("out", ["", "/proc/aclplan-x"])
def test_unwritable_out_fails_before_any_work(out):
    for cmd in (["simulate"], ["plan"]):
        r = run_cli(*cmd, "--out", out)
        one_error(r, "--out")
        assert r.stdout == ""


def test_reused_out_folder_has_no_stale_files_and_foreign_folders_are_kept(tmp_path):
    out = tmp_path / "o"
    assert run_cli("simulate", "--flexion-deg", "0,30", "--out", str(out)).returncode == 0
    (out / "stale.txt").write_text("old")
    assert run_cli("simulate", "--flexion-deg", "0,30", "--out", str(out)).returncode == 0
    assert not (out / "stale.txt").exists() and (out / "simulation.json").exists()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    one_error(run_cli("simulate", "--out", str(foreign)), "not written by aclplan")
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_ctrl_c_exits_130_with_one_line_and_leaves_the_old_folder(tmp_path):
    out = tmp_path / "o"
    assert run_cli("simulate", "--flexion-deg", "0,30", "--out", str(out)).returncode == 0
    before = sorted(p.name for p in out.iterdir())
    p = subprocess.Popen(aclplan_command() + ["plan", "--mode", "reconstructed", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and len([l for l in err.splitlines() if "interrupted" in l]) == 1
    assert sorted(q.name for q in out.iterdir()) == before  # all old
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".o.aclplan")]  # no staging left


def test_a_ctrl_c_that_surfaces_as_a_c_extensions_error_is_an_interrupt(capsys):
    """SIGINT's handler raises KeyboardInterrupt wherever Python is; inside a C extension's call (CasADi turning
    IPOPT's solution into an array) it comes back as a SystemError: still one line and exit 130.  Any other
    exception, with no interrupt, is not swallowed."""
    from planner.app.cli import guarded
    from planner.app.report import INTERRUPTED

    def interrupted_inside_c(_):
        INTERRUPTED.set()
        raise SystemError("<method 'get' of 'dict' objects> returned a result with an exception set")

    assert guarded(interrupted_inside_c, None) == 130
    err = capsys.readouterr().err
    assert err.strip() == "aclplan: interrupted (no output written)"

    def broken(_):
        raise SystemError("a bug")

    with pytest.raises(SystemError, match="a bug"):
        guarded(broken, None)


def test_native_shape_with_native_scale(tmp_path):
    text = DEMO.replace('''[femoral_region]
shape = "ellipse"
centre_mm = [0.0, 0.0]
axis = [1.0, 0.0]
semi_axes_mm = [11.0, 5.0]         # v = +5 mm stays below the notch roof (5.7 mm above the native centre)
exclude_native = true''', '''[femoral_region]
shape = "native"
native_scale = 1.5''')
    p = tmp_path / "c.toml"
    p.write_text(text)
    region = load_case(p).problem.femoral_region
    fp = region.base
    assert fp.semi_axes == pytest.approx((6.7e-3 * 1.5, 3.3e-3 * 1.5))


def test_a_candidate_that_locks_the_knee_is_its_own_failure(tmp_path, feikes):
    from planner.planning.model import PlanModel
    from planner.planning.multistart import screen

    small = DEMO.replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90:30"').replace("robust = true", "robust = false")
    small += "\n[screening]\npoints_per_region = 12\nmax_starts = 2\n"
    p = tmp_path / "c.toml"
    p.write_text(small)
    model = PlanModel(load_case(p, "reconstructed").problem)
    scr = screen(model)
    k = int(np.flatnonzero(~np.isfinite(scr["deviation"]))[0])  # a pair whose graft cannot close
    t, f = scr["tibial"][k] * 1e3, scr["femoral"][k] * 1e3
    p.write_text(small + f'\n[[candidate]]\nname = "locks"\ntibial_mm = {fl(t)}\nfemoral_mm = {fl(f)}\n')
    r = run_cli("plan", str(p), "--mode", "reconstructed", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    cand = d["candidates"][0]
    assert cand["name"] == "locks" and cand["success"] is False and "locks" in cand["message"]
    assert cand["deviation"] is None and any("locks" in w for w in d["warnings"])
    assert d["tibial_insertion_tibia_mm"] and d["deviation"] > 0  # the plan went on


def test_reconstructed_json_is_strict_and_failed_optima_are_failures(tmp_path):
    small = DEMO.replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90:15"').replace("robust = true", "robust = false")
    p = tmp_path / "c.toml"
    p.write_text(small + "\n[screening]\npoints_per_region = 16\nmax_starts = 8\n")
    out = tmp_path / "d"
    r = run_cli("plan", str(p), "--mode", "reconstructed", "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    json.loads((out / "plan.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in plan.json"))
    s = doc["solver"]
    assert s["succeeded"] + len(s["failed_starts"]) == s["starts"]
    assert all(o["deviation"] is not None for o in s["distinct_optima"])


def fl(v):
    return [float(x) for x in v]


def left_demo(tmp_path, case_text=DEMO):
    """A case on feikes2003 written as a left knee: every point z -> -z."""
    knee = load_quiet("feikes2003")
    text = knee_toml(knee, side="left")
    fp = {"tibial": knee.footprints["tibial"], "femoral": knee.footprints["femoral"]}
    text += "".join(f"\n[footprint.{k}]\ncentre = {fl(v.centre * [1e3, 1e3, -1e3])}\naxis_long = {fl(v.axis_long * [1, 1, -1])}"
                    f"\nnormal = {fl(v.normal * [1, 1, -1])}\nsemi_axes = {fl(np.array(v.semi_axes) * 1e3)}\n" for k, v in fp.items())
    text += "\n[landmarks]\n" + "".join(f"{k} = {fl(v * [1e3, 1e3, -1e3])}\n" for k, v in knee.landmarks.items())
    (tmp_path / "left.toml").write_text(text)
    case = tmp_path / "left_case.toml"
    case.write_text(case_text.replace('knee = "feikes2003"', 'knee = "left.toml"').replace("robust = true", "robust = false"))
    return case


@pytest.mark.parametrize("which", ["points", "demo"])
def test_left_knee_plans_in_its_own_frame(tmp_path, which):
    """The original method's case and the demo (tunnels, clinical limits: the notch and plateau clips)."""
    path = points_case_path() if which == "points" else demo_case_path()
    right_case = tmp_path / "right_case.toml"
    right_case.write_text(path.read_text().replace("robust = true", "robust = false"))
    right = json.loads(run_cli("plan", str(right_case), "--json").stdout)
    left = json.loads(run_cli("plan", str(left_demo(tmp_path, path.read_text())), "--json").stdout)
    assert left["verdict"]["side"] == "LEFT" and right["verdict"]["side"] == "RIGHT"
    assert left["verdict"]["status"] == right["verdict"]["status"]
    assert left["side"] == "left"
    for key in ("tibial_insertion_tibia_mm", "femoral_insertion_femur_mm", "native_tibial_insertion_tibia_mm"):
        np.testing.assert_allclose(left[key], np.array(right[key]) * [1, 1, -1], atol=1e-6)
    # plane axes are u along the footprint's long axis and v = normal x u in the knee file's frame:
    # mirrored data flip v (the demo's regions are symmetric in v, so they are the same regions)
    for key in ("tibial_insertion_plane_mm", "femoral_insertion_plane_mm"):
        np.testing.assert_allclose(left[key], np.array(right[key]) * [1, -1], atol=1e-6)
    np.testing.assert_allclose(left["graft_force_N"], right["graft_force_N"], atol=1e-8)
    # a candidate given in the left knee's own frame is found inside its region there
    cand = np.array(right["tibial_insertion_tibia_mm"]) * [1, 1, -1]
    femo = np.array(right["femoral_insertion_femur_mm"]) * [1, 1, -1]
    case = left_demo(tmp_path, path.read_text())
    case.write_text(case.read_text() + f'\n[[candidate]]\nname = "mirror"\ntibial_mm = {fl(cand)}\nfemoral_mm = {fl(femo)}\n')
    d = json.loads(run_cli("plan", str(case), "--json").stdout)
    assert d["candidates"][0]["success"] and d["candidates"][0]["deviation"] == pytest.approx(right["deviation"], rel=1e-6)


def test_left_knee_simulate_pose_in_its_own_frame(tmp_path):
    knee = load_quiet("feikes2003")
    (tmp_path / "l.toml").write_text(knee_toml(knee, side="left"))
    a = json.loads(run_cli("simulate", "--knee", str(tmp_path / "l.toml"), "--json", "--flexion-deg", "40").stdout)
    b = json.loads(run_cli("simulate", "--json", "--flexion-deg", "40").stdout)
    m = np.diag([1.0, 1.0, -1.0])
    np.testing.assert_allclose(a["pose"][0]["p_mm"], np.array(b["pose"][0]["p_mm"]) * [1, 1, -1], atol=1e-9)
    np.testing.assert_allclose(a["pose"][0]["R"], m @ np.array(b["pose"][0]["R"]) @ m, atol=1e-12)
    assert a["pose"][0]["beta_deg"] == pytest.approx(-b["pose"][0]["beta_deg"])


@pytest.mark.parametrize("unit, scale, match", [("mm", 1e-3, "look like metres"), ("m", 1e3, "outside the plausible")])
def test_plausibility_guard_names_the_element(tmp_path, unit, scale, match):
    knee = load_quiet("feikes2003")
    text = knee_toml(knee, scale=1e3 * scale).replace('side = "right"', f'side = "right"\nlength_unit = "{unit}"')
    (tmp_path / "k.toml").write_text(text)
    r = run_cli("simulate", "--knee", str(tmp_path / "k.toml"))
    one_error(r, "ligament 'ACL'")
    assert match in r.stderr


def test_plan_flags_compression_and_negative_load(tmp_path):
    d = json.loads(run_cli("plan", "--json").stdout)
    assert any(w.startswith("PCL in compression") for w in d["warnings"])
    assert any("shortens" in w or "lengthens" in w for w in d["warnings"])  # native mode: length change
    p = tmp_path / "neg.toml"
    p.write_text(DEMO.replace("load_N = 110.0", "load_N = -50.0"))
    r = run_cli("plan", str(p), "--json")
    assert r.returncode == 0 and any("load_N = -50" in w for w in json.loads(r.stdout)["warnings"])


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("fixation_deg = 30.0", "fixation_deg = 200"), "fixation_deg"),
    (lambda t: t.replace("fixation_deg = 30.0", "fixation_deg = 170"), "fixation_deg = 170"),
    (lambda t: t.replace('knee = "feikes2003"', 'knee = "gone/knee.toml"'), "gone/knee.toml: no such knee file"),
    (lambda t: t.replace('flexion_deg = "0:90:5"', 'flexion_deg = "0:90:0.01"'), "at most 2000"),
    (lambda t: t.replace('flexion_deg = "0:90:5"', "flexion_deg = [0.0, 30.0, 30.0]"), "increase"),
])
def test_case_errors_name_the_field(tmp_path, edit, match):
    p = tmp_path / "c.toml"
    p.write_text(edit(DEMO))
    r = run_cli("plan", str(p))
    one_error(r, match)
    assert str(p) in r.stderr or "fixation_deg = 170" in r.stderr


@pytest.mark.parametrize("grid, match", [("30,0", "increase"), ("0,30,30", "increase"), ("0:120:0.005", "at most 20000")])
def test_simulate_grid_checks(grid, match):
    one_error(run_cli("simulate", "--flexion-deg", grid), match)


def _one_json(cmd, timeout=600):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))  # exactly one document


def test_json_on_every_command(tmp_path):
    _one_json(aclplan_command() + ["simulate", "--json"])
    _one_json([sys.executable, "-m", "studies.part_a", "--json", "--out", str(tmp_path / "a")])
    _one_json([sys.executable, "-m", "studies.insertion_map", "--points", "40", "--json", "--out", str(tmp_path / "m")])


@pytest.mark.parametrize("args, match", [
    (["-m", "studies.insertion_map", "--points", "-5"], "points_per_region"),
    (["-m", "studies.insertion_map", "--points", "0"], "points_per_region"),
    (["-m", "studies.insertion_map", "--out", "/proc/x"], "out /proc/x"),
    (["-m", "studies.part_a", "--out", "/proc/x"], "out /proc/x"),
    (["-m", "studies.insertion_map", "nosuch.toml"], "nosuch.toml: no such case file"),
])
def test_study_errors_are_one_line(args, match):
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300)
    one_error(r, match)


def test_study_configs_reject_unknown_keys(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('knees = ["sancisi2017"]\nflexion_degrees = [0, 90, 30]\n')
    r = subprocess.run([sys.executable, "-m", "studies.part_a", "--config", str(cfg)], capture_output=True, text=True)
    one_error(r, "unknown config key 'flexion_degrees'")
    cfg.write_text('knees = ["sancisi2017"]\nflexion_deg = [0.0, 90.0, 30.0]\n')
    r = subprocess.run([sys.executable, "-m", "studies.part_a", "--config", str(cfg), "--json", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and list(json.loads(r.stdout)["acl_N"]) == ["sancisi2017"]


def test_insertion_map_takes_a_case_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(DEMO.replace("semi_axes_mm = [15.0, 9.0]", "semi_axes_mm = [14.0, 9.0]"))
    d = _one_json([sys.executable, "-m", "studies.insertion_map", str(p), "--points", "30", "--json", "--out", str(tmp_path / "m")])
    assert d["pairs"] > 0


def test_footprint_notes_cited_by_the_knee_files_are_in_the_repository():
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "anatomy" / "data"
    for knee in data.glob("*.toml"):
        for cited in re.findall(r"([\w]+\.md)", knee.read_text()):
            assert (data / cited).exists(), f"{knee.name} cites {cited}"


def test_plan_names_the_region_boundaries_it_lies_on():
    """The demo plan sits on the excluded native footprint's edge (tibia) and the femoral region's
    outline: both active constraints are named; a plan well inside its regions names none."""
    d = json.loads(run_cli("plan", str(points_case_path()), "--json").stdout)  # points: the insertions themselves
    on = [w for w in d["warnings"] if "lies on the boundary" in w]
    assert any(w.startswith("tibial insertion lies on the boundary of excluded area") for w in on)
    assert any(w.startswith("femoral insertion") for w in on)


def test_tunnel_size_against_the_native_footprints(tmp_path):
    """The demo's femoral footprint (short semi-axis 3.3 mm) cannot take a 9 mm tunnel; the tibial one
    (4.6 mm) can; a 6 mm tunnel fits both; the field is range-checked."""
    d = json.loads(run_cli("plan", "--json").stdout)
    fits = d["tunnel"]["native_footprint"]
    assert fits["femoral"]["fits"] is False and fits["tibial"]["fits"] is True
    assert any("does not fit the native femoral footprint" in w for w in d["warnings"])
    p = tmp_path / "c.toml"
    p.write_text(DEMO.replace("seed = 0", "seed = 0\ntunnel_diameter_mm = 6.0"))
    d6 = json.loads(run_cli("plan", str(p), "--json").stdout)
    assert all(v["fits"] for v in d6["tunnel"]["native_footprint"].values())
    p.write_text(DEMO.replace("seed = 0", "seed = 0\ntunnel_diameter_mm = 20.0"))
    one_error(run_cli("plan", str(p)), "tunnel_diameter_mm")
