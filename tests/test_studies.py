import numpy as np

from studies.part_a import run
from studies.part_a.run import band_error, load_experiment


def test_band_error_by_hand():
    np.testing.assert_allclose(band_error(np.array([50.0, 70.0, 120.0]), np.array([60.0] * 3), np.array([100.0] * 3)),
                               [-10.0, 0.0, 20.0])


def test_experiment_band_is_derived_from_bundles():
    exp = load_experiment()
    np.testing.assert_allclose(exp["acl_band_low_N"], np.maximum(exp["am_bundle_N"], exp["pl_bundle_N"]))
    np.testing.assert_allclose(exp["acl_band_high_N"], exp["am_bundle_N"] + exp["pl_bundle_N"])


def test_part_a_smoke(tmp_path):
    res = run({"knees": ["sancisi2017"], "flexion_deg": [0.0, 90.0, 30.0], "out": str(tmp_path)})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["acl_vs_experiment.csv", "acl_vs_experiment.png", "bundles_vs_experiment.csv",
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
    figures = json.loads(r.stdout[r.stdout.index("{"):])
    for key in ("native_pairs_per_s", "reconstructed_pairs_per_s", "plan_s", "baseline_pairs_per_s"):
        assert figures[key] > 0
    # the fast paths compute the same forces as the baselines they are timed against
    assert figures["native_vs_baseline_max_diff_N"] < 1e-8
    assert figures["reconstructed_vs_baseline_max_diff_N"] < 1e-8
