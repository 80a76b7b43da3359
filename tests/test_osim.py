"""OpenSim models in: the Lenhart 2015 knee read from its .osim, against OpenSim 4.6 itself (the peer,
where its wheel is installed), and small hand-written models for every error path."""

import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from anatomy.osim import OsimError, read_osim

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from opensim_peer import LENHART_COORDINATES as COORDS, LENHART_MODEL as LENHART, lenhart_or_skip, random_poses  # noqa: E402


@pytest.fixture(scope="module")
def lenhart():
    return read_osim(LENHART, exclude=("ITB1",))


def test_the_lenhart_knee_is_read_as_published(lenhart):
    imp = lenhart
    assert imp.joint == "knee_r" and (imp.femur_body, imp.tibia_body) == ("femur_distal_r", "tibia_proximal_r")
    assert imp.coordinates == COORDS and len(imp.strands) == 55
    counts = {}
    for s in imp.strands:
        counts[s.bundle] = counts.get(s.bundle, 0) + 1
    assert counts == {"ACLam": 6, "ACLpl": 6, "PCLal": 5, "PCLpm": 5, "MCLs": 6, "MCLd": 5, "MCLp": 5, "LCL": 4, "PFL": 5,
                      "pCAP": 8}
    k = {b: {s.stiffness for s in imp.strands if s.bundle == b} for b in counts}
    assert k["ACLam"] == {820.0} and k["PCLpm"] == {300.0} and k["LCL"] == {600.0} and k["PFL"] == {440.0}
    assert {s.ligament for s in imp.strands} == {"ACL", "PCL", "MCL", "LCL", "PFL", "pCAP"}
    acl = next(s for s in imp.strands if s.name == "ACLam1")  # the file's numbers, metres
    text = LENHART.read_text()
    block = text[text.index('<Blankevoort1991Ligament name="ACLam1">'):]
    locs = re.findall(r"<location>([^<]+)</location>", block)[:2]
    np.testing.assert_allclose(acl.femur, [float(v) for v in locs[0].split()], atol=1e-15)
    np.testing.assert_allclose(acl.tibia, [float(v) for v in locs[1].split()], atol=1e-15)
    assert {w: (imp.wraps[w].kind, imp.wraps[w].side) for w in imp.wraps} == {
        "Capsule_r": ("cylinder", "femur"), "Med_LigP_r": ("ellipsoid", "tibia"), "Med_Lig_r": ("ellipsoid", "tibia")}
    assert imp.wraps["Capsule_r"].dimensions == pytest.approx((0.018, 0.5))
    left = dict(imp.left_out)
    assert left["ITB1"].startswith("excluded") and left["PT1"] == "does not span the knee joint" and len(left) == 21


def test_straight_strands_equal_opensims_lengths_and_forces_at_random_poses(lenhart):
    """Every strand OpenSim treats as a straight line (no wrap object), at 60 random poses: the imported
    insertions, the project's pose convention x_femur = p + Rz(-flex) Rx(add) Ry(rot) x_tibia, and OpenSim's
    own GeometryPath agree to 1e-6 mm; the project's fibre law on those lengths gives OpenSim's spring force."""
    from planner.model import fibres as law
    from planner.model.backend import NUMPY
    from planner.model.elements import rotation

    straight = [s for s in lenhart.strands if not s.wraps]
    assert len(straight) == 31
    poses = random_poses(60)
    peer = lenhart_or_skip(poses, [s.name for s in straight])
    mine = np.array([[np.linalg.norm(s.femur - (q[3:] + rotation(NUMPY, q[0], q[1], q[2]) @ s.tibia)) for s in straight]
                     for q in poses])
    worst = float(np.max(np.abs(mine - np.array(peer["lengths"]))))
    print(f"straight strands: largest length difference from OpenSim {worst * 1e3:.1e} mm over 60 poses")
    assert worst < 1e-9  # [m]: 1e-6 mm
    k = np.array([s.stiffness for s in straight])
    l0 = np.array([s.slack_length for s in straight])
    f = law.force(mine / l0 - 1.0, k)
    assert np.max(f) > 50.0  # the poses stretch some strands well into the linear region
    np.testing.assert_allclose(f, np.array(peer["forces"]), rtol=1e-9, atol=1e-6)


# -- small hand-written models: every error path ----------------------------------------------------

