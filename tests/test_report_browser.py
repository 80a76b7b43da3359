"""report.html in a real browser (headless Chromium through Selenium): it loads from a file:// URL
with no console errors and no network requests, and clicks on the maps give the graft forces the
Python batch computes, to 0.01 N."""

import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _browser():
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[test]')")
    chrome = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    driver = shutil.which("chromedriver")
    if not chrome or not driver:
        pytest.skip("no headless Chromium here (apt-get install chromium chromium-driver; .ci/run does)")
    opts = Options()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1100"):
        opts.add_argument(a)
    opts.binary_location = chrome
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=opts)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from planner.app import plan_doc
    from planner.app.case import load_case
    from planner.app.plan_figures import plan_files
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    case = load_case()
    model = PlanModel(case.problem)
    result = solve_plan(case.problem, model)
    doc = plan_doc.to_dict(result)
    doc["provenance"] = plan_doc.provenance(case)
    out = tmp_path_factory.mktemp("report")
    (out / "report.html").write_text(plan_files(result, doc)["report.html"])
    return out / "report.html", model


def test_report_answers_clicks_with_the_batch_forces(report):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    path, model = report
    prob = model.problem
    d = _browser()
    try:
        d.get(path.as_uri())
        assert d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1"
        opened = d.execute_script("var t = performance.getEntriesByType('navigation')[0]; return t.loadEventEnd - t.startTime;")
        print(f"the page opened in {opened:.0f} ms")
        assert d.execute_script("return performance.getEntriesByType('resource').length") == 0  # no network
        for (which, dx, dy) in (("tibial", 30, -20), ("femoral", -40, 10), ("tibial", -60, 35)):
            ActionChains(d).move_to_element_with_offset(d.find_element(By.ID, f"map-{which}"), dx, dy).click().perform()
            uv = {w: [float(d.find_element(By.ID, f"explore-uv-{w}").get_attribute(a)) for a in ("data-u", "data-v")]
                  for w in ("tibial", "femoral")}
            shown = [float(c.get_attribute("data-value")) for c in d.find_elements(By.CSS_SELECTOR, "#explore-table td.force")]
            t = prob.tibial_region.plane.to_bone(np.array(uv["tibial"]))
            f = prob.femoral_region.plane.to_bone(np.array(uv["femoral"]))
            want = model.batch.evaluate(t[None], f[None])[0][0]
            assert np.allclose(shown, want, atol=0.01), (which, uv)
            print(f"click on the {which} map answered in {d.find_element(By.ID, 'explore-ms').text} ms")
        errors = [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        shot = path.with_name("report.png")
        d.save_screenshot(str(shot))
        print(f"screenshot: {shot}")
    finally:
        d.quit()


def test_other_modes_answer_with_the_nearest_screened_pair(tmp_path):
    """Reconstructed mode: a click shows the force curve of the nearest screened pair (embedded grid),
    equal to the batch's forces for that pair."""
    from dataclasses import replace

    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from planner.app import plan_doc
    from planner.app.case import load_case
    from planner.app.plan_figures import plan_files
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    case = load_case(mode="reconstructed")
    prob = replace(case.problem, screening_points=16, max_starts=2, robust=False)
    model = PlanModel(prob)
    result = solve_plan(prob, model)
    doc = plan_doc.to_dict(result)
    page = tmp_path / "report.html"
    page.write_text(plan_files(result, doc)["report.html"])
    d = _browser()
    try:
        d.get(page.as_uri())
        ActionChains(d).move_to_element_with_offset(d.find_element(By.ID, "map-tibial"), 25, 15).click().perform()
        uv = {w: np.array([float(d.find_element(By.ID, f"explore-uv-{w}").get_attribute(a)) for a in ("data-u", "data-v")])
              for w in ("tibial", "femoral")}
        cells = d.find_elements(By.CSS_SELECTOR, "#explore-table td.force")
        g = result.explore["grid"]
        i = int(np.argmin(np.linalg.norm(np.array(g["tibial_uv"]) - uv["tibial"], axis=1)))
        j = int(np.argmin(np.linalg.norm(np.array(g["femoral_uv"]) - uv["femoral"], axis=1)))
        t = prob.tibial_region.plane.to_bone(np.array(g["tibial_uv"][i]))
        f = prob.femoral_region.plane.to_bone(np.array(g["femoral_uv"][j]))
        want = model.forces(t[None], f[None])[0][0]
        if np.all(np.isfinite(want)):
            assert np.allclose([float(c.get_attribute("data-value")) for c in cells], want, atol=0.01)
        else:
            assert all(c.text == "infeasible" for c in cells)
        assert not [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        d.quit()


def _page_for(tmp_path, case, name="report.html"):
    from planner.app import plan_doc
    from planner.app.plan_figures import plan_files
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    model = PlanModel(case.problem)
    result = solve_plan(case.problem, model)
    doc = plan_doc.to_dict(result)
    page = tmp_path / name
    page.write_text(plan_files(result, doc)["report.html"])
    return page, result, doc, model


@pytest.mark.parametrize("which", ["demo", "reconstructed", "points"])
def test_at_load_the_page_shows_the_plan_as_the_summary_does(tmp_path, which):
    """The plan's own tunnels are never labelled outside their regions by the page's map (the planner's
    exact test and tolerance), the figures shown at load are the summary's, and the maps speak anatomy."""
    from dataclasses import replace

    from selenium.webdriver.common.by import By

    from planner.app.case import load_case, points_case_path

    case = load_case(points_case_path()) if which == "points" else load_case(mode="reconstructed" if which == "reconstructed" else None)
    case = replace(case, problem=replace(case.problem, robust=False, screening_points=24, max_starts=4))
    page, result, doc, _ = _page_for(tmp_path, case)
    d = _browser()
    try:
        d.get(page.as_uri())
        for w in ("tibial", "femoral"):
            fit = d.find_element(By.ID, f"explore-fit-{w}")
            want = doc["tunnel"]["outside_fraction"][w]
            assert fit.get_attribute("data-inside") == ("1" if want == 0 else "0"), (w, fit.text)
            assert float(fit.get_attribute("data-fraction")) == pytest.approx(want, abs=1e-12)
        shown = float(d.find_element(By.ID, "explore-rms").get_attribute("data-rms"))
        assert shown == pytest.approx(doc["objective"]["rms_force_error_N"], abs=1e-9)
        assert "the plan itself" in d.find_element(By.ID, "explore-note").text
        tib = d.find_element(By.ID, "map-tibial").text
        fem = d.find_element(By.ID, "map-femoral").text
        for word in ("anterior", "posterior", "medial", "lateral", "10 mm"):
            assert word in tib
        for word in ("deep", "shallow", "Blumensaat", "10 mm"):
            assert word in fem
        assert not [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        d.quit()


def test_clicks_evaluate_the_tunnel_and_other_modes_say_which_pair_answers(tmp_path):
    """A click near the region's edge: the page's breach share equals the planner's count (400 points of
    the disc) at the clicked centre; in reconstructed mode the note names the answering screened pair."""
    from dataclasses import replace

    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from planner.app.case import load_case
    from planner.planning.apertures import fits
    from planner.planning.summary import tunnel_outside

    case = load_case(mode="reconstructed")
    case = replace(case, problem=replace(case.problem, robust=False, screening_points=16, max_starts=2))
    page, result, doc, model = _page_for(tmp_path, case)
    prob = model.problem
    d = _browser()
    try:
        d.get(page.as_uri())
        for dx, dy in ((-120, 0), (60, 40), (0, -110)):
            ActionChains(d).move_to_element_with_offset(d.find_element(By.ID, "map-tibial"), dx, dy).click().perform()
            e = d.find_element(By.ID, "explore-uv-tibial")
            uv = np.array([float(e.get_attribute("data-u")), float(e.get_attribute("data-v"))])
            fit = d.find_element(By.ID, "explore-fit-tibial")
            inside = bool(fits(prob.tibial_region, uv, prob.tunnel_radius("tibial"), 1e-9)[0])
            assert fit.get_attribute("data-inside") == ("1" if inside else "0")
            frac = 0.0 if inside else tunnel_outside(prob, "tibial", prob.tibial_region, uv)
            assert float(fit.get_attribute("data-fraction")) == pytest.approx(frac, abs=1e-12), fit.text
            if not inside:
                assert "breaches" in fit.text and "% of it outside" in fit.text
            note = d.find_element(By.ID, "explore-note").text
            assert "not this pair: the nearest screened pair answers" in note and "mm from the click" in note
    finally:
        d.quit()


def test_a_click_whose_nearest_screened_pair_was_not_evaluated_says_so(tmp_path):
    """The compliant screening skips the pairs the roof limit rules out (their forces null, their indices in the grid's
    not_evaluated): a click whose nearest screened pair is one of them says that pair was not evaluated and shows no
    force; a click nearest an evaluated pair says which pair answers.  The page is a small reconstructed plan's with
    that pair marked so in its payload (what the page reads of a compliant one)."""
    from dataclasses import replace

    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from planner.app import plan_doc
    from planner.app.case import load_case
    from planner.app.plan_figures import plan_files
    from planner.planning.multistart import solve_plan

    case = load_case(mode="reconstructed")
    prob = replace(case.problem, screening_points=16, max_starts=2, robust=False)
    result = solve_plan(prob)
    g = result.explore["grid"]
    page = tmp_path / "report.html"

    def click(offset):
        d.get(page.as_uri())
        ActionChains(d).move_to_element_with_offset(d.find_element(By.ID, "map-tibial"), *offset).click().perform()
        uv = {w: np.array([float(d.find_element(By.ID, f"explore-uv-{w}").get_attribute(a)) for a in ("data-u", "data-v")])
              for w in ("tibial", "femoral")}
        i = int(np.argmin(np.linalg.norm(np.array(g["tibial_uv"]) - uv["tibial"], axis=1)))
        j = int(np.argmin(np.linalg.norm(np.array(g["femoral_uv"]) - uv["femoral"], axis=1)))
        cells = [c.text for c in d.find_elements(By.CSS_SELECTOR, "#explore-table td.force")]
        return i * g["n_femoral"] + j, d.find_element(By.ID, "explore-note").text, cells

    d = _browser()
    try:
        page.write_text(plan_files(result, plan_doc.to_dict(result))["report.html"])
        k, note, _ = click((25, 15))
        assert "not this pair: the nearest screened pair answers" in note and "not evaluated" not in note
        g["not_evaluated"] = [k]
        g["force_N"][k] = [None] * len(g["force_N"][k])  # as the compliant screening leaves a skipped pair
        page.write_text(plan_files(result, plan_doc.to_dict(result))["report.html"])
        k2, note, cells = click((25, 15))
        assert k2 == k and "the nearest screened pair breaks the roof limit and was not evaluated" in note
        assert "mm from the click on the tibia" in note and all(c in ("infeasible", "—", "") for c in cells), cells
        k3, note, _ = click((-60, 35))
        assert k3 != k and "not this pair" in note
        assert not [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        d.quit()
