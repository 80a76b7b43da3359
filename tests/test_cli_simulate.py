import json

import numpy as np
import pytest

from conftest import run_cli


def test_simulate_json_document():
    r = run_cli("simulate", "--json", "--flexion-deg", "0,30,60,90")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["flexion_deg"] == [0.0, 30.0, 60.0, 90.0]
    assert set(doc["forces_N"]) == {"ACL", "PCL", "MCL", "medial", "lateral"}
    assert doc["davies"]["rows"] == 24 and doc["davies"]["cols"] == 22 and doc["davies"]["rank"] == 21
    assert doc["davies"]["primary"] == ["Fx"]
    assert len(doc["pose"]) == 4 and len(doc["pose"][0]["R"]) == 3 and len(doc["pose"][0]["p_mm"]) == 3
    assert len(doc["Mz_Nm"]) == 4 and len(doc["flags"]) == 4
    assert doc["equilibrium_residual"] < 1e-9
    # magnitudes are the absolute values of the signed forces
    for name, values in doc["forces_N"].items():
        np.testing.assert_allclose(doc["force_magnitudes_N"][name], np.abs(values))
    # the flags say which elements are in a non-physical state, consistent with the signs
    for i, flags in enumerate(doc["flags"]):
        negative = {n for n, v in doc["forces_N"].items() if v[i] < -1e-6}
        assert {f.split()[0] for f in flags} == negative


def test_simulate_table_and_out(tmp_path):
    out = tmp_path / "res"
    r = run_cli("simulate", "--knee", "sancisi2017", "--flexion-deg", "0:90:15", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "Davies: A_N 24x22, rank 21" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["forces.png", "simulation.csv", "simulation.json"]
    lines = (out / "simulation.csv").read_text().splitlines()
    assert lines[0].startswith("flexion_deg,ACL_N") and len(lines) == 8
    assert (out / "forces.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args, match", [
    (["--knee", "sancisi2017", "--flexion-deg", "0:120:10"], "outside the reachable range"),
    (["--knee", "nosuch"], "not a bundled knee"),
    (["--flexion-deg", "0:abc"], "--flexion-deg"),
    (["--load-N", "nan"], "--load-N"),
    (["--load-point-mm", "1,2"], "--load-point-mm"),
])
def test_simulate_user_errors(tmp_path, args, match):
    out = tmp_path / "out"
    r = run_cli("simulate", *args, "--out", str(out))
    assert r.returncode == 2
    errors = [l for l in r.stderr.splitlines() if l.startswith("aclplan: error")]
    assert len(errors) == 1 and match in errors[0]
    assert "Traceback" not in r.stderr
    assert not out.exists() or not any(out.iterdir())


def test_bad_knee_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('schema = "knee/1"\n[[ligament]]\nname = "ACL"\nfemur = [0, 0, 0]\n')
    r = run_cli("simulate", "--knee", str(bad))
    assert r.returncode == 2 and "missing field 'tibia'" in r.stderr and "Traceback" not in r.stderr
