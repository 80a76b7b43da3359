"""Planning in the compliant knee (``mode = "compliant"``): case fields, the CasADi objective against
the numpy batch and its differences, and small whole plans."""

import math
from dataclasses import replace

import numpy as np
import pytest

from anatomy import AclplanError
from planner.app.case import CaseError, load_case
from planner.planning.model import PlanModel
from planner.planning.problem import ObjectiveSpec, PlanError

from conftest import run_cli

BUNDLED = __import__("pathlib").Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "sancisi2017_compliant.toml"
# the compliant demo with its graft fixed (90 N at 30 deg) rather than chosen by the optimiser: what these tests edit
DEMO = BUNDLED.read_text().replace("pretension_bounds_N = [20.0, 90.0]", "# pretension_bounds_N = [40.0, 120.0]").replace(
    "fixation_bounds_deg = [0.0, 30.0]", "# fixation_bounds_deg = [0.0, 45.0]")
DEMO_PATH = __import__("pathlib").Path(__import__("tempfile").mkdtemp()) / "demo_compliant_fixed.toml"
DEMO_PATH.write_text(DEMO)


def test_the_bundled_compliant_demo_lets_the_optimiser_choose_the_graft_in_the_surgeons_ranges():
    p = load_case(BUNDLED).problem
    assert p.graft.decided and p.graft.pretension_bounds == (20.0, 90.0)
    assert np.degrees(p.graft.fixation_bounds) == pytest.approx((0.0, 30.0)) and p.tunnel_apertures


def write(tmp_path, text):
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


def test_the_compliant_demo_is_the_measured_knee_over_0_90_and_compliant_modes_default_knee(tmp_path):
    """demo_compliant.toml plans on lenhart2015 at 0-90 deg by 5; a case file without a knee plans on lenhart2015 in
    compliant mode and on feikes2003 otherwise; `aclplan plan --mode compliant` without a case plans the compliant
    demo, `aclplan plan` the demo; `simulate` without --knee is feikes2003, lenhart2015 with --model compliant."""
    from planner.app.case import compliant_demo_path, demo_case_path
    from planner.app.cli import DEFAULT_KNEE, plan_case_path

    p = load_case(compliant_demo_path()).problem
    assert p.knee.name == "lenhart2015" and p.mode == "compliant" and p.graft.decided
    np.testing.assert_allclose(np.degrees(p.flexion), np.arange(0.0, 91.0, 5.0), atol=1e-12)
    assert plan_case_path(None, "compliant") == compliant_demo_path()
    assert plan_case_path(None, None) is None and plan_case_path(None, "native") is None
    assert plan_case_path("x.toml", "compliant") == "x.toml"
    assert load_case(plan_case_path(None, None)).problem.knee.name == "feikes2003"
    assert DEFAULT_KNEE == {"rigid": "feikes2003", "compliant": "lenhart2015"}
    text = demo_case_path().read_text().replace('knee = "feikes2003"', "")
    assert "knee =" not in text
    case = write(tmp_path, text)
    assert load_case(case, "compliant").problem.knee.name == "lenhart2015"
    assert load_case(case, "native").problem.knee.name == "feikes2003"
    assert load_case(case).problem.knee.name == "feikes2003"


def test_sancisi_compliant_case_loads_with_the_cited_defaults():
    p = load_case(DEMO_PATH).problem
    assert p.mode == "compliant" and p.knee.name == "sancisi2017"
    assert p.graft.stiffness == pytest.approx(171e3) and p.graft.pretension == 90.0 and not p.graft.decided
    assert p.fixation == pytest.approx(math.radians(30.0)) and p.max_starts == 6


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("stiffness_N_per_mm = 171.0", "stiffness_N_per_mm = 0.0"), "stiffness_N_per_mm"),
    (lambda t: t.replace("stiffness_N_per_mm = 171.0", "stiffness_N_per_mm = -5.0"), "stiffness_N_per_mm"),
    (lambda t: t.replace("pretension_N = 90.0", "pretension_N = -1.0"), "pretension_N"),
    (lambda t: t.replace("# pretension_bounds_N = [40.0, 120.0]", "pretension_bounds_N = [120.0, 40.0]"), "empty"),
    (lambda t: t.replace("# pretension_bounds_N = [40.0, 120.0]", "pretension_bounds_N = [100.0, 120.0]"),
     "outside pretension_bounds_N"),
    (lambda t: t.replace("# fixation_bounds_deg = [0.0, 45.0]", "fixation_bounds_deg = [40.0, 10.0]"), "empty"),
    (lambda t: t.replace("# fixation_bounds_deg = [0.0, 45.0]", "fixation_bounds_deg = [0.0, 20.0]"),
     "outside fixation_bounds_deg"),
    (lambda t: t.replace("# fixation_bounds_deg = [0.0, 45.0]", "fixation_bounds_deg = [0.0]"), "fixation_bounds_deg"),
    (lambda t: t.replace("att_weight = 0.0", "att_weight = -1.0"), "att_weight"),
    (lambda t: t.replace("[graft]", "[graft]\nlength_mm = 9.0"), "unknown field"),
    (lambda t: t.replace("[graft]", "[graft]\ndiameter_mm = 1.0"), "diameter_mm"),
])
def test_bad_graft_fields_name_the_field(tmp_path, edit, match):
    with pytest.raises(CaseError, match=match) as info:
        load_case(write(tmp_path, edit(DEMO)))
    assert "\n" not in str(info.value)


