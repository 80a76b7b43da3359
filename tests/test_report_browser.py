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
