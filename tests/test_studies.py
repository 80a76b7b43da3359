import pytest
import numpy as np

from studies.part_a import run
from studies.part_a.run import band_error, load_experiment

pytestmark = pytest.mark.slow  # runs the installed commands and the studies


def test_band_error_by_hand():
    np.testing.assert_allclose(band_error(np.array([50.0, 70.0, 120.0]), np.array([60.0] * 3), np.array([100.0] * 3)),
                               [-10.0, 0.0, 20.0])


def test_a_studys_help_gives_its_docstrings_first_paragraph_whole():
    import importlib

    from studies.common import parser

    p = parser("x", "One sentence\n  broken over lines.\n\nThe next paragraph.", "o")
    assert p.description == "One sentence broken over lines."
    for study in ("lenhart2015", "three_modes", "part_b", "landmark_noise"):  # the studies' own: whole sentences
        doc = importlib.import_module(f"studies.{study}.run").__doc__
        assert parser(study, doc, "o").description.endswith("."), study


def test_experiment_band_is_derived_from_bundles():
    exp = load_experiment()
    np.testing.assert_allclose(exp["acl_band_low_N"], np.maximum(exp["am_bundle_N"], exp["pl_bundle_N"]))
    np.testing.assert_allclose(exp["acl_band_high_N"], exp["am_bundle_N"] + exp["pl_bundle_N"])


def test_part_a_smoke(tmp_path):
    res = run({"knees": ["sancisi2017"], "flexion_deg": [0.0, 90.0, 30.0], "out": str(tmp_path), "compliant": False})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [".aclplan-output", "acl_vs_experiment.csv", "acl_vs_experiment.png", "bundles_vs_experiment.csv",
                     "forces_sancisi2017.csv", "forces_sancisi2017.png"]
    r = res["knees"]["sancisi2017"]
    assert r["acl_at_experiment"].shape == (5,)
    assert "sancisi2017" in res["table"]
    split = r["bundles"]
    assert split["n_primary"] == 2  # two ACL bundles: one more primary variable than the rigid knee
    for sol in split["unconstrained"]:
        assert sol.feasible and sol.residual < 1e-8
    for sol in split["signed"]:
        assert sol.feasible == (sol.forces is not None)
        if sol.feasible:
            assert np.all(sol.forces > -1e-6)


def test_benchmark_quick_smoke():
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "studies.benchmark", "--quick", "--json"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    figures = json.loads(r.stdout)  # exactly one JSON document on stdout, the text on stderr
    for key in ("native_pairs_per_s", "reconstructed_pairs_per_s", "plan_s", "baseline_pairs_per_s"):
        assert figures[key] > 0
    # the fast paths compute the same forces as the baselines they are timed against
    assert figures["native_vs_baseline_max_diff_N"] < 1e-8
    assert figures["reconstructed_vs_baseline_max_diff_N"] < 1e-8
    assert figures["compliant_graft_lenhart_0_90_vs_numpy_terms_max_diff_N"] < 1e-6  # compiled kkt terms vs numpy's
    assert figures["compliant_graft_lenhart_0_90_vs_one_thread_no_bounds_max_diff_N"] < 1e-6  # workers, slack bounds
    assert figures["compliant_graft_lenhart_0_90_vs_threads_max_diff_N"] < 1e-6  # forked workers against threads
    assert figures["compliant_graft_lenhart_0_90_vs_fresh_planes_max_diff_N"] < 1e-6  # carried planes against fresh