def test_fixation_bounds_past_the_knees_range_and_a_knee_without_fibres():
    prob = load_case(DEMO_PATH).problem
    bad = replace(prob, graft=replace(prob.graft, fixation_bounds=(0.0, math.radians(150.0))))
    with pytest.raises(PlanError, match="fixation_bounds_deg: the knee reaches"):
        PlanModel(bad)
    with pytest.raises(PlanError, match="has no \\[\\[fibre\\]\\] tables"):
        PlanModel(replace(prob, knee=replace(prob.knee, fibres=())))


def test_a_problem_built_without_a_case_file_has_its_graft_checked_too():
    """The planner's own checks (not only the case loader's): a graft of zero or negative stiffness, a negative
    pretension, empty bounds are one-line errors naming the field; bounds of one value (b0 = b1) are a range."""
    prob = load_case(DEMO_PATH).problem
    g = prob.graft
    for graft, match in ((replace(g, stiffness=0.0), "stiffness must be positive"),
                         (replace(g, stiffness=-1.0), "stiffness must be positive"),
                         (replace(g, pretension=-1.0), "pretension must not be negative"),
                         (replace(g, pretension_bounds=(60.0, 50.0)), "pretension_bounds_N: the bounds .* are empty")):
        with pytest.raises(PlanError, match=match) as info:
            PlanModel(replace(prob, graft=graft))
        assert "\n" not in str(info.value)
    one = replace(g, pretension_bounds=(g.pretension, g.pretension), fixation_bounds=(prob.fixation, prob.fixation))
    assert PlanModel(replace(prob, graft=one)).problem.graft.pretension_bounds == (g.pretension, g.pretension)


def test_cli_bad_graft_field_is_one_line_exit_2_and_no_output(tmp_path):
    case = write(tmp_path, DEMO.replace("stiffness_N_per_mm = 171.0", "stiffness_N_per_mm = 0.0"))
    out = tmp_path / "out"
    r = run_cli("plan", str(case), "--out", str(out))
    assert r.returncode == 2 and "stiffness_N_per_mm" in r.stderr and "Traceback" not in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if "error" in ln]) == 1 and not out.exists()


@pytest.fixture(scope="module")
def small():
    prob = load_case(DEMO_PATH).problem
    prob = replace(prob, flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])),
                   objective=ObjectiveSpec(att_weight=0.5), screening_points=5, max_starts=2, robust=False,
                   placement_samples=3)
    return prob, PlanModel(prob)


def test_casadi_objective_equals_the_batch_and_its_gradient_the_differences(small):
    """J of the IPOPT problem (CasADi Function, Newton from the batch's states) equals J of the numpy
    batch at the same insertions, and its exact gradient equals central differences of the batch's J
    (insertions in mm; the ATT term is on)."""
    from planner.planning.nlp import PlanNLP

    prob, model = small
    nlp = PlanNLP(model)
    x = np.array([-9.5, 1.0, 1.0, 3.5])  # (u_t, v_t, u_f, v_f) mm, inside both regions
    guess = nlp._guesses(x, {})
    assert guess is not None
    f_fn, g_fn = nlp.solver.get_function("nlp_f"), nlp.solver.get_function("nlp_grad_f")

    def batch_j(xx):
        t = prob.tibial_region.plane.to_bone(xx[:2] * 1e-3)
        f = prob.femoral_region.plane.to_bone(xx[2:] * 1e-3)
        return float(model.deviation(t[None], f[None])[0])

    j = float(f_fn(x, guess)[0])
    assert j == pytest.approx(batch_j(x), rel=1e-7)
    grad = np.array(g_fn(x, guess)[1]).ravel()
    h = 1e-3
    fd = [(batch_j(x + h * e) - batch_j(x - h * e)) / (2 * h) for e in np.eye(4)]
    assert np.allclose(grad, fd, rtol=2e-3, atol=1e-7 * max(1.0, np.abs(fd).max()))