JOINT = """<CustomJoint name="{name}"><socket_parent_frame>/bodyset/femur</socket_parent_frame>
<socket_child_frame>/bodyset/tibia</socket_child_frame><SpatialTransform>
<TransformAxis name="rotation1"><coordinates>flex</coordinates><axis>{ax1}</axis><LinearFunction name="function"><coefficients>{c1} 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="rotation2"><coordinates>add</coordinates><axis>1 0 0</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="rotation3"><coordinates>rot</coordinates><axis>0 1 0</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="translation1"><coordinates>tx</coordinates><axis>1 0 0</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="translation2"><coordinates>ty</coordinates><axis>0 1 0</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="translation3"><coordinates>tz</coordinates><axis>0 0 1</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
</SpatialTransform></CustomJoint>"""


def _lig(name, a="femur", b="tibia", wrap="", extra="", third=""):
    w = f"<PathWrapSet><objects><PathWrap name='w'><wrap_object>{wrap}</wrap_object></PathWrap></objects></PathWrapSet>" if wrap else ""
    pts = f"<PathPoint name='p1'><socket_parent_frame>/bodyset/{a}</socket_parent_frame><location>0 0.01 0</location></PathPoint>"
    if third:
        pts += f"<PathPoint name='p3'><socket_parent_frame>/bodyset/{third}</socket_parent_frame><location>0 0 0</location></PathPoint>"
    pts += f"<PathPoint name='p2'><socket_parent_frame>/bodyset/{b}</socket_parent_frame><location>0.01 -0.02 0</location></PathPoint>"
    return (f"<Blankevoort1991Ligament name='{name}'><GeometryPath name='g'><PathPointSet><objects>{pts}</objects></PathPointSet>"
            f"{w}</GeometryPath><linear_stiffness>500</linear_stiffness><slack_length>0.02</slack_length>{extra}"
            "</Blankevoort1991Ligament>")


def _model(tmp_path, ligs=None, joint=None, wraps="", body3=""):
    ligs = ligs if ligs is not None else [_lig("ACLam1"), _lig("PCLal1"), _lig("MCLs1")]
    text = ("<OpenSimDocument Version='40000'><Model name='m'><length_units>meters</length_units><BodySet><objects>"
            f"<Body name='femur'><WrapObjectSet><objects>{wraps}</objects></WrapObjectSet></Body><Body name='tibia'/>{body3}"
            "</objects></BodySet><JointSet><objects>" + (joint or JOINT.format(name="knee", ax1="0 0 1", c1="-1")) +
            "</objects></JointSet><ForceSet><objects>" + "".join(ligs) + "</objects></ForceSet></Model></OpenSimDocument>")
    p = tmp_path / "m.osim"
    p.write_text(text)
    return p


def test_a_small_model_is_read(tmp_path):
    wrap = ("<WrapCylinder name='cyl'><xyz_body_rotation>0 0 0</xyz_body_rotation><translation>0 0 0</translation>"
            "<quadrant>all</quadrant><radius>0.01</radius><length>0.1</length></WrapCylinder>")
    imp = read_osim(_model(tmp_path, [_lig("ACLam1", wrap="cyl"), _lig("PCLal1"), _lig("MCLs1")], wraps=wrap))
    assert [s.name for s in imp.strands] == ["ACLam1", "PCLal1", "MCLs1"] and imp.strands[0].wraps == ("cyl",)
    assert imp.wraps["cyl"].kind == "cylinder" and imp.wraps["cyl"].dimensions == (0.01, 0.1)
    np.testing.assert_allclose(imp.strands[0].femur, [0, 0.01, 0]) and len(imp.source["sha256"]) == 64