def test_insertion_map_smoke_and_the_plan_beats_the_dense_grid(tmp_path):
    from planner.app.case import load_case
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan
    from studies.insertion_map import evaluate_unit, run as run_map
    from studies.insertion_map.run import model_data

    res = run_map({"points_per_region": 150, "block": 17, "scheduler": "none", "out": str(tmp_path)})
    assert sorted(p.name for p in tmp_path.iterdir()) == [".aclplan-output", "insertion_map.csv", "maps.png"]
    assert res["pairs"] == len(res["uv_t"]) * len(res["uv_f"])
    # the continuous optimum is at least as good as every pair of the dense grid
    plan = solve_plan(load_case().problem)
    assert plan.point_optimum["deviation"] <= res["best_deviation"] + 1e-12
    # a work unit computes the same deviations as the planner's evaluator
    model = PlanModel(load_case().problem)
    rt, rf = model.problem.tibial_region, model.problem.femoral_region
    t = rt.plane.to_bone(rt.grid(20)[:3])
    f = rf.plane.to_bone(rf.grid(20)[:4])
    best_t, idx, best_f = evaluate_unit(model_data(model), t, f)
    direct, broken = model.checked(np.repeat(t, 4, axis=0), np.tile(f, (3, 1)))
    for mask in broken.values():
        direct = np.where(mask, np.inf, direct)
    direct = direct.reshape(3, 4)
    np.testing.assert_allclose(best_t, direct.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(best_f, direct.min(axis=0), rtol=1e-12)


def test_part_a_reproduces_the_pinned_figures(tmp_path):
    """The README's Part A numbers, recomputed (studies/part_a/expected.toml)."""
    import tomllib
    from pathlib import Path

    exp = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "part_a" / "expected.toml").read_text())
    res = run({"out": str(tmp_path), "compliant": False})
    tol = exp["tolerance_N"]
    for knee, values in exp["acl_N"].items():
        np.testing.assert_allclose(res["knees"][knee]["acl_at_experiment"], values, atol=tol)
    split = res["knees"]["feikes2003"]["bundles"]["unconstrained"]
    np.testing.assert_allclose([s.forces[0] for s in split], exp["bundles_unconstrained_N"]["feikes2003_AM"], atol=0.01)
    np.testing.assert_allclose([s.forces[1] for s in split], exp["bundles_unconstrained_N"]["feikes2003_PL"], atol=0.01)


def test_part_a_compliant_figures_are_pinned(tmp_path):
    """Rigid and compliant side by side (sancisi2017): defaults, calibrated, ACL-deficient; pinned."""
    import tomllib
    from pathlib import Path

    exp = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "part_a" / "expected.toml").read_text())["compliant"]
    res = run({"out": str(tmp_path)})
    f = res["knees"]["feikes2003"]["compliant"]
    np.testing.assert_allclose(f["default_att"] * 1e3, exp["feikes2003_att_mm"], atol=exp["tolerance_mm"])
    np.testing.assert_allclose(f["default_acl"], exp["feikes2003_acl_N"], atol=exp["tolerance_N"])
    c = res["knees"]["sancisi2017"]["compliant"]
    np.testing.assert_allclose(c["default_att"] * 1e3, exp["sancisi2017_att_mm"], atol=exp["tolerance_mm"])
    np.testing.assert_allclose(c["default_acl"], exp["sancisi2017_acl_N"], atol=exp["tolerance_N"])
    np.testing.assert_allclose(c["cal_att"] * 1e3, exp["sancisi2017_calibrated_att_mm"], atol=exp["calibrated_tolerance_mm"])
    np.testing.assert_allclose(c["cal_acl"], exp["sancisi2017_calibrated_acl_N"], atol=exp["calibrated_tolerance_N"])
    i30 = int(np.argmin(np.abs(c["cut_degs"] - 30.0)))
    assert (c["cal_cut_90"][i30] - c["cal_att_90"][i30]) * 1e3 == pytest.approx(
        exp["sancisi2017_acl_deficient_increase_30deg_90N_mm"], abs=0.05)
    assert "PREDICTED" in res["compliant_table"] and "compliant_vs_experiment.png" in res["files"]


def test_insertion_map_on_a_local_dask_cluster_equals_the_serial_run(tmp_path):
    """A real LocalCluster with two worker processes computes exactly what the serial run does."""
    from studies.insertion_map import run as run_map

    serial = run_map({"points_per_region": 60, "block": 7, "scheduler": "none"})
    cluster = run_map({"points_per_region": 60, "block": 7, "scheduler": "local", "workers": 2})
    np.testing.assert_array_equal(serial["best_t"], cluster["best_t"])
    np.testing.assert_array_equal(serial["best_f"], cluster["best_f"])
    assert serial["best_tibial_mm"] == cluster["best_tibial_mm"]