@pytest.mark.slow
def test_small_compliant_plan(small):
    """A whole plan: in the regions, no worse than the best screened pair, the exact path's force and
    ATT at the plan, the reference the intact compliant knee's."""
    from planner.app.plan_doc import to_dict
    from planner.planning.multistart import solve_plan

    prob, model = small
    res = solve_plan(prob, model)
    assert res.success, res.message
    assert prob.tibial_region.contains(res.tibial_uv, tol=1e-9) and prob.femoral_region.contains(res.femoral_uv, tol=1e-9)
    assert res.deviation <= res.solver.best_screened + 1e-12
    assert res.graft.att is not None and np.all(res.graft.att > 0)
    assert np.allclose(res.reference_force, model.intact_force) and np.allclose(res.intact_att, model.intact_att)
    doc = to_dict(res)
    assert doc["compliant"]["pretension_N"] == 90.0 and len(doc["compliant"]["graft_att_mm"]) == 4
    diff = [1e3 * (a - b) for a, b in zip(res.graft.att, res.intact_att)]  # laxity restored: graft minus intact
    assert doc["compliant"]["att_difference_max_mm"] == pytest.approx(max(abs(x) for x in diff), abs=1e-9)
    assert doc["compliant"]["att_difference_rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square(diff))), abs=1e-9)


@pytest.mark.slow
def test_pretension_and_fixation_as_decision_variables(small):
    from planner.planning.multistart import solve_plan

    prob, _ = small
    prob = replace(prob, graft=replace(prob.graft, pretension_bounds=(40.0, 120.0),
                                       fixation_bounds=(0.0, math.radians(45.0))), max_starts=1, recommendation="optimum")
    res = solve_plan(prob)
    m = res.graft_mechanics
    assert m["decided"] and 40.0 <= m["pretension"] <= 120.0 and 0.0 <= m["fixation"] <= math.radians(45.0) + 1e-12
    # the exact path at the decided values reproduces the plan's J
    assert res.graft.deviation == pytest.approx(res.deviation, rel=1e-6)
    # and they are the optimum's: 5 % more or less pretension, or 1 deg off the fixation angle, is no better
    t, f = prob.tibial_region.plane.to_bone(res.tibial_uv), prob.femoral_region.plane.to_bone(res.femoral_uv)
    model = PlanModel(prob)

    def j(pretension, fixation):
        return float(model.checked(t[None], f[None], pretension, fixation)[0][0])

    assert j(m["pretension"], m["fixation"]) == pytest.approx(res.deviation, rel=1e-9)
    assert 42.0 < m["pretension"] < 114.0 and math.radians(1.0) < m["fixation"] < math.radians(44.0)  # interior here
    for dp, dfix in ((0.95, 0.0), (1.05, 0.0), (1.0, -1.0), (1.0, 1.0)):
        assert j(m["pretension"] * dp, m["fixation"] + math.radians(dfix)) >= res.deviation * (1 - 1e-7)
    fixed = solve_plan(replace(prob, graft=replace(prob.graft, pretension_bounds=None, fixation_bounds=None)))
    assert res.deviation <= fixed.deviation * (1 + 1e-6)  # more freedom never does worse


def test_a_knee_that_cannot_hold_a_graft_is_a_named_failure():
    prob = load_case(DEMO_PATH).problem
    feikes = load_case(None, "compliant").problem  # the feikes2003 demo in compliant mode
    feikes = replace(feikes, screening_points=4, flexion=prob.flexion[::6])
    from planner.planning.multistart import solve_plan

    with pytest.raises(AclplanError, match="every graft fails in knee 'feikes2003''s compliant model"):
        solve_plan(feikes)


LENHART = BUNDLED.parent / "lenhart2015_compliant.toml"


def test_the_bundled_lenhart2015_0_50_case_is_the_compliant_demo_over_0_50():
    p = load_case(LENHART).problem
    assert p.knee.name == "lenhart2015" and len(p.flexion) == 11 and np.degrees(max(p.flexion)) == pytest.approx(50.0)

    def body(path):
        lines = [x for x in path.read_text().splitlines() if not x.startswith(("#", "name =", "flexion_deg ="))]
        return "\n".join(x.split("  #")[0].rstrip() for x in lines)

    assert body(LENHART) == body(BUNDLED.parent / "demo_compliant.toml")
    assert p.knee.name == "lenhart2015" and p.mode == "compliant"
    assert np.degrees(max(p.flexion)) == pytest.approx(50.0) and len(p.flexion) == 11
    assert p.graft.decided and p.tunnel_apertures


@pytest.mark.slow
def test_a_small_compliant_plan_on_the_measured_knee_equals_the_exact_path():
    """lenhart2015 (55 strands, 16 over tibial ellipsoids) over three angles of the compliant demo, 60 deg among them
    (where every strand of the intact knee is slack at rest): a plan in the regions, no worse than its best screened
    pair, whose graft force and ATT the batch reproduces."""
    from planner.planning.multistart import solve_plan

    prob = load_case(BUNDLED.parent / "demo_compliant.toml").problem
    prob = replace(prob, flexion=tuple(np.radians([0.0, 60.0, 90.0])), screening_points=4, max_starts=1, robust=False,
                   placement_samples=3, recommendation="optimum")
    res = solve_plan(prob)
    assert res.success, res.message
    assert prob.tibial_region.contains(res.tibial_uv, tol=1e-9) and prob.femoral_region.contains(res.femoral_uv, tol=1e-9)
    assert res.deviation <= res.solver.best_screened + 1e-12
    assert res.graft.deviation == pytest.approx(res.deviation, rel=1e-5, abs=1e-12)
    model = PlanModel(prob)
    t = prob.tibial_region.plane.to_bone(res.tibial_uv)
    f = prob.femoral_region.plane.to_bone(res.femoral_uv)
    m = res.graft_mechanics
    assert m["decided"] and 20.0 <= m["pretension"] <= 90.0 and 0.0 <= m["fixation"] <= math.radians(30.0) + 1e-12
    batch = model.compliant.evaluate(t[None], f[None], pretension=m["pretension"], fixation=m["fixation"])
    np.testing.assert_allclose(res.graft.force, batch.graft_force[0], rtol=0, atol=1e-4)
    np.testing.assert_allclose(res.graft.att, batch.att[0], rtol=0, atol=1e-8)


def test_the_graft_bounds_print_in_degrees_without_float_noise():
    """30 deg stored in radians and back is 29.999999999999996 in float: the JSON gives the surgeon's 30."""
    from types import SimpleNamespace

    from planner.app.plan_doc import _compliant

    m = {"stiffness": 171e3, "pretension": 50.0, "fixation": math.radians(10.0), "decided": True,
         "pretension_bounds": (20.0, 90.0), "fixation_bounds": (0.0, math.radians(30.0))}
    assert math.degrees(math.radians(30.0)) != 30.0
    res = SimpleNamespace(graft_mechanics=m, graft=SimpleNamespace(att=None, slack_length=None, rest_force=None), intact_att=np.zeros(2),
                          screening_failures={})
    doc = _compliant(res)
    assert doc["fixation_bounds_deg"] == [0.0, 30.0] and doc["pretension_bounds_N"] == [20.0, 90.0]


def test_the_same_graft_fixed_at_another_angle_with_its_unloaded_force_there():
    """After the fixation only the slack length acts: the exact path's graft fixed at another grid angle with its
    unloaded force there as the pretension has the same slack length (1e-6 mm) and the same forces and ATT at every
    angle (1e-4 N, 1e-6 mm) -- the equivalent fixations the plan lists; an angle where it is slack at rest is none."""
    from planner.graft.compliant_graft import compliant_graft
    from planner.graft.exact import native_insertions

    prob = load_case(DEMO_PATH).problem
    knee, grid = prob.knee, np.radians([0.0, 20.0, 45.0])
    t, f = native_insertions(knee)
    base = compliant_graft(knee, t, f, grid, prob.graft.stiffness, 60.0, math.radians(30.0))
    assert base.ok.all() and np.all(base.rest_force > 1.0)
    for j in (0, 2):
        other = compliant_graft(knee, t, f, grid, prob.graft.stiffness, float(base.rest_force[j]), grid[j])
        assert other.slack_length == pytest.approx(base.slack_length, abs=1e-9)
        np.testing.assert_allclose(other.graft_force, base.graft_force, rtol=0, atol=1e-4)
        np.testing.assert_allclose(other.att, base.att, rtol=0, atol=1e-9)
        np.testing.assert_allclose(other.rest_force, base.rest_force, rtol=0, atol=1e-4)


def test_the_plans_equivalent_fixations_keep_the_bounds_and_leave_out_slack_angles():
    """The document lists the grid angles within the fixation bounds where the graft is taut at rest, each with its
    unloaded force as the pretension and whether that lies within the pretension bounds; the text names them."""
    from types import SimpleNamespace

    from planner.app.plan_doc import _equivalent_fixations
    from planner.app.plan_text import compliant_lines

    result = SimpleNamespace(flexion=np.radians([0.0, 10.0, 20.0, 40.0]),
                             graft=SimpleNamespace(rest_force=np.array([120.0, 80.0, 0.0, 50.0])),
                             graft_mechanics={"fixation_bounds": (0.0, math.radians(30.0)), "pretension_bounds": (20.0, 100.0)})
    eq = _equivalent_fixations(result)
    assert [(e["fixation_deg"], e["pretension_N"], e["within_pretension_bounds"]) for e in eq] == [
        (0.0, 120.0, False), (10.0, 80.0, True)]  # 20 deg: slack at rest; 40 deg: past the bounds
    result.graft_mechanics = {"fixation_bounds": None, "pretension_bounds": None}
    assert [e["fixation_deg"] for e in _equivalent_fixations(result)] == [0.0, 10.0, 40.0]
    result.graft.rest_force = None
    assert _equivalent_fixations(result) is None
    doc = {"compliant": {"graft_stiffness_N_per_mm": 171.0, "pretension_N": 80.0, "fixation_deg": 10.0,
                         "decided_by_optimiser": True, "graft_slack_length_mm": 27.5, "graft_att_mm": None,
                         "equivalent_fixations": eq}}
    line = compliant_lines(doc)[1]
    assert "slack length 27.50 mm" in line and "120.0 N at 0 deg (outside the pretension bounds)" in line
    assert "80.0 N at 10 deg" in line and "20 deg" not in line
    from planner.app.report_page import _compliant as report_compliant

    doc["compliant"]["intact_att_mm"] = [1.0, 2.0]
    assert "The same graft (slack length 27.50 mm) fixed at another angle: 120.0 N at 0 deg" in report_compliant(doc)


def test_compliant_screening_does_not_evaluate_pairs_that_break_the_roof():
    """sancisi2017's compliant case, 36 x 36 screened pairs: the pairs the roof limit (geometry alone) rules out are
    not evaluated (force NaN, listed in the report's grid), the others get the deviations of the unfiltered
    screening (1e-9 relative: the batch solves them in other chunks), and where every pair breaks the roof the
    failure is named as without the filter."""
    from planner.planning.explore import explore_payload
    from planner.planning.multistart import screen

    prob = replace(load_case(DEMO_PATH).problem, screening_points=36)
    model = PlanModel(prob)
    full, cut = screen(model, prefilter=False), screen(model)
    roof = full["broken"]["roof"]
    assert 0 < roof.sum() < len(roof) and not np.any(full["not_evaluated"])
    np.testing.assert_array_equal(cut["not_evaluated"], roof)
    assert np.all(np.isnan(cut["force"][roof])) and np.all(np.isinf(cut["deviation"][roof]))
    keep = ~roof
    np.testing.assert_array_equal(np.isfinite(cut["deviation"]), np.isfinite(full["deviation"]))
    fin = np.isfinite(full["deviation"])
    np.testing.assert_allclose(cut["deviation"][fin], full["deviation"][fin], rtol=1e-9, atol=0)
    np.testing.assert_allclose(cut["force"][keep], full["force"][keep], rtol=0, atol=1e-6, equal_nan=True)
    assert sum(cut["failures"].values()) <= keep.sum()
    grid = explore_payload(model, cut)["grid"]
    assert grid["not_evaluated"] == np.flatnonzero(roof).tolist()
    assert all(grid["force_N"][k] is None for k in grid["not_evaluated"])


def test_a_compliant_case_whose_every_pair_breaks_the_roof_is_named_as_before(tmp_path):
    from planner.planning.multistart import solve_plan

    text = DEMO_PATH.read_text().replace("centre_mm = [0.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [20.0, 14.0]",
                                         "centre_mm = [20.0, 0.0]\naxis = [1.0, 0.0]\nsemi_axes_mm = [6.0, 6.0]")
    assert text != DEMO_PATH.read_text()
    prob = replace(load_case(write(tmp_path, text)).problem, screening_points=8, robust=False)
    with pytest.raises(PlanError, match="no screened insertion pair keeps the 9 mm graft clear of the roof at 0 deg"):
        solve_plan(prob)
