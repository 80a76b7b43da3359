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
    assert names == ["acl_vs_experiment.csv", "acl_vs_experiment.png", "forces_sancisi2017.csv", "forces_sancisi2017.png"]
    r = res["knees"]["sancisi2017"]
    assert r["acl_at_experiment"].shape == (5,)
    assert "sancisi2017" in res["table"]