def test_unknown_scheduler_address_is_one_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "studies.insertion_map", "--points", "20", "--scheduler", "tcp://127.0.0.1:9"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "tcp://127.0.0.1:9" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_sensitivity_cluster_equals_serial_and_zero_sigma_is_the_nominal_plan(tmp_path):
    from studies.sensitivity import run as run_sens

    serial = run_sens({"samples": 4, "scheduler": "none", "sigma_mm": 1.5})
    cluster = run_sens({"samples": 4, "scheduler": "local", "workers": 2, "sigma_mm": 1.5, "out": str(tmp_path)})
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(serial["rows"]) == strip(cluster["rows"])  # exactly the same numbers, whoever computed them
    assert sorted(p.name for p in tmp_path.iterdir()) == [".aclplan-output", "replanned.png", "samples.csv", "summary.json"]
    zero = run_sens({"samples": 2, "scheduler": "none", "sigma_mm": 0.0})
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    nominal = solve_plan(load_case().problem)
    for r in zero["rows"]:
        assert r["ok"] and r["j_nominal"] == pytest.approx(nominal.deviation, rel=1e-9)
        assert r["j_best"] <= r["j_nominal"] * (1 + 1e-6)  # re-optimising cannot do worse than the plan it could keep


@pytest.mark.parametrize("args, match", [
    (["--sigma-mm", "-1"], "sigma_mm"), (["--samples", "0"], "samples"), (["--out", "/proc/x"], "out /proc/x"),
    (["--scheduler", "tcp://127.0.0.1:9", "--samples", "1"], "tcp://127.0.0.1:9"),
])
def test_sensitivity_bad_input(args, match):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "studies.sensitivity", *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_part_b_reproduces_its_pinned_recommendation(tmp_path):
    import tomllib
    from pathlib import Path

    from studies.part_b import run as run_b

    exp = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "part_b" / "expected.toml").read_text())
    res = run_b({"out": str(tmp_path)})
    s = res["summary"]
    assert s["native_footprints"]["tibial"]["fits_tunnel"] == exp["fits_tunnel"]["tibial"]
    assert s["native_footprints"]["femoral"]["fits_tunnel"] == exp["fits_tunnel"]["femoral"]
    for mode in ("native", "reconstructed"):
        rec = s["recommendation"][mode]
        assert sum(d is not None for d in s["deviation"][mode].values()) == exp[mode]["planned_pairs"]
        assert len(s["no_plan"][mode]) == 16 - exp[mode]["planned_pairs"]  # each with the planner's named reason
        assert all(m.startswith("no ") for m in s["no_plan"][mode].values())
        if exp[mode]["areas"] == "none":
            assert rec is None and not any(v == "ACCEPTABLE" for v in s["verdict"][mode].values())
            continue
        assert rec["areas"] == exp[mode]["areas"]
        assert rec["deviation"] == pytest.approx(exp[mode]["deviation"], rel=exp["rel_tolerance"])
        # the recommendation is the least deviation of the acceptable plans
        ok = [k for k, v in s["verdict"][mode].items() if v == "ACCEPTABLE"]
        assert rec["deviation"] == min(s["deviation"][mode][k] for k in ok)
    # each plan's whole tunnel lies in its own adjacent area, clear of the native footprint

    for (mode, t, f), plan in res["plans"].items():
        if isinstance(plan, str):
            continue
        fp = res["knee"].footprints["tibial"]
        u, v = plan.tibial_uv
        assert (u / (fp.semi_axes[0] + 4.5e-3)) ** 2 + (v / (fp.semi_axes[1] + 4.5e-3)) ** 2 >= 1 - 1e-9
        assert next(c for c in plan.checks if c.key == "tunnel_tibial").passed
    assert sorted(p.name for p in tmp_path.iterdir()) == [".aclplan-output", "forces.png", "part_b.json", "part_b.txt"]


