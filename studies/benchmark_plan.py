"""Planner speed figures (called by ``python -m studies.benchmark``)."""

from __future__ import annotations

import math
import time

import numpy as np


def _pairs(knee, n, rng, spread=3e-3):
    from planner.graft.exact import native_insertions

    t0, f0 = native_insertions(knee)
    return t0 + rng.normal(0.0, spread, (n, 3)), f0 + rng.normal(0.0, spread, (n, 3))


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _setting():
    from anatomy import load_knee
    from planner.model.kinematics import KneeMotion

    knee = load_knee("feikes2003")
    motion = KneeMotion(knee)
    thetas = np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0))  # 19 angles
    return knee, motion, thetas, motion.poses(thetas), motion.pose(math.radians(30.0))


def bench_native(figures, say, quick, rng):
    from planner.graft.exact import solve_graft
    from planner.graft.native import NativeBatch

    knee, motion, thetas, poses, fix = _setting()
    native = NativeBatch(knee, poses, fixation_pose=fix)
    n_native = 100_000 if quick else 1_000_000
    t, f = _pairs(knee, n_native, rng)
    native.graft_force(t[:1000], f[:1000])
    figures["native_pairs_per_s"] = n_native / min(_timed(lambda: native.graft_force(t, f)) for _ in range(3))
    n_base = 5 if quick else 20
    tb, fb = _pairs(knee, n_base, rng)
    t0 = time.perf_counter()
    ref = [solve_graft(knee, tb[i], fb[i], thetas, "native", intact=motion).graft_force for i in range(n_base)]
    figures["baseline_pairs_per_s"] = n_base / (time.perf_counter() - t0)
    figures["native_vs_baseline_max_diff_N"] = float(np.max(np.abs(native.graft_force(tb, fb) - np.array(ref))))
    say(f"native mode, 19 angles: {figures['native_pairs_per_s']:12,.0f} pairs/s  (batch of {n_native:,}; reciprocity closed form)")
    say(f"  baseline, full Davies system per pair and angle: {figures['baseline_pairs_per_s']:10,.1f} pairs/s   "
        f"ratio {figures['native_pairs_per_s'] / figures['baseline_pairs_per_s']:10,.0f}x   "
        f"(same forces to {figures['native_vs_baseline_max_diff_N']:.1e} N)")


def bench_reconstructed(figures, say, quick, rng):
    from planner.graft.exact import solve_graft
    from planner.graft.reconstructed import ReconstructedBatch

    knee, motion, thetas, poses, fix = _setting()
    t0 = time.perf_counter()
    recon = ReconstructedBatch(knee, poses, fix)
    figures["reconstructed_setup_s"] = time.perf_counter() - t0
    n_rec = 5_000 if quick else 50_000
    tr, fr = _pairs(knee, n_rec, rng)
    figures["reconstructed_pairs_per_s"] = n_rec / min(_timed(lambda: recon.solve(tr, fr)) for _ in range(2))
    n_rb = 2 if quick else 5
    t0 = time.perf_counter()
    ref_r = [solve_graft(knee, tr[i], fr[i], thetas, "reconstructed", intact=motion).graft_force for i in range(n_rb)]
    figures["baseline_reconstructed_pairs_per_s"] = n_rb / (time.perf_counter() - t0)
    figures["reconstructed_vs_baseline_max_diff_N"] = float(np.nanmax(np.abs(recon.solve(tr[:n_rb], fr[:n_rb])[0] - np.array(ref_r))))
    say(f"reconstructed mode, 19 angles: {figures['reconstructed_pairs_per_s']:10,.0f} pairs/s  "
        f"(batch of {n_rec:,}; pose curves built once in {figures['reconstructed_setup_s']:.2f} s)")
    say(f"  baseline, continuation + Davies per pair: {figures['baseline_reconstructed_pairs_per_s']:10,.2f} pairs/s   "
        f"ratio {figures['reconstructed_pairs_per_s'] / figures['baseline_reconstructed_pairs_per_s']:10,.0f}x   "
        f"(same forces to {figures['reconstructed_vs_baseline_max_diff_N']:.1e} N)")


def bench_plans(figures, say, quick):
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    from dataclasses import replace

    case = load_case()
    runs = [solve_plan(case.problem) for _ in range(1 if quick else 3)]
    figures["plan_s"] = min(r.timings["total_s"] for r in runs)
    figures["plan_recommendation_s"] = min(r.timings["recommendation_s"] for r in runs)
    opt = replace(case.problem, recommendation="optimum")
    figures["plan_optimum_s"] = min(_timed(lambda: solve_plan(opt)) for _ in range(1 if quick else 3))
    say(f"whole plan of the bundled demo case (screening + multistart IPOPT + clinical limits + placement): "
        f"{figures['plan_optimum_s']:.2f} s recommending the point optimum; {figures['plan_s']:.2f} s with the recommendation "
        f"robust to landmark error, which takes {figures['plan_recommendation_s']:.2f} s of it")
    if not quick:
        figures["plan_reconstructed_s"] = _timed(lambda: solve_plan(load_case(mode="reconstructed").problem))
        say(f"whole plan of the demo case in reconstructed mode: {figures['plan_reconstructed_s']:.2f} s")
        bench_compliant_plan(figures, say)


def bench_compliant_plan(figures, say):
    """The whole compliant plan of sancisi2017_compliant.toml, next to what screening alone would cost by the
    exact path (one pair timed, times the screened pairs)."""
    from planner.app.case import demo_case_path, load_case
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    case = load_case(demo_case_path().parent / "sancisi2017_compliant.toml")
    res = {}
    figures["plan_compliant_s"] = _timed(lambda: res.setdefault("plan", solve_plan(case.problem)))
    model = PlanModel(case.problem)
    t, f = res["plan"].tibial_insertion_tibia, res["plan"].femoral_insertion_femur
    one = _timed(lambda: model.compliant.exact(t, f))
    n = len(res["plan"].screening.deviation)
    figures["baseline_compliant_screening_exact_s"] = one * n
    from planner.planning import multistart

    multistart.LINEARISED_SEARCH = False  # the same plan with IPOPT through the graft's rootfinder (warm-started)
    try:
        ipopt = {}
        figures["baseline_plan_compliant_ipopt_rootfinder_s"] = _timed(
            lambda: ipopt.setdefault("plan", solve_plan(case.problem)))
    finally:
        multistart.LINEARISED_SEARCH = True
    same = abs(ipopt["plan"].deviation - res["plan"].deviation) <= 1e-7 * max(1e-12, abs(res["plan"].deviation))
    say(f"whole compliant plan of sancisi2017_compliant.toml: {figures['plan_compliant_s']:.1f} s (local searches by the "
        f"linearised graft)   baselines, the same plan with IPOPT through the graft's rootfinder: "
        f"{figures['baseline_plan_compliant_ipopt_rootfinder_s']:.1f} s ({'the same' if same else 'a DIFFERENT'} "
        f"optimum: J {res['plan'].deviation:.8g} vs {ipopt['plan'].deviation:.8g}); "
        f"screening its {n:,} pairs by the exact path alone: {figures['baseline_compliant_screening_exact_s']:.0f} s "
        f"({one:.2f} s per pair)")


def bench(figures: dict, say=print, quick: bool = False) -> None:
    rng = np.random.default_rng(0)
    bench_native(figures, say, quick, rng)
    bench_reconstructed(figures, say, quick, rng)
    bench_plans(figures, say, quick)
