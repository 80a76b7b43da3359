import json

import numpy as np
import pytest

from conftest import run_cli

pytestmark = pytest.mark.slow  # runs the installed commands and the studies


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
    assert sorted(p.name for p in out.iterdir()) == [".aclplan-output", "forces.png", "simulation.csv", "simulation.json"]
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


def _feikes_text():
    from anatomy.io import bundled_path

    return bundled_path("feikes2003").read_text()


def test_original_topology_from_a_sphere_on_sphere_file(tmp_path):
    """Contacts as femoral spheres in concave tibial spheres: seven bodies, A_N 36x32 of rank 31."""
    text = _feikes_text().replace('''kind = "sphere_on_plane"
sphere_centre_femur = [-5.0, 0.6, -22.3]
plane_point_tibia = [-5.0, -20.2, -22.3]
plane_normal_tibia = [0.0, 1.0, 0.0]''', '''kind = "sphere_on_sphere"
sphere_centre_femur = [-5.0, 0.6, -22.3]
tibial_centre_tibia = [-5.0, 79.8, -22.3]
radius = 20.8''').replace('''kind = "sphere_on_plane"
sphere_centre_femur = [5.0, -0.6, 22.3]
plane_point_tibia = [5.0, -20.2, 22.3]
plane_normal_tibia = [0.0, 1.0, 0.0]''', '''kind = "sphere_on_sphere"
sphere_centre_femur = [5.0, -0.6, 22.3]
tibial_centre_tibia = [5.0, 79.8, 22.3]
radius = 19.6''')
    assert text.count("sphere_on_sphere") == 2
    knee = tmp_path / "spheres.toml"
    knee.write_text(text)
    r = run_cli("simulate", "--knee", str(knee), "--json", "--flexion-deg", "0,45,90")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)["davies"]
    assert (d["rows"], d["cols"], d["rank"], d["primary"], d["bodies"]) == (36, 32, 31, ["Fx"], 7)


def test_left_knee_file_gives_the_right_knee_forces(tmp_path):
    import re

    def flip(match):
        x, y, z = (float(v) for v in match.group(1).split(","))
        return f"[{x}, {y}, {-z}]"

    text = re.sub(r"\[(-?[\d.]+, -?[\d.]+, -?[\d.]+)\]", flip, _feikes_text()).replace('side = "right"', 'side = "left"')
    left = tmp_path / "left.toml"
    left.write_text(text)
    a = json.loads(run_cli("simulate", "--knee", str(left), "--json", "--flexion-deg", "0:90:30").stdout)
    b = json.loads(run_cli("simulate", "--json", "--flexion-deg", "0:90:30").stdout)
    for name in b["forces_N"]:
        np.testing.assert_allclose(a["forces_N"][name], b["forces_N"][name], atol=1e-9)


def test_unusable_out_folder_fails_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for cmd in (["simulate"], ["plan"]):
        r = run_cli(*cmd, "--out", str(blocker / "sub"))
        assert r.returncode == 2 and "is not a folder" in r.stderr
        assert r.stdout == ""  # nothing computed or printed first


def test_the_compliant_text_tables_read_back_as_the_json():
    """`simulate --model compliant` with two loads: the text's main table (at the largest load) and its load-ATT
    table give the JSON's ATT [mm], rotation [deg] and ACL force [N] to the printed 0.01."""
    import json

    args = ("simulate", "--model", "compliant", "--flexion-deg", "0,30", "--load-N", "50,110")
    doc = json.loads(run_cli(*args, "--json").stdout)
    lines = run_cli(*args).stdout.splitlines()
    att, rot = np.array(doc["att_mm"]), np.array(doc["rotation_deg"])

    def table(marker):
        """(header, the two data rows as numbers) of the table whose header line holds marker."""
        h = next(i for i, l in enumerate(lines) if l.startswith("flexion_deg") and marker in l)
        head = lines[h].split()
        return head, np.array([[float(x) for x in l.split()[:len(head) - 1]] for l in lines[h + 2:h + 4]])

    head, main = table("ATT_mm")
    np.testing.assert_allclose(main[:, [0, head.index("ATT_mm"), head.index("rotation_deg"), head.index("ACL_N")]],
                               np.column_stack([[0.0, 30.0], att[:, 1], rot[:, 1], np.array(doc["ligament_forces_N"]["ACL"])[:, 1]]),
                               atol=0.0051)
    _, laxity = table("110N")
    np.testing.assert_allclose(laxity, np.column_stack([[0.0, 30.0], att[:, 0]]), atol=0.0051)


def test_simulate_without_a_knee_is_feikes2003_rigid_and_the_measured_knee_compliant():
    """The default knee follows the model: the published generic knee for the rigid method, lenhart2015 for the
    compliant one, whose lax 60 deg (every strand under 1 N at rest) is held by its plateaus and reported."""
    import json

    rigid = json.loads(run_cli("simulate", "--json", "--flexion-deg", "60").stdout)
    comp = json.loads(run_cli("simulate", "--model", "compliant", "--json", "--flexion-deg", "60").stdout)
    assert rigid["knee"] == "feikes2003" and comp["knee"] == "lenhart2015"
    assert comp["status"] == [["ok"]] and comp["att_mm"][0][0] > 0.0
    assert max(v[0] for v in comp["rest"]["fibre_forces_N"].values()) < 1.0