@pytest.mark.slow
def test_part_b_on_the_measured_knee_in_native_and_compliant_modes():
    """studies/part_b/lenhart2015.toml, cut to one tibial area and two femoral ones at 0-90 deg by 30, native and
    compliant (its reconstructed mode takes minutes here: README, "Part B"): every pair planned or named; where no plan is acceptable each mode's least deviation is still reported and evaluated in
    the compliant knee by the exact path -- the compliant plan's there with its own graft, whose RMS force
    difference equals the plan's own RMS force error (the batch's) to 1e-3 N."""
    import tomllib
    from pathlib import Path

    from studies.part_b import run as run_b

    cfg = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "part_b" / "lenhart2015.toml").read_text())
    assert cfg["knee"] == "lenhart2015" and cfg["modes"] == ["native", "reconstructed", "compliant"]
    modes = ["native", "compliant"]
    res = run_b(dict(cfg, modes=modes, tibial_areas=["medial"], femoral_areas=["shallow", "high"], flexion_deg="0:90:30",
                     screening_points=8, max_starts=2, compliant_max_starts=1))
    s = res["summary"]
    assert res["knee"].name == "lenhart2015" and res["t_areas"] == ["medial"] and res["f_areas"] == ["shallow", "high"]
    assert not s["native_footprints"]["tibial"]["fits_tunnel"] and not s["native_footprints"]["femoral"]["fits_tunnel"]
    for mode in modes:
        assert set(s["deviation"][mode]) == {"medial/shallow", "medial/high"}
        assert all(m.startswith("no ") for m in s["no_plan"][mode].values())
        assert set(s["no_plan"][mode]) | set(s["verdict"][mode]) == set(s["deviation"][mode])
    best = s["recommendation"]["compliant"] or s["best_not_acceptable"]["compliant"]
    plan = res["plans"][("compliant", "medial", best["areas"].split("/")[1])]
    c = best["in_compliant_knee"]
    assert c["ok"] and c["angles"] == 4 and "optimised there" in c["graft"]
    assert c["rms_force_difference_N"] == pytest.approx(best["rms_force_error_N"], abs=1e-3)
    assert 20.0 <= plan.graft_mechanics["pretension"] <= 90.0
    with pytest.raises(Exception, match="unknown area 'middle'"):
        run_b(dict(cfg, tibial_areas=["middle"]))
    with pytest.raises(Exception, match="pretension_bounds_N"):
        run_b(dict(cfg, pretension_bounds_N=[90.0, 20.0]))


@pytest.mark.slow
def test_three_modes_study(tmp_path):
    """Each mode's plan evaluated in the compliant knee: the compliant-mode plan, optimised there, is
    the best of the three there, and its exact-path J equals its own plan's J; a knee whose compliant
    model cannot hold a graft is reported as a failure, not a number."""
    from studies.three_modes.run import run, table

    res = run({"cases": ["sancisi2017_compliant"], "modes": ["native", "compliant"], "out": str(tmp_path / "tm")})
    modes = res["cases"][0]["modes"]
    comp, nat = modes["compliant"], modes["native"]
    assert comp["in_compliant_knee"]["ok"] and nat["in_compliant_knee"]["ok"]
    assert comp["in_compliant_knee"]["deviation"] == pytest.approx(comp["deviation_own_mode"], rel=1e-6)
    assert comp["in_compliant_knee"]["deviation"] < nat["in_compliant_knee"]["deviation"]
    assert "compliant" in table(res) and (tmp_path / "tm" / "three_modes.png").is_file()


@pytest.mark.slow
def test_three_modes_on_the_measured_knee():
    """The compliant demo (lenhart2015, 0-90 deg): its compliant plan, evaluated by the exact path (IPOPT state by
    state, brentq on the slack length) in the compliant knee, has its own plan's J (the batch's) to 1e-6 and beats
    the native plan there; every angle, the lax 55-65 deg included, is evaluated."""
    from studies.three_modes.run import run

    res = run({"cases": ["demo_compliant"], "modes": ["native", "compliant"]})
    c = res["cases"][0]
    assert c["knee"] == "lenhart2015" and c["flexion_deg"] == list(np.arange(0.0, 91.0, 5.0))
    comp, nat = c["modes"]["compliant"], c["modes"]["native"]
    assert comp["success"] and comp["in_compliant_knee"]["ok"] and nat["in_compliant_knee"]["ok"]
    assert comp["in_compliant_knee"]["deviation"] == pytest.approx(comp["deviation_own_mode"], rel=1e-6)
    assert comp["in_compliant_knee"]["deviation"] < nat["in_compliant_knee"]["deviation"]
    assert np.all(np.isfinite(comp["in_compliant_knee"]["graft_force_N"]))


