"""Compliant mode's local search by the linearised graft (planner.planning.linearised): its curves, Jacobians and held
conditions against the numpy batch (a second, hand-derived Newton) and its differences; its optimum against the batch
around it and against IPOPT through the graft's rootfinder; its failures named."""

import math
from dataclasses import replace

import numpy as np
import pytest

from planner.app.case import load_case
from planner.graft.compliant_functions import state_sizes
from planner.model.drawer import GRAFT_HOLD_DISTANCE
from planner.planning import linearised as lin
from planner.planning.apertures import fits
from planner.planning.model import PlanModel
from planner.planning.nlp import MM, PlanNLP

BUNDLED = __import__("pathlib").Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "sancisi2017_compliant.toml"
W = np.array([-9.5, 1.0, 1.0, 3.5, 0.7, 2.2])  # (u_t, v_t, u_f, v_f) mm, pretension 70 N, fixation 22 deg


@pytest.fixture(scope="module", params=["function", "batch"])
def small(request):
    """The demo's small problem and its linearised search, its curves from the graft Function (exact Jacobians, what
    "auto" takes on this knee) and from the numpy batch (central differences, what it takes on lenhart2015's)."""
    prob = load_case(BUNDLED).problem  # the graft's pretension and fixation decided by the optimiser
    prob = replace(prob, flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])), screening_points=5, max_starts=2,
                   robust=False, placement_samples=3, recommendation="optimum")
    model = PlanModel(prob)
    from planner.planning import multistart as ms

    best = ms.starts(model, ms.screen(model), np.random.default_rng(0))[0]  # the best screened pair: its tunnels fit
    saved, lin.CURVES = lin.CURVES, request.param
    try:
        nlp = lin.LinearisedNLP(model)
    finally:
        lin.CURVES = saved
    assert nlp.curves == request.param
    return prob, model, nlp, np.concatenate([best[1], best[2]]) / MM


def batch(prob, model, w):
    """The numpy batch at w (insertions in mm, pretension in 100 N, fixation in 10 deg): its result."""
    t = prob.tibial_region.plane.to_bone(w[:2] * MM)
    f = prob.femoral_region.plane.to_bone(w[2:4] * MM)
    return model.compliant.evaluate(t[None], f[None], 100.0 * w[4], math.radians(10.0 * w[5]))


def batch_j(prob, model, w) -> float:
    """J of the batch at w."""
    r = batch(prob, model, w)
    return float(model.objective(r.graft_force, np.zeros_like(r.graft_force), r.fixation_length, r.att)[0])


def linearised_at(nlp, w):
    g = nlp._guesses(w[:4], nlp._decided(w[4:]))
    assert g is not None
    at = nlp._at(w, g.reshape(1, -1), True)
    assert at is not None
    return at