@pytest.mark.parametrize("make, match", [
    (lambda p: (p.write_text("<not xml"), p)[1], "malformed XML"),
    (lambda p: (p.write_text("<OpenSimDocument/>"), p)[1], "no OpenSimDocument/Model"),
    (lambda p: _model(p.parent, joint=JOINT.format(name="knee", ax1="1 0 0", c1="-1")), "rotation1: axis 1 0 0 is not 0 0 1"),
    (lambda p: _model(p.parent, joint=JOINT.format(name="knee", ax1="0 0 1", c1="1")), "coefficients -1 0"),
    (lambda p: _model(p.parent, [_lig("ACLam1", third="thigh"), _lig("PCLal1")], body3="<Body name='thigh'/>"),
     "ligament 'ACLam1' passes through a third body ('thigh')"),
    (lambda p: _model(p.parent, [_lig("ACLam1", extra="<transition_strain>0.1</transition_strain>")]),
     "transition_strain 0.1 is not supported"),
    (lambda p: _model(p.parent, [_lig("ACLam1", wrap="tor")], wraps="<WrapTorus name='tor'/>"),
     "wrap object 'tor' is a WrapTorus: only WrapEllipsoid and WrapCylinder"),
    (lambda p: _model(p.parent, [_lig("ACLam1", wrap="nope")]), "wrap object 'nope' is not in the model"),
    (lambda p: _model(p.parent, [_lig("ACLam1", wrap="e")], wraps="<WrapEllipsoid name='e'><quadrant>+x</quadrant>"
                      "<dimensions>0.01 0.01 0.01</dimensions></WrapEllipsoid>"), "quadrant '+x' is not supported"),
    (lambda p: _model(p.parent, [_lig("XYZ1", a="femur", b="femur")]), "no CustomJoint has cruciate ligaments"),
])
def test_what_the_importer_cannot_represent_is_one_line_naming_it(tmp_path, make, match):
    path = make(tmp_path / "m.osim")
    with pytest.raises(OsimError, match=re.escape(match)) as info:
        read_osim(path)
    assert "\n" not in str(info.value)


def test_joint_and_bundle_options(tmp_path):
    path = _model(tmp_path, [_lig("acl_a_1"), _lig("ACLam1"), _lig("PCLal1")])
    with pytest.raises(OsimError, match="--joint hip: no CustomJoint of that name"):
        read_osim(path, joint="hip")
    imp = read_osim(path, bundles=r"(?P<bundle>(?P<ligament>[a-zA-Z]{3})[a-z]*)")
    assert [(s.bundle, s.ligament) for s in imp.strands] == [("acl", "acl"), ("ACLam", "ACL"), ("PCLal", "PCL")]
    with pytest.raises(OsimError, match="needs a group named 'bundle'"):
        read_osim(path, bundles=r"(?P<x>.*)")


def test_exclude_names_a_strand_its_bundle_or_its_ligament(tmp_path):
    """--exclude leaves out the strands it names by their own name, bundle or ligament (by the bundle rule in force);
    a name that matches none of the model's strands is an error naming it, not a silent no-op."""
    path = _model(tmp_path, [_lig("ACLam1"), _lig("ACLam2"), _lig("ACLpl1"), _lig("PCLal1"), _lig("MCLs1")])

    def kept(*names, **kw):
        imp = read_osim(path, exclude=names, **kw)
        assert sorted(n for n, why in imp.left_out if why.startswith("excluded")) == sorted(
            {s for s in ("ACLam1", "ACLam2", "ACLpl1", "PCLal1", "MCLs1")} - {s.name for s in imp.strands})
        return [s.name for s in imp.strands]
    assert kept("ACLam2") == ["ACLam1", "ACLpl1", "PCLal1", "MCLs1"]
    assert kept("ACLam") == ["ACLpl1", "PCLal1", "MCLs1"]  # a bundle
    assert kept("ACL", "MCLs1") == ["PCLal1"]  # a ligament and a strand
    two = r"(?P<bundle>(?P<ligament>[A-Z]{2})[A-Za-z]*)\d"  # ligaments named by two capitals: AC, PC, MC
    assert kept("AC", bundles=two) == ["PCLal1", "MCLs1"]
    with pytest.raises(OsimError, match="--exclude 'ACL': no Blankevoort1991Ligament, bundle or ligament"):
        read_osim(path, exclude=("ACL",), bundles=two)
    with pytest.raises(OsimError, match=re.escape("--exclude 'ITB': no Blankevoort1991Ligament, bundle or ligament of "
                                                  "that name in m.osim")) as info:
        read_osim(path, exclude=("ACL", "ITB"))
    assert "\n" not in str(info.value)


def test_knee_import_errors_are_one_line_and_write_nothing(tmp_path):
    from conftest import run_cli

    out = tmp_path / "k.toml"
    contacts = tmp_path / "c.toml"
    contacts.write_text("[[contact]]\nname = 'medial'\n")
    r = run_cli("knee", "import", str(LENHART), "--contacts", str(contacts), "--out", str(out))
    assert r.returncode != 0 and "ligament 'ITB1' passes through a third body ('pelvis')" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr and not out.exists()
    r = run_cli("knee", "import", str(tmp_path / "none.osim"), "--contacts", str(contacts), "--out", str(out))
    assert r.returncode != 0 and "none.osim: cannot read" in r.stderr and not out.exists()
    r = run_cli("knee", "import", str(LENHART), "--exclude", "ITB1", "--contacts", str(contacts), "--out", str(out))
    assert r.returncode != 0 and "the two condyle contacts" in r.stderr and not out.exists()
    r = run_cli("knee", "import", str(LENHART), "--exclude", "ITB1", "--contacts", str(tmp_path / "no.toml"), "--out", str(out))
    assert r.returncode != 0 and "no.toml" in r.stderr and len(r.stderr.strip().splitlines()) == 1 and not out.exists()