def test_lenhart2015_study_reproduces_its_pinned_figures(tmp_path):
    """The measured knee against its peer and the experiments (studies/lenhart2015/expected.toml): every figure,
    the failed states in the same places; the targets' verdicts follow from the figures and the peer's table."""
    import json
    import tomllib
    from pathlib import Path

    from studies.lenhart2015.run import document, run as run_lenhart, text

    exp = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "lenhart2015" / "expected.toml").read_text())
    res = run_lenhart({"out": str(tmp_path / "out")})
    doc = document(res)

    def same(mine, pinned, tol):
        mine = np.array([np.nan if v is None else v for v in mine], float)
        assert np.array_equal(np.isnan(mine), np.isnan(pinned))
        np.testing.assert_allclose(mine[~np.isnan(mine)], np.array(pinned)[~np.isnan(pinned)], atol=tol)

    d = exp["drawer_25deg"]
    for key, tol in (("att_mm", exp["tolerance_mm"]), ("acl_N", exp["tolerance_N"]), ("am_N", exp["tolerance_N"]),
                     ("pl_N", exp["tolerance_N"]), ("rotation_deg", exp["tolerance_deg"])):
        same(doc["drawer_25deg"][key], d[key], tol)
    assert doc["acl_deficient_increase_100N_mm"] == pytest.approx(d["acl_deficient_increase_100N_mm"], abs=exp["tolerance_mm"])
    for key in ("am_N", "pl_N"):
        same(doc["passive"][key], exp["passive"][key], exp["tolerance_N"])
    same(doc["sakane"]["acl_N"], exp["sakane"]["acl_N"], exp["tolerance_N"])
    same(doc["sakane"]["att_mm"], exp["sakane"]["att_mm"], exp["tolerance_mm"])
    same(doc["kssta"]["intact"], exp["kssta"]["intact_mm"], exp["tolerance_mm"])
    same(doc["kssta"]["acl_cut"], exp["kssta"]["acl_cut_mm"], exp["tolerance_mm"])
    for name, (att, acl, rot) in exp["sensitivity"].items():
        s = doc["sensitivity"][name]
        assert (s["att_mm"], s["acl_N"], s["rotation_deg"]) == (pytest.approx(att, abs=exp["tolerance_mm"]),
                                                                pytest.approx(acl, abs=exp["tolerance_N"]),
                                                                pytest.approx(rot, abs=exp["tolerance_deg"]))
    peer = res["peer"]
    for key, ref in (("att_mm", peer["drawer"]["att_mm"][-1]), ("acl_N", peer["drawer"]["acl_resultant_N"][-1]),
                     ("rotation_deg", peer["drawer"]["rotation_deg"][-1])):
        t = doc["targets"][key]
        assert t["met"] == (abs(doc["drawer_25deg"][key][-1] - ref) <= peer["targets"][key])
    assert "NOT met" in text(res) and (tmp_path / "out" / "lenhart2015_vs_peer.png").exists()
    assert json.loads((tmp_path / "out" / "lenhart2015.json").read_text())["knee"] == "lenhart2015"


def test_lenhart2015_study_bad_config_is_one_line(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "c.toml"
    cfg.write_text("sensitivty = false\n")
    r = subprocess.run([sys.executable, "-m", "studies.lenhart2015", "--config", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown config key 'sensitivty'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("study", ["part_b", "three_modes"])
def test_a_study_names_an_unknown_mode(study):
    import importlib

    from studies.common import StudyError

    run_study = importlib.import_module(f"studies.{study}.run").run
    with pytest.raises(StudyError, match="config 'modes': unknown mode 'rigid' \\(native, reconstructed, compliant\\)"):
        run_study({"modes": ["native", "rigid"]})
