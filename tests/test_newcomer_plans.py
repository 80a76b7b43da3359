"""What a newcomer hit (issue: plans a surgeon can drill, section 5): each with a test."""

import json
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from anatomy.synthetic import SUPINE, markups_document
from conftest import aclplan_command, load_quiet
from planner.app.case import demo_case_path, load_case
from planner.app.cli import main

DEMO = demo_case_path().read_text()


def one_line(capsys, code, match):
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("aclplan: error: ") and match in lines[0], err


def test_knee_build_takes_the_bundled_sancisi2017_knees_own_landmarks(tmp_path, capsys):
    """Its MCL attaches 89 mm from its plateau points: a real MCL, not a wrong label."""
    knee = load_quiet("sancisi2017")
    src = tmp_path / "s.mrk.json"
    src.write_text(json.dumps(markups_document(knee, SUPINE, np.array([-0.09, 0.03, -0.4]), "right")))
    assert main(["knee", "build", str(src), "--out", str(tmp_path / "s.toml")]) == 0, capsys.readouterr().err
    from anatomy import load_knee

    built = load_knee(tmp_path / "s.toml")
    for name in ("ACL", "PCL", "MCL"):  # the same fibres, whatever frame the scan landmarks give
        a, b = built.element(name), knee.element(name)
        assert np.linalg.norm(a.femur - a.tibia) == pytest.approx(np.linalg.norm(b.femur - b.tibia), abs=1e-6)


@pytest.mark.parametrize("argv", [["knee", "build", "x.mrk.json", "--out", "/proc/p.toml"],
                                  ["calibrate", "sancisi2017", "--laxity", "30:110:5", "--out", "/proc/K.toml"]])
def test_unwritable_out_files_are_one_line(capsys, argv):
    t0 = time.perf_counter()
    one_line(capsys, main(argv), "--out /proc/")
    assert time.perf_counter() - t0 < 5.0  # refused before any work (a fit takes ~45 s)


def test_a_contact_kind_of_the_wrong_type_is_one_line(tmp_path, capsys):
    text = (demo_case_path().parents[3] / "anatomy" / "data" / "feikes2003.toml").read_text()
    bad = tmp_path / "k.toml"
    bad.write_text(text.replace('kind = "sphere_on_plane"', "kind = [1.0]", 1))
    one_line(capsys, main(["simulate", "--knee", str(bad)]), "field 'kind' must be one of")


def test_bundled_knees_load_without_warnings():
    import anatomy

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in anatomy.bundled_knees():
            anatomy.load_knee(name)


@pytest.mark.parametrize("argv, match", [
    (["simulate", "--load-N"], "simulate: argument --load-N: expected one argument"),
    (["plan", "--mode", "x"], "plan: argument --mode: invalid choice"),
    (["knee"], "knee: say what to do with knees: build"),
    ([], "name a command: simulate, plan, calibrate or knee"),
    (["simulate", "--load-point-mm", "1000000,0,0"], "1e+06 mm from the tibia-frame origin"),
])
def test_option_errors_are_one_line(capsys, argv, match):
    one_line(capsys, main(argv), match)


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("simulate", "plan", "calibrate", "knee"):
        assert cmd in out


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("centre_mm = [0.0, 0.0]", "centre_mm = [500.0, 0.0]", 1), "lies 500 mm from the native ACL"),
    (lambda t: t.replace("semi_axes_mm = [", "semi_axes_mm = [0.001, 0.001] # ", 1), "look like metres"),
    (lambda t: t.replace("load_N = 110.0", "load_N = 110.0\nload_point_mm = [1e6, 0.0, 0.0]", 1), "off the leg"),
])
def test_implausible_positions_are_refused(tmp_path, capsys, edit, match):
    case = tmp_path / "c.toml"
    case.write_text(edit(DEMO))
    one_line(capsys, main(["plan", str(case)]), match)


def test_a_case_file_with_a_byte_order_mark_reads(tmp_path):
    case = tmp_path / "bom.toml"
    case.write_bytes(b"\xef\xbb\xbf" + DEMO.encode())
    assert load_case(case).problem.knee.name == load_case().problem.knee.name


@pytest.mark.slow
def test_studies_write_nothing_unless_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from studies.part_a import run

    res = run({"knees": ["sancisi2017"], "flexion_deg": [0.0, 30.0, 30.0], "compliant": False})
    assert not res.get("written") and list(tmp_path.iterdir()) == []


def _curve_case(tmp_path, jitter_mm, seed, loop=False):
    """The example patient with its region curves redrawn by hand (jitter), built and loaded."""
    from studies.example_patient.make import make

    make(tmp_path)
    doc = json.loads((tmp_path / "patient.mrk.json").read_text())
    rng = np.random.default_rng(seed)
    for m in doc["markups"]:
        if m["type"] == "ClosedCurve":
            for c in m["controlPoints"]:
                c["position"] = (np.array(c["position"]) + rng.uniform(-jitter_mm, jitter_mm, 3)).tolist()
            if loop and m["label" if "label" in m else "name"] == "tibial_region":
                pts = m["controlPoints"]
                pts[3]["position"], pts[9]["position"] = pts[9]["position"], pts[3]["position"]
    (tmp_path / "patient.mrk.json").write_text(json.dumps(doc))
    assert main(["knee", "build", str(tmp_path / "patient.mrk.json"), "--out", str(tmp_path / "patient.toml")]) == 0
    return tmp_path / "case.toml"


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_region_curves_drawn_by_hand_are_accepted(tmp_path, seed):
    case = load_case(_curve_case(tmp_path, 0.5, seed))
    regions = (case.problem.tibial_region, case.problem.femoral_region)
    assert any(not r.base.convex for r in regions)  # jitter makes them non-convex: taken as drawn
    for r in regions:
        assert r.base.area > 100e-6


@pytest.mark.slow
def test_a_self_intersecting_curve_names_the_crossing(tmp_path, capsys):
    case = _curve_case(tmp_path, 0.0, 0, loop=True)
    capsys.readouterr()
    one_line(capsys, main(["plan", str(case)]), "curve 'tibial_region': the outline crosses itself: edge")


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.1, 0.3, 0.6])
def test_ctrl_c_while_loading_is_one_line(tmp_path, delay):
    """Interrupts before the command's own handler is up (while numpy, scipy and casadi load): ``delay`` after the
    early handler is up (the entry point says when, through a flag file: a fixed time from the process's start
    would fall into Python's own start-up on a busy machine, which no handler can cover)."""
    import os

    from planner.app.entry import READY_FLAG

    for k, cmd in enumerate((aclplan_command() + ["plan", "--out", str(tmp_path / "o")],
                             [sys.executable, "-m", "studies.part_b"])):
        flag = tmp_path / f"ready{k}"
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                             env=dict(os.environ, **{READY_FLAG: str(flag)}))
        t0 = time.monotonic()
        while not flag.exists() and p.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.005)
        assert flag.exists(), "the early handler never came up"
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        assert p.returncode == 130 and "Traceback" not in err, err
        assert len([ln for ln in err.splitlines() if ln.strip()]) == 1 and "interrupted" in err
        assert not (tmp_path / "o").exists()