def _knee_doc(**wrap):
    import tomllib

    doc = tomllib.loads((ROOT / "anatomy" / "data" / "sancisi2017.toml").read_text())
    w = {"name": "cap", "kind": "cylinder", "side": "femur", "centre": [-20.0, 0.0, 0.0],
         "axes": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "radius": 18.0, "length": 500.0}
    w.update(wrap)
    doc["wrap"] = [w]
    doc["fibre"] = [{"name": "pCAP1", "ligament": "pCAP", "bundle": "pCAP", "femur": [-25.0, 10.0, 5.0],
                     "tibia": [-28.0, -20.0, 4.0], "stiffness_N": 500.0, "slack_length": 30.0, "wrap": "cap"}]
    return doc


def test_knee_files_carry_wraps_bundles_and_slack_lengths():
    import tomllib

    from anatomy.io import KneeDataError, parse_knee
    from anatomy.writer import knee_toml
    from planner.model.compliant import CompliantError, CompliantKnee

    knee = parse_knee(_knee_doc(), "k")
    f = knee.fibres[0]
    assert (f.bundle, f.wrap, f.slack_length) == ("pCAP", "cap", pytest.approx(0.030))
    assert f.reference_strain == pytest.approx(np.linalg.norm(f.femur - f.tibia) / 0.030 - 1.0)
    w = knee.wraps["cap"]
    assert w.kind == "cylinder" and w.dimensions == pytest.approx((0.018, 0.5))
    again = parse_knee(tomllib.loads(knee_toml(knee, [])), "again")
    g = again.fibres[0]
    assert (g.name, g.bundle, g.wrap, g.stiffness) == (f.name, f.bundle, f.wrap, f.stiffness)
    assert g.slack_length == pytest.approx(f.slack_length, rel=1e-12) and np.allclose(g.tibia, f.tibia, atol=1e-15)
    assert again.wraps["cap"].dimensions == pytest.approx(w.dimensions)
    np.testing.assert_allclose(again.wraps["cap"].centre, w.centre, atol=1e-15)
    with pytest.raises(KneeDataError, match="fibre 'pCAP1': field 'wrap' names 'cap', which is no"):
        doc = _knee_doc()
        doc["wrap"][0]["name"] = "other"
        parse_knee(doc, "k")
    with pytest.raises(KneeDataError, match="'axes' must be three orthonormal rows"):
        parse_knee(_knee_doc(axes=[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), "k")
    with pytest.warns(UserWarning, match="wrap 'cap' axes are 9.4e-05 off orthonormal; orthonormalised"):
        rounded = parse_knee(_knee_doc(axes=[[0.9453, 0.3249, -0.0286], [-0.3255, 0.9453, -0.0218], [0.0200, 0.0299, 0.9994]]), "k")
    a = rounded.wraps["cap"].axes
    np.testing.assert_allclose(a @ a.T, np.eye(3), atol=1e-15)
    assert np.abs(a - [[0.9453, 0.3249, -0.0286], [-0.3255, 0.9453, -0.0218], [0.0200, 0.0299, 0.9994]]).max() < 1e-4
    with pytest.raises(KneeDataError, match="'kind'"):
        parse_knee(_knee_doc(kind="torus"), "k")
    assert CompliantKnee(knee).elements[-1].kind == "cylinder_femur"
    with pytest.raises(CompliantError, match="fibre 'pCAP1' wraps over a cylinder fixed in the tibia \\('cap'\\): only"):
        CompliantKnee(parse_knee(_knee_doc(side="tibia"), "k"))


@pytest.mark.slow
def test_knee_import_writes_the_measured_knee(tmp_path):
    """The CLI on lenhart2015.osim with the mesh fits as its contacts file: the knee/1 file loads, keeps the 55
    strands and wraps, and its rigid version (derived by the isometric rule) is the bundled knee's."""
    import json

    from conftest import load_quiet, run_cli
    from anatomy import load_knee
    from studies.lenhart2015.make_knee import fits

    extra, _ = fits()
    lines = []
    for c in extra["contact"]:
        lines.append("[[contact]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in c.items()]
    lines.append("[landmarks]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in extra["landmarks"].items()]
    contacts = tmp_path / "contacts.toml"
    contacts.write_text("\n".join(lines) + "\n")
    out = tmp_path / "lenhart.toml"
    r = run_cli("knee", "import", str(LENHART), "--exclude", "ITB1", "--contacts", str(contacts), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["strands"] == 55 and summary["wraps"] == ["Capsule_r", "Med_LigP_r", "Med_Lig_r"]
    assert summary["reachable_deg"][0] <= 0 and summary["reachable_deg"][1] >= 90
    mine, bundled = load_knee(str(out)), load_quiet("lenhart2015")
    assert len(mine.fibres) == 55 and set(mine.wraps) == set(bundled.wraps)
    for a, b in zip(mine.ligaments, bundled.ligaments):
        assert a.name == b.name and np.allclose(a.femur, b.femur, atol=1e-12) and abs(a.length - b.length) < 1e-9


def test_a_point_on_a_body_welded_to_the_femur_through_rotated_frames_by_hand(tmp_path):
    """A body 'cart' welded to the femur: the weld's parent frame on the femur at (10, 0, 0) mm turned (0.3, 0.2, 0)
    rad, its child frame on the cart at (0, 2, 0) mm turned 0.5 rad about z (OpenSim's body-fixed XYZ: Rx Ry Rz).  The
    frames coincide, so a cart point x_c is x_femur = t_p + Rx(0.3) Ry(0.2) Rz(0.5)^T (x_c - t_c), by hand; the
    ligament from the cart is a femur-tibia strand."""
    weld = ("<WeldJoint name='w1'><socket_parent_frame>femur_offset</socket_parent_frame><socket_child_frame>cart_offset"
            "</socket_child_frame><frames><PhysicalOffsetFrame name='femur_offset'><socket_parent>/bodyset/femur</socket_parent>"
            "<translation>0.01 0 0</translation><orientation>0.3 0.2 0</orientation></PhysicalOffsetFrame>"
            "<PhysicalOffsetFrame name='cart_offset'><socket_parent>/bodyset/cart</socket_parent><translation>0 0.002 0"
            "</translation><orientation>0 0 0.5</orientation></PhysicalOffsetFrame></frames></WeldJoint>")
    path = _model(tmp_path, [_lig("ACLam1", a="cart"), _lig("PCLal1"), _lig("MCLs1")],
                  joint=JOINT.format(name="knee", ax1="0 0 1", c1="-1") + weld, body3="<Body name='cart'/>")
    imp = read_osim(path)
    c, s = math.cos(0.3), math.sin(0.3)
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    c, s = math.cos(0.2), math.sin(0.2)
    ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c, s = math.cos(0.5), math.sin(0.5)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    want = np.array([0.01, 0, 0]) + rx @ ry @ rz.T @ (np.array([0, 0.01, 0]) - np.array([0, 0.002, 0]))
    strand = next(x for x in imp.strands if x.name == "ACLam1")
    np.testing.assert_allclose(strand.femur, want, atol=1e-15)
    np.testing.assert_allclose(strand.tibia, [0.01, -0.02, 0], atol=1e-15)


def test_a_model_in_millimetres_reads_in_metres(tmp_path):
    """The same small model written in millimetres (length_units, point locations, slack lengths) reads as the one
    in metres."""
    path = _model(tmp_path)
    metres = read_osim(path)
    text = path.read_text().replace("<length_units>meters</length_units>", "<length_units>millimeters</length_units>")
    text = text.replace("<location>0 0.01 0</location>", "<location>0 10 0</location>")
    text = text.replace("<location>0.01 -0.02 0</location>", "<location>10 -20 0</location>")
    text = text.replace("<slack_length>0.02</slack_length>", "<slack_length>20</slack_length>")
    (tmp_path / "mm.osim").write_text(text)
    mm = read_osim(tmp_path / "mm.osim")
    for a, b in zip(metres.strands, mm.strands):
        np.testing.assert_allclose(b.femur, a.femur, atol=1e-15)
        np.testing.assert_allclose(b.tibia, a.tibia, atol=1e-15)
        assert b.slack_length == pytest.approx(a.slack_length, abs=1e-15) == 0.02