def test_the_curves_and_their_jacobians_are_the_batchs_and_its_differences(small):
    """Force and ATT at w equal the batch's; each column of their Jacobian (insertions, pretension, fixation) equals
    central differences of the batch with 100x its steps (in w's units: mm, 100 N, 10 deg)."""
    prob, model, nlp, x0 = small
    at = linearised_at(nlp, W)
    res = batch(prob, model, W)
    assert res.ok[0]
    np.testing.assert_allclose(at[0][:, 0], res.graft_force[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(at[1][:, 0], res.att[0], rtol=0, atol=1e-10)
    for i, h in enumerate((1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3)):
        e = np.zeros(6)
        e[i] = h
        up, down = batch(prob, model, W + e), batch(prob, model, W - e)
        fd_force = (up.graft_force[0] - down.graft_force[0]) / (2 * h)
        fd_att = (up.att[0] - down.att[0]) / (2 * h)
        assert np.allclose(at[3][:, i], fd_force, rtol=1e-4, atol=1e-4 * np.abs(fd_force).max()), i
        assert np.allclose(at[4][:, i], fd_att, rtol=1e-4, atol=1e-4 * np.abs(fd_att).max()), i


def test_the_batchs_curves_and_differences_equal_the_graft_functions_exact_ones(small, monkeypatch):
    """The linearisation from the numpy batch (central differences) against the one from the graft Function (CasADi's
    rootfinder, exact Jacobians by the implicit function theorem: a second implementation): force, ATT and the held
    conditions, and their Jacobians in all six directions, to 1e-6 relative."""
    prob, model, nlp, x0 = small
    monkeypatch.setattr(lin, "CURVES", "batch")
    at = linearised_at(lin.LinearisedNLP(model), W)
    monkeypatch.setattr(lin, "CURVES", "function")
    exact = linearised_at(lin.LinearisedNLP(model), W)
    for k, name in enumerate(("force", "ATT", "states", "JF", "JA", "held", "J held", "dstates/dw")):
        a, b = np.asarray(at[k]), np.asarray(exact[k])
        scale = np.abs(b).max()
        assert scale > 0 and np.allclose(a, b, rtol=0, atol=1e-8 * scale), (name, np.abs(a - b).max(), scale)


def test_the_held_conditions_are_the_states_contact_forces_and_distances_from_the_passive_motion(small):
    """Every contact force less the margin (in 100 N) and every unloaded tibia's distance from the rigid passive motion
    less the hold distance (in mm), read by hand from the batch's states; their Jacobian the differences of those."""
    prob, model, nlp, x0 = small
    nc = len(prob.knee.contacts)
    head, per = state_sizes(nc)

    def by_hand(w):
        s = batch(prob, model, w).states[0]
        lam = [s[5:5 + nc]] + [s[head + per * j + 5:head + per * j + 5 + nc] for j in range(len(prob.flexion))] + \
              [s[head + per * j + 10 + nc:head + per * (j + 1)] for j in range(len(prob.flexion))]
        fix_pose = model.intact.pose(math.radians(10.0 * w[5]))
        dist = [np.linalg.norm(s[2:5] - fix_pose.p)] + [np.linalg.norm(s[head + per * j + 2:head + per * j + 5] - pose.p)
                                                      for j, pose in enumerate(model.poses)]
        return np.sort((lin.LAMBDA_MARGIN - np.concatenate(lam)) / 100.0), \
            1e3 * (np.array(dist) - (GRAFT_HOLD_DISTANCE - lin.DISTANCE_MARGIN))

    at = linearised_at(nlp, W)
    n_lam = len(nlp.lam_idx)
    assert n_lam == nc * (1 + 2 * len(prob.flexion))
    lam, dist = by_hand(W)
    np.testing.assert_allclose(np.sort(at[5][:n_lam, 0]), lam, rtol=0, atol=1e-8)
    np.testing.assert_allclose(at[5][n_lam:, 0], dist, rtol=0, atol=1e-7)  # mm
    h = 1e-3
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        fd = (by_hand(W + e)[1] - by_hand(W - e)[1]) / (2 * h)
        assert np.allclose(at[6][n_lam:, i], fd, rtol=1e-4, atol=1e-6), i


def test_the_optimum_is_ipopts_through_the_rootfinder_and_no_nearby_pair_beats_it(small):
    """From one start: the same J as IPOPT on the problem itself (PlanNLP, a second method), and no pair of a small
    random cloud around it (insertions and graft, inside the regions; the batch's J) is lower."""
    prob, model, nlp, x0 = small
    x, status, ok, steps = nlp.solve(x0)
    assert ok and status == lin.CONVERGED and 0 < steps < lin.MAX_STEPS
    graft = nlp.last_graft
    w = np.concatenate([x, [graft["pretension"] / 100.0, math.degrees(graft["fixation"]) / 10.0]])
    j = batch_j(prob, model, w)
    ref = PlanNLP(model)
    x_ref, _, ok_ref, _ = ref.solve(x0)
    assert ok_ref
    g_ref = ref.last_graft
    w_ref = np.concatenate([x_ref, [g_ref["pretension"] / 100.0, math.degrees(g_ref["fixation"]) / 10.0]])
    j_ref = batch_j(prob, model, w_ref)
    assert j == pytest.approx(j_ref, rel=1e-6)
    rng = np.random.default_rng(3)
    lo = np.array([prob.graft.pretension_bounds[0] / 100.0, math.degrees(prob.graft.fixation_bounds[0]) / 10.0])
    hi = np.array([prob.graft.pretension_bounds[1] / 100.0, math.degrees(prob.graft.fixation_bounds[1]) / 10.0])
    kept = 0
    for _ in range(200):
        cand = w + np.concatenate([rng.normal(0.0, 0.05, 4), rng.normal(0.0, 0.005, 2)])
        cand[4:] = np.clip(cand[4:], lo, hi)
        uv_t, uv_f = cand[:2] * MM, cand[2:4] * MM
        if not (fits(prob.tibial_region, uv_t, prob.aperture("tibial"))[0] and
                fits(prob.femoral_region, uv_f, prob.aperture("femoral"))[0]):
            continue  # a tunnel leaves its region
        if any(m[0] for m in model.limits.violations(prob.tibial_region.plane.to_bone(uv_t)[None],
                                                     prob.femoral_region.plane.to_bone(uv_f)[None], np.zeros((1, 4))).values()):
            continue
        j_c = batch_j(prob, model, cand)
        if not np.isfinite(j_c):
            continue  # the knee fails there
        kept += 1
        assert j_c >= j * (1 - 1e-7) - 1e-15
    assert kept >= 10


def test_a_start_the_knee_cannot_hold_and_a_collapsing_trust_region_are_named_failures(small, monkeypatch):
    prob, model, nlp, x0 = small
    monkeypatch.setattr(nlp, "_guesses", lambda *a: None)
    x, status, ok, steps = nlp.solve(W[:4])
    assert not ok and status == "start pair fails in the compliant knee" and steps == 0
    np.testing.assert_array_equal(x, W[:4])  # the start's four insertion coordinates, nothing else
    monkeypatch.undo()
    real = nlp._at
    calls = []

    def only_the_start(w, states, jacobian):  # every trial point fails: the region shrinks to nothing
        calls.append(jacobian)
        return real(w, states, jacobian) if len(calls) == 1 else None

    monkeypatch.setattr(nlp, "_at", only_the_start)
    x, status, ok, steps = nlp.solve(x0)
    assert not ok and steps == 0 and status.startswith("the trust region collapsed")
    np.testing.assert_array_equal(x, x0)  # the start, never a failed trial point
    assert len(calls) > 5


def test_too_many_steps_is_a_named_failure(small, monkeypatch):
    prob, model, nlp, x0 = small
    monkeypatch.setattr(lin, "MAX_STEPS", 1)
    x, status, ok, steps = nlp.solve(x0)
    assert not ok and status == "did not converge in 1 steps (trust-region Gauss-Newton)" and steps <= 1


def test_the_linearised_search_is_compliant_modes_only():
    from planner.app.case import demo_case_path

    model = PlanModel(load_case(demo_case_path()).problem)
    with pytest.raises(ValueError, match="compliant mode"):
        lin.LinearisedNLP(model)


def test_a_state_past_the_hold_distance_is_no_answer(small, monkeypatch):
    """An unloaded tibia farther than the graft's hold distance from the passive motion (the batch's 'not held at
    rest') makes the point fail, whatever the Newton says: shifted by hand 0.1 mm past it, and 0.1 mm short of it."""
    prob, model, nlp, x0 = small
    at = linearised_at(nlp, W)
    states = at[2][0]
    j = 2  # the unloaded state at the third grid angle
    idx, passive = nlp.rest_idx[1 + j], nlp.passive[1 + j]
    for dist, loose in ((GRAFT_HOLD_DISTANCE + 1e-4, True), (GRAFT_HOLD_DISTANCE - 1e-4, False)):
        s = states.copy()
        s[idx] = passive + dist * np.array([0.0, 0.6, 0.8])
        assert nlp._loose(s) is loose
        owner, name = (lin.batch_curves, "curves") if nlp.curves == "batch" else (nlp, "values")
        real = getattr(owner, name)

        def shifted(*args, s=s, **kw):
            out = real(*args, **kw)
            return (out[0], out[1], out[2], s) + tuple(out[4:])
        monkeypatch.setattr(owner, name, shifted)
        assert (nlp._at(W, at[2], False) is None) is loose
        monkeypatch.setattr(owner, name, real)


def test_each_trial_newton_starts_from_the_states_moved_along_their_linearisation(small, monkeypatch):
    """Every trial point's Newton starts from the last accepted iterate's states moved along their linearisation
    (states + dstates/dw times the step); and that guess is off the trial's converged states by the step's square:
    along a fixed direction from W, under 5 % of what the step moves them at 0.01-0.04 (mm, 100 N, 10 deg), and a
    quarter as far off at half the step (within 0.15-0.35)."""
    prob, model, nlp, x0 = small
    real, seen = nlp._at, []

    def recording(w, states, jacobian):
        out = real(w, states, jacobian)
        seen.append((np.array(w), np.array(states), jacobian, out))
        return out

    monkeypatch.setattr(nlp, "_at", recording)
    nlp.solve(x0)
    checked = 0
    for k in range(1, len(seen)):
        w, guess, jac, out = seen[k]
        prev = next((s for s in reversed(seen[:k]) if s[2] and s[3] is not None), None)
        if jac or prev is None:
            continue
        np.testing.assert_allclose(guess, prev[3][2] + prev[3][7] @ (w - prev[0]), rtol=1e-12, atol=1e-12)
        checked += 1
    assert checked >= 2
    monkeypatch.setattr(nlp, "_at", real)
    at = linearised_at(nlp, W)
    e = np.random.default_rng(3).normal(size=W.size)
    e /= np.linalg.norm(e)
    off = {}
    for step in (0.04, 0.02, 0.01):
        guess = at[2] + at[7] @ (step * e)
        trial = real(W + step * e, guess, False)
        assert trial is not None
        off[step] = np.abs(trial[2] - guess).max()
        assert off[step] < 0.05 * np.abs(trial[2] - at[2]).max(), step
    for step in (0.04, 0.02):
        assert 0.15 < off[step / 2] / off[step] < 0.35, (step, off)


def test_a_trial_point_is_not_marched_where_its_guesses_fail(small, monkeypatch):
    """From the batch, a trial point's curves (no Jacobian) leave a pair that fails from its guesses failed (the step
    is rejected) instead of marching it from the intact knee; the iterate's curves (with their Jacobian) march it."""
    prob, model, _, x0 = small
    monkeypatch.setattr(lin, "CURVES", "batch")
    nlp = lin.LinearisedNLP(model)
    real, flags = model.compliant.evaluate, []

    def spy(*args, **kw):
        flags.append(kw.get("march_failures", True))
        return real(*args, **kw)

    monkeypatch.setattr(model.compliant, "evaluate", spy)
    g = nlp._guesses(W[:4], nlp._decided(W[4:]))
    for jacobian in (False, True):
        flags.clear()
        assert nlp._at(W + 1e-3, g.reshape(1, -1), jacobian) is not None
        assert flags == [jacobian], (jacobian, flags)


@pytest.mark.parametrize("variant", ["minimax", "tension_only_att", "fixed_graft", "fixation_only"])
def test_every_objective_and_graft_option_plans_as_well_as_ipopt_through_the_rootfinder(variant, monkeypatch):
    """Whole small plans by both local searches (LINEARISED_SEARCH on and off): the linearised one's J no worse, and
    every start's optimum no worse than IPOPT's from the same start, for the minimax objective, tension-only with the
    ATT term, a graft fixed by the case, and only the fixation angle decided."""
    from planner.planning import multistart as ms
    from planner.planning.problem import ObjectiveSpec

    base = load_case(BUNDLED).problem
    base = replace(base, flexion=tuple(np.radians([0.0, 30.0, 60.0, 90.0])), screening_points=5, max_starts=2,
                   robust=False, placement_samples=3, recommendation="optimum")
    prob = {"minimax": replace(base, objective=ObjectiveSpec(kind="minimax")),
            "tension_only_att": replace(base, objective=ObjectiveSpec(tension_only=True, att_weight=0.5)),
            "fixed_graft": replace(base, graft=replace(base.graft, pretension_bounds=None, fixation_bounds=None)),
            "fixation_only": replace(base, graft=replace(base.graft, pretension_bounds=None))}[variant]
    plans = {}
    for on in (True, False):
        monkeypatch.setattr(ms, "LINEARISED_SEARCH", on)
        plans[on] = ms.solve_plan(prob)
        assert plans[on].success, plans[on].message
    assert plans[True].deviation <= plans[False].deviation * (1 + 1e-6)
    assert plans[True].solver.method.startswith("trust-region Gauss-Newton")
    assert plans[False].solver.method.startswith("ipopt")
    for a, b in zip(plans[True].solver.optima, plans[False].solver.optima):
        if b.success:
            assert a.success and a.deviation <= b.deviation * (1 + 1e-6) + 1e-12
    if variant == "fixed_graft":  # the printout names the method that found the plan
        from planner.app.plan_doc import to_dict
        from planner.app.plan_text import text

        for on, label in ((True, "trust-region Gauss-Newton (IPOPT steps)"), (False, "IPOPT")):
            lines = text(to_dict(plans[on])).splitlines()
            assert any(ln.startswith(f"solver: {label} from 2 starts") for ln in lines)
            assert any(ln.endswith(f"the {label} optimum is the plan") for ln in lines)


def test_linearised_problems_ipopt_cannot_solve_shrink_the_region_then_fail_named(small, monkeypatch):
    """Every linearised problem unsolved (its last point breaking a constraint): the box shrinks by 4 each time down to
    DELTA_MIN, then the search fails with IPOPT's status, at its start; an unsolved problem whose last point keeps every
    constraint and lowers the linearised J is still tried as a step."""
    prob, model, nlp, x0 = small
    real, calls = nlp.solver, []

    class Unsolved:
        def __init__(self, keeps):
            self.keeps = keeps

        def __call__(self, **kw):
            sol = real(**kw)
            calls.append(kw["ubx"][0] - kw["lbx"][0])
            return {"x": sol["x"], "f": sol["f"], "g": sol["g"] if self.keeps else sol["g"] + 1.0}

        def stats(self):
            return {"success": False, "return_status": "Restoration_Failed"}

    monkeypatch.setattr(nlp, "solver", Unsolved(False))
    x, status, ok, steps = nlp.solve(x0)
    assert not ok and steps == 0 and status == "a linearised step failed (Restoration_Failed)"
    np.testing.assert_array_equal(x, x0)
    widths = np.array(calls)
    assert widths[0] == pytest.approx(2 * lin.DELTA0) and np.allclose(widths[1:] / widths[:-1], 0.25)
    assert widths[-1] / 2 >= lin.DELTA_MIN / 4 and widths[-1] / 2 * 0.25 < lin.DELTA_MIN
    monkeypatch.setattr(nlp, "solver", Unsolved(True))
    monkeypatch.setattr(lin, "MAX_STEPS", 3)
    x, status, ok, steps = nlp.solve(x0)
    assert steps >= 1 and not np.array_equal(x, x0)  # its points taken as steps
