"""Compliant-knee speed figures (called by ``python -m studies.benchmark``)."""

from __future__ import annotations

import math
import time

import numpy as np


def _cold(knee, ck, thetas, load):
    """Baseline: every state solved by a freshly built IPOPT problem from a cold start (q = 0)."""
    import casadi as ca

    from planner.model.compliant import _potential, parameters, topology
    from planner.model.kinematics import KneeMotion

    s = _potential(ca, topology(knee, ck.fibres))
    motion = KneeMotion(knee)
    for theta in thetas:
        c = motion.pose(theta).R @ np.array([0.0, 1.0, 0.0])
        for force in (0.0, load):
            solver = ca.nlpsol("cold", "ipopt", {"x": s["q"], "p": s["p"], "f": s["energy"], "g": s["gap"]},
                               {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"})
            solver(x0=np.zeros(5), p=parameters(knee, ck.fibres, theta, force=force, compression=10.0, comp_direction=c),
                   lbg=0.0, ubg=np.inf)


def bench(figures: dict, say=print, quick: bool = False) -> None:
    import warnings

    from anatomy import load_knee
    from planner.model.calibration import LaxityPoint, calibrate
    from planner.model.compliant import CompliantKnee
    from planner.model.drawer import drawer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("sancisi2017")
    ck = CompliantKnee(knee)
    thetas = np.radians(np.arange(0.0, 105.0 + 1e-9, 5.0))  # sancisi2017 reaches 109 deg
    drawer(ck, thetas[:2], [110.0])  # build the Functions once
    t0 = time.perf_counter()
    drawer(ck, thetas, [110.0])
    figures["compliant_drawer_s"] = time.perf_counter() - t0
    n_cold = 3 if quick else len(thetas)
    t0 = time.perf_counter()
    _cold(knee, ck, thetas[:n_cold], 110.0)
    figures["baseline_compliant_cold_s"] = (time.perf_counter() - t0) * len(thetas) / n_cold
    say(f"compliant drawer, sancisi2017 0-105 deg by 5 ({2 * len(thetas)} states): {figures['compliant_drawer_s']:.3f} s   "
        f"baseline, a new IPOPT problem per state from a cold start: {figures['baseline_compliant_cold_s']:.2f} s")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        feikes = CompliantKnee(load_knee("feikes2003"))
    grid = np.radians(np.arange(0.0, 120.0 + 1e-9, 5.0))
    drawer(feikes, grid[:1], [110.0])
    t0 = time.perf_counter()
    sim = drawer(feikes, grid, [110.0])
    figures["compliant_drawer_feikes_0_120_s"] = time.perf_counter() - t0
    say(f"compliant drawer, feikes2003 0-120 deg by 5: {figures['compliant_drawer_feikes_0_120_s']:.3f} s "
        f"({int(sim.ok.sum())} of {sim.ok.size} angles held; the others are reported as failures)")
    if not quick:
        points = [LaxityPoint(math.radians(d), 90.0, a * 1e-3) for d, a in ((0, 4.0), (20, 5.9), (30, 6.0), (60, 4.7), (90, 3.7))]
        t0 = time.perf_counter()
        cal = calibrate(knee, points)
        figures["calibration_five_points_s"] = time.perf_counter() - t0
        say(f"calibration of sancisi2017 to five laxity points (KSSTA 2020, 90 N): {figures['calibration_five_points_s']:.1f} s "
            f"({cal.status}, residuals {np.round((cal.model_att - [p.att for p in points]) * 1e3, 2).tolist()} mm)")


def time_batch(knee, grid, n, repeats=1):
    """(set-up [s], pairs/s, result, (t, f), every solve's pairs/s) of the compliant batch (fixation 30 deg,
    171 N/mm, 90 N) on n pairs spread +-3 mm around the native insertions (seeded); with ``repeats`` the same pairs
    solved that many times by the same batch, the pairs/s their median (a busy host's other processes only ever slow
    a solve down: the median of a few is the machine's figure, the range printed beside it).  What the batch keeps
    of its first solve for the next is small: the intact rest at the fixation angle and its neighbours (3 states by
    its Newton, against a solve's thousands) and its strands' constants as the kernels take them."""
    from planner.graft.compliant_batch import CompliantBatch
    from planner.graft.exact import native_insertions

    t0 = time.perf_counter()
    batch = CompliantBatch(knee, grid, math.radians(30.0))
    setup = time.perf_counter() - t0
    t, f = native_insertions(knee)
    rng = np.random.default_rng(0)
    tt, ff = t + rng.uniform(-3e-3, 3e-3, (n, 3)), f + rng.uniform(-3e-3, 3e-3, (n, 3))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = batch.solve(tt, ff, 171e3, 90.0)
        rates.append(n / (time.perf_counter() - t0))
    return setup, float(np.median(rates)), res, (tt, ff), rates


def bench_graft(figures: dict, say=print, quick: bool = False) -> None:
    """The compliant graft over 19 angles: the batched Newton against the exact path (IPOPT per pair
    and state, brentq on the slack length), on pairs spread around the native insertions."""
    import warnings

    from anatomy import AclplanError, load_knee
    from planner.graft.compliant_graft import compliant_graft

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("sancisi2017")
    grid = np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0))
    n = 500 if quick else 4000
    figures["compliant_graft_setup_s"], figures["compliant_graft_pairs_per_s"], res, (tt, ff), _ = time_batch(knee, grid, n)
    n_base = 1 if quick else 3
    t0 = time.perf_counter()
    for i in range(n_base):
        try:
            compliant_graft(knee, tt[i], ff[i], grid)
        except AclplanError:  # a pair that fails (named) costs its time too
            pass
    figures["baseline_compliant_graft_pairs_per_s"] = n_base / (time.perf_counter() - t0)
    say(f"compliant graft, sancisi2017, 19 angles: {figures['compliant_graft_pairs_per_s']:8,.0f} pairs/s  (batch of {n:,}, "
        f"{100 * res.ok.mean():.0f} % held; set-up {figures['compliant_graft_setup_s']:.2f} s)   baseline, the exact path "
        f"(IPOPT per state): {figures['baseline_compliant_graft_pairs_per_s']:.2f} pairs/s")

