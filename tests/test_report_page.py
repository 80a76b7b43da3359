"""report.html as a document (no browser): the verdict first, the side, no contradictions, user units."""

import re
from dataclasses import replace

import pytest

from planner.app import plan_doc
from planner.app.case import load_case, points_case_path
from planner.app.plan_figures import plan_files
from planner.planning.multistart import solve_plan


def _page(case):
    res = solve_plan(case.problem)
    doc = plan_doc.to_dict(res)
    doc["provenance"] = plan_doc.provenance(case)
    return res, doc, plan_files(res, doc)["report.html"]


@pytest.fixture(scope="module")
def demo():
    return _page(load_case())


@pytest.fixture(scope="module")
def points():
    case = load_case(points_case_path())
    return _page(replace(case, problem=replace(case.problem, robust=False)))


def test_the_first_screen_is_the_verdict_and_the_side(demo, points):
    for (res, doc, page), status, drill in ((demo, "ACCEPTABLE", True), (points, "NOT ACCEPTABLE", False)):
        first = page[page.index("<body>"):page.index("Clinical checks")]
        assert first.index(f">{status} &mdash;") < first.index("identification") < first.index("insertion [mm]")
        assert f"{res.side.upper()} knee" in first and "feikes2003 (RIGHT)" in first
        assert ("Drill here" in first) is drill and ("Do not drill this plan" in first) is not drill
    _, doc, page = points
    reasons = re.findall(r"<li>(.*?)</li>", page[page.index('id="reasons"'):page.index("</ol>")])
    heads = [r.split(":")[0] for r in reasons]
    assert heads[:4] == ["roof impingement", "femoral back wall", "the 9 mm tibial tunnel leaves its region",
                         "the 9 mm femoral tunnel leaves its region"] and heads[4].startswith("the graft shortens by")


def test_no_python_reprs_or_float_noise_and_user_units(demo):
    res, doc, page = demo
    prov = page[page.index("<h2>Provenance"):page.index("<script")]
    for bad in ("np.float64", "GraftSpec(", "DrawerLoad(", "ObjectiveSpec(", "0000000000", "9999999999"):
        assert bad not in prov, bad
    for name in ("tunnel_diameter_mm", "fixation_deg", "load_N", "back_wall_mm", "landmark_sigma_mm", "graft_stiffness_N_per_mm"):
        assert f">{name}<" in prov
    params = doc["provenance"]["parameters"]
    assert params["tunnel_diameter_mm"] == [9.0, 9.0] and params["fixation_deg"] == 30.0 and params["landmark_sigma_mm"] == 1.0


def test_the_force_table_has_the_length_change_and_the_json_the_tunnel_outside_fractions(demo, points):
    res, doc, page = demo
    assert "graft length change [mm]" in page
    for dl in doc["graft_length_change_mm"][:3]:
        assert f"<td class=\"\">{dl:.2f}</td>" in page
    assert doc["tunnel"]["outside_fraction"] == {"tibial": 0.0, "femoral": 0.0}
    _, doc_p, _ = points
    frac = {c["criterion"].split("_")[1]: c["value"] / 100 for c in doc_p["verdict"]["checks"] if c["criterion"].startswith("tunnel")}
    assert doc_p["tunnel"]["outside_fraction"] == pytest.approx(frac) and min(frac.values()) > 0.2


def test_every_picture_has_a_caption(demo):
    _, _, page = demo
    caps = re.findall(r"<figcaption><b>(.*?)</b>: (.*?)</figcaption>", page)
    assert [c[0] for c in caps] == ["forces.png", "regions.png", "isometry.png"] and all(len(c[1]) > 60 for c in caps)
