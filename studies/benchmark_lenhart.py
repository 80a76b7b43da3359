"""The measured knee's speed figures (called by ``python -m studies.benchmark``)."""

from __future__ import annotations

import time

import numpy as np

#: the solves of the same pairs each batch figure is the median of (a busy host's other processes take 25-40 % off a
#: single 400-pair solve of ~0.4 s)
BATCH_REPEATS = 5


def bench_lenhart(figures: dict, say=print, quick: bool = False) -> None:
    """The measured knee: its 55 strands' lengths at random poses, next to OpenSim 4.6 on the same model and poses
    (where the wheel is installed: run in its own process, see tests/opensim_peer.py) and next to the element model
    evaluated pose by pose; and the compliant drawer 0-90 deg by 5."""
    import sys
    import warnings
    from pathlib import Path

    from anatomy import load_knee
    from planner.model import compliant_kkt as kkt
    from planner.model.compliant import CompliantKnee, fibre_elements
    from planner.model.backend import NUMPY
    from planner.model.elements import evaluate, groups_numpy, rotation

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("lenhart2015")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import opensim_peer  # the peer's client; importable without the opensim wheel

    ck = CompliantKnee(knee)
    n = 2000 if quick else 20000
    poses = opensim_peer.random_poses(n, seed=0)
    q = np.column_stack([poses[:, 1:3], poses[:, 3:]])
    fixed = kkt.Fixed.of(knee, ck.fibres)
    _lengths(fixed, poses, q, n, figures)
    elements = fibre_elements(ck.fibres, knee.wraps)
    groups = groups_numpy(elements)
    m = 200
    t0 = time.perf_counter()
    for t in poses[:m]:
        evaluate(groups, rotation(NUMPY, t[0], t[1], t[2]), t[3:], len(elements))
    figures["baseline_lenhart_lengths_per_pose_loop_poses_per_s"] = m / (time.perf_counter() - t0)
    peer_note = ""
    try:
        m_peer = 1000 if quick else 2000
        ans = opensim_peer.ask_lenhart(poses[:m_peer], [f.name for f in ck.fibres], repeat=3)
        figures["opensim_lengths_poses_per_s"] = m_peer / ans["seconds"]
        ratio = figures["lenhart_lengths_poses_per_s"] / figures["opensim_lengths_poses_per_s"]
        ratio_threads = figures["lenhart_lengths_threads_poses_per_s"] / figures["opensim_lengths_poses_per_s"]
        figures["lenhart_lengths_over_opensim"] = ratio
        peer_note = (f"   OpenSim 4.6 (its own process, one thread, setValue + realizePosition + getLength): "
                     f"{figures['opensim_lengths_poses_per_s']:,.0f} poses/s -> {ratio:.0f}x in one thread "
                     f"({ratio_threads:.0f}x in {figures['lenhart_lengths_threads']}; goal 30x)")
    except RuntimeError as exc:  # PeerMissing (no wheel) or the peer failing
        peer_note = f"   (OpenSim peer not measured: {exc})"
    say(f"lenhart2015, 55 strand lengths (8 over the femoral cylinder, 16 over the tibial ellipsoids) at {n:,} random poses: "
        f"{figures['lenhart_lengths_poses_per_s']:,.0f} poses/s in one thread, "
        f"{figures['lenhart_lengths_threads_poses_per_s']:,.0f} in {figures['lenhart_lengths_threads']} "
        f"({'compiled row kernels' if figures['lenhart_lengths_compiled'] else 'numpy: no kernel compiled'})   "
        f"baselines: the numpy path {figures['baseline_lenhart_lengths_numpy_poses_per_s']:,.0f} poses/s, the element "
        f"model pose by pose {figures['baseline_lenhart_lengths_per_pose_loop_poses_per_s']:,.0f} poses/s" + peer_note)
    _drawer(ck, figures, say)
    _batch(knee, figures, say, quick)
    _graft_function(knee, figures, say, quick)
    _local_search(figures, say, quick)
    _whole_plan(figures, say, quick)


def _lengths(fixed, poses, q, n, figures):
    """The batch's strand lengths at the poses, best of 5: one thread, then the row kernels' threads; the numpy path
    (no kernel) as a baseline."""
    from planner.model import compliant_kkt as kkt
    from planner.model import ellipsoid_wrap as ew
    from planner.model import length_kernels as lk
    from planner.model import row_kernels as rk

    def best(runs=5):
        kkt.fibre_lengths(fixed, poses[:10, 0], q[:10])
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            kkt.fibre_lengths(fixed, poses[:, 0], q)
            times.append(time.perf_counter() - t0)
        return n / min(times)

    threads = rk.THREADS
    figures["lenhart_lengths_compiled"] = lk._kernels() is not None
    try:
        rk.THREADS = 1
        figures["lenhart_lengths_poses_per_s"] = best()
        rk.THREADS = max(threads, 2)
        figures["lenhart_lengths_threads"] = rk.THREADS
        figures["lenhart_lengths_threads_poses_per_s"] = best()
        saved = lk._kernels, ew._lengths_kernel
        lk._kernels, ew._lengths_kernel = (lambda: None), (lambda: None)
        try:
            figures["baseline_lenhart_lengths_numpy_poses_per_s"] = best(2)
        finally:
            lk._kernels, ew._lengths_kernel = saved
    finally:
        rk.THREADS = threads


def _whole_plan(figures, say, quick):
    """The bundled lenhart2015 case planned whole, in process (its curves from the batch), next to the same plan with
    the local searches linearised from the graft Function (the baseline, not in quick runs: ~1.5 min)."""
    if quick:
        return
    from pathlib import Path

    from planner.app.case import load_case
    from planner.planning import linearised as lin
    from planner.planning import multistart as ms

    case = Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "lenhart2015_compliant.toml"
    found = {}
    for name, curves in (("plan_lenhart_compliant", "batch"), ("baseline_plan_lenhart_compliant_function", "function")):
        lin.CURVES = curves
        try:
            prob = load_case(case).problem
            t0 = time.perf_counter()
            plan = ms.solve_plan(prob)
            figures[f"{name}_s"] = time.perf_counter() - t0
        finally:
            lin.CURVES = "auto"
        found[name] = plan.deviation
    say(f"whole compliant plan of lenhart2015_compliant.toml (0-50 deg by 5), in process: "
        f"{figures['plan_lenhart_compliant_s']:.1f} s (J {found['plan_lenhart_compliant']:.6g}; the local searches "
        f"linearised from the batch)   baseline, linearised from the graft Function: "
        f"{figures['baseline_plan_lenhart_compliant_function_s']:.1f} s (J "
        f"{found['baseline_plan_lenhart_compliant_function']:.6g})   goal < 20 s")
    prob = load_case(case.parent / "demo_compliant.toml").problem
    t0 = time.perf_counter()
    plan = ms.solve_plan(prob)
    figures["plan_demo_compliant_lenhart_0_90_s"] = time.perf_counter() - t0
    say(f"whole compliant plan of demo_compliant.toml (lenhart2015, 0-90 deg by 5), in process: "
        f"{figures['plan_demo_compliant_lenhart_0_90_s']:.1f} s (J {plan.deviation:.6g}; next to the 0-50 deg plan "
        f"above: {figures['plan_demo_compliant_lenhart_0_90_s'] / figures['plan_lenhart_compliant_s']:.2f}x its "
        "time for 19 angles against 11)   goal < 20 s")


def _local_search(figures, say, quick):
    """One local search of the bundled lenhart2015 case (0-50 deg by 5, the graft's pretension and fixation decided)
    from its best screened pair: the trust-region Gauss-Newton on the graft linearised from the batch, next to the same
    search linearised from the graft Function and to IPOPT through the graft's rootfinder from the same start (the
    baselines; not in quick runs: ~8 min).  Each search's own NLP is built first (not timed: the graft Function and its
    Jacobian, ~13 s, where they are used)."""
    from dataclasses import replace
    from pathlib import Path

    from planner.app.case import load_case
    from planner.planning import linearised as lin
    from planner.planning import multistart as ms
    from planner.planning.linearised import LinearisedNLP
    from planner.planning.model import PlanModel
    from planner.planning.nlp import PlanNLP

    case = Path(__file__).resolve().parents[1] / "planner" / "app" / "cases" / "lenhart2015_compliant.toml"
    prob = load_case(case).problem
    prob = replace(prob, screening_points=6 if quick else prob.screening_points)
    model = PlanModel(prob)
    start = ms.starts(model, ms.screen(model), np.random.default_rng(prob.seed))[0]
    x0 = np.concatenate([start[1], start[2]]) / 1e-3
    runs = [("linearised", LinearisedNLP, "batch")]
    if not quick:
        runs += [("linearised_function", LinearisedNLP, "function"), ("baseline_ipopt_rootfinder", PlanNLP, "batch")]
    found = {}
    for name, cls, curves in runs:
        lin.CURVES = curves
        try:
            nlp = cls(model)
            t0 = time.perf_counter()
            x, status, ok, nit = nlp.solve(x0)
            figures[f"lenhart_local_search_{name}_s"] = time.perf_counter() - t0
        finally:
            lin.CURVES = "batch"
        g = nlp.last_graft
        t = prob.tibial_region.plane.to_bone(x[:2] * 1e-3)
        f = prob.femoral_region.plane.to_bone(x[2:] * 1e-3)
        found[name] = (float(model.deviation(t[None], f[None], g.get("pretension"), g.get("fixation"))[0]), ok, nit)
    j, ok, nit = found["linearised"]
    base = "" if quick else (
        f"   baselines from the same start: the linearisation from the graft Function (exact Jacobians through its "
        f"rootfinder, its build not timed) {figures['lenhart_local_search_linearised_function_s']:.1f} s "
        f"({found['linearised_function'][2]} steps, J {found['linearised_function'][0]:.6g}); "
        f"IPOPT through the graft's rootfinder: "
        f"{figures['lenhart_local_search_baseline_ipopt_rootfinder_s']:.0f} s ({found['baseline_ipopt_rootfinder'][2]} "
        f"iterations, J {found['baseline_ipopt_rootfinder'][0]:.6g})")
    say(f"one local search of the lenhart2015 case (11 angles, 6 variables) from its best screened pair: "
        f"{figures['lenhart_local_search_linearised_s']:.1f} s ({nit} steps, J {j:.6g}, "
        f"{'converged' if ok else 'FAILED'}; trust-region Gauss-Newton on the graft linearised from the batch)" + base)


def _graft_function(knee, figures, say, quick):
    """The compliant graft's CasADi Function (what IPOPT calls) on lenhart2015 for 3 angles: its build and one value
    with its Jacobian, the planes of the ellipsoid paths as rootfinder unknowns, next to the same Function with their
    Newton iteration unrolled into the residual (the baseline; not in quick runs: ~40 s to build)."""
    import math

    import casadi as ca

    from planner.graft import compliant_functions as cf
    from planner.graft.compliant_batch import CompliantBatch
    from planner.graft.exact import native_insertions

    grid, fix = np.radians([0.0, 25.0, 50.0]), math.radians(30.0)
    t, f = native_insertions(knee)
    states = CompliantBatch(knee, grid, fix).solve(t[None], f[None], 171e3, 90.0).states[0]
    x = ca.MX.sym("t", 3)
    runs = (("planes", True),) if quick else (("planes", True), ("baseline_unrolled", False))
    for name, planes in runs:
        cf.PLANES_AS_UNKNOWNS = planes
        try:
            t0 = time.perf_counter()
            fn, _ = cf.build(knee, grid, 110.0)
            figures[f"lenhart_graft_function_{name}_build_s"] = time.perf_counter() - t0
            jac = ca.Function("j", [x], [ca.jacobian(fn(x, f, 90.0, fix, 171e3, states)[0], x)])
            jac(t)
            t0 = time.perf_counter()
            jac(t)
            figures[f"lenhart_graft_function_{name}_jacobian_s"] = time.perf_counter() - t0
        finally:
            cf.PLANES_AS_UNKNOWNS = True
    base = ("" if quick else f"   baseline, the planes' Newton unrolled into the residual: build "
            f"{figures['lenhart_graft_function_baseline_unrolled_build_s']:.1f} s, Jacobian "
            f"{figures['lenhart_graft_function_baseline_unrolled_jacobian_s'] * 1e3:.0f} ms")
    say(f"compliant graft Function, lenhart2015, 3 angles (IPOPT's): build {figures['lenhart_graft_function_planes_build_s']:.1f} s, "
        f"force Jacobian {figures['lenhart_graft_function_planes_jacobian_s'] * 1e3:.0f} ms (the ellipsoid planes "
        "rootfinder unknowns)" + base)


def _baseline(knee, grid, n, figures, key, name, res, setting, repeats):
    """Time the batch under ``setting`` (a context manager) as ``baseline_<key>_<name>_pairs_per_s`` (the median of
    ``repeats`` solves, as the figure it is set against) and record its largest graft-force difference from ``res``
    (``<key>_vs_<name>_max_diff_N``: inf where other pairs are held)."""
    from .benchmark_compliant import time_batch

    with setting():
        _, figures[f"baseline_{key}_{name}_pairs_per_s"], other, _, _ = time_batch(knee, grid, n, repeats)
    both = res.ok & other.ok
    figures[f"{key}_vs_{name}_max_diff_N"] = float(np.max(np.abs(res.graft_force[both] - other.graft_force[both]),
                                                          initial=0.0)) if np.array_equal(res.ok, other.ok) else np.inf


def _settings():
    """The baselines' settings: the straight fibres, contacts and load by numpy (the wrapped paths compiled); the pairs
    in one thread, every crossing path by the wrapped kernel (no slack bounds); every evaluation's planes made afresh
    (the wrapped kernel's unrolled steps); the chunks in threads, not forked processes."""
    import contextlib
    import os

    from planner.graft import compliant_batch as cb
    from planner.model import kkt_kernel, workers

    @contextlib.contextmanager
    def env(name, value):
        os.environ[name] = value
        try:
            yield
        finally:
            del os.environ[name]

    @contextlib.contextmanager
    def attrs(**values):
        saved = {k: getattr(cb, k) for k in values}
        for k, v in values.items():
            setattr(cb, k, v)
        try:
            yield
        finally:
            for k, v in saved.items():
                setattr(cb, k, v)

    return {"numpy_terms": lambda: env(kkt_kernel.NUMPY_ENV, "1"),
            "one_thread_no_bounds": lambda: attrs(SLACK_BOUNDS=False, MIN_THREAD_PAIRS=10 ** 9),
            "fresh_planes": lambda: attrs(CARRY_PLANES=False), "threads": lambda: env(workers.FORK_ENV, "0")}


def _batch(knee, figures, say, quick):
    """The 55-strand compliant batch over 19 angles 0-90 deg by 5 (the compliant demo's grid), and over 19 angles
    0-50 deg (the grid of record from before the knee was held at rest at 55-65 deg), pairs spread around the native
    insertions; at 0-90, next to its baselines (:func:`_settings`).  Each figure the median of BATCH_REPEATS solves
    of the same pairs (one in a quick run), its range beside it (``<key>_pairs_per_s_min``, ``..._max``)."""
    from .benchmark_compliant import time_batch

    n, repeats = (64, 1) if quick else (400, BATCH_REPEATS)  # quick: two chunks of 32, so that the workers fork too
    for key, top in (("compliant_graft_lenhart_0_90", 90.0), ("compliant_graft_lenhart", 50.0)):
        grid = np.radians(np.linspace(0.0, top, 19))
        time_batch(knee, grid, 64)  # a warm-up: the process's kernels loaded (or built) and first used before timing
        figures[f"{key}_setup_s"], figures[f"{key}_pairs_per_s"], res, _, rates = time_batch(knee, grid, n, repeats)
        figures[f"{key}_pairs_per_s_min"], figures[f"{key}_pairs_per_s_max"] = min(rates), max(rates)
        base = ""
        if top == 90.0:
            for name, setting in _settings().items():
                _baseline(knee, grid, n, figures, key, name, res, setting, repeats)
            if not quick:  # a bigger batch: the Newton calls' fixed costs (~0.5 ms each, per chunk) spread thinner
                _, figures[f"{key}_2000_pairs_per_s"], _, _, _ = time_batch(knee, grid, 2000, 3)

            def fig(name, what):
                return (f"{what}: {figures[f'baseline_{key}_{name}_pairs_per_s']:,.1f} pairs/s (graft forces within "
                        f"{figures[f'{key}_vs_{name}_max_diff_N']:.1e} N)")
            base = ("   baselines, " + "; ".join([
                fig("fresh_planes", "the planes made afresh at every evaluation (CARRY_PLANES off)"),
                fig("threads", "the chunks in threads (ACLPLAN_FORK=0)"),
                fig("numpy_terms", "the terms but the wrapped paths' by numpy"),
                fig("one_thread_no_bounds", "the pairs in one thread, every crossing path by the wrapped kernel")])
                + (f"; a batch of 2,000: {figures[f'{key}_2000_pairs_per_s']:,.1f} pairs/s (median of 3)" if not quick else ""))
        say(f"compliant graft, lenhart2015 (55 strands), 19 angles 0-{top:g} deg: "
            f"{figures[f'{key}_pairs_per_s']:,.1f} pairs/s ("
            + (f"the median of {repeats} solves: {min(rates):,.0f}-{max(rates):,.0f}; " if repeats > 1 else "")
            + f"batch of {n}, {100 * res.ok.mean():.0f} % held; "
            f"set-up {figures[f'{key}_setup_s']:.2f} s)   goal >= 1,000 pairs/s" + base)


def _drawer(ck, figures, say):
    from planner.model.drawer import drawer

    grid = np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0))
    drawer(ck, grid[:1], [110.0])
    t0 = time.perf_counter()
    sim = drawer(ck, grid, [110.0])
    figures["compliant_drawer_lenhart_0_90_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()  # the baseline: every state by IPOPT (its CasADi problem built on first use)
    drawer(type(ck)(ck.knee), grid[:4], [110.0], newton=False)
    figures["baseline_lenhart_drawer_ipopt_s"] = time.perf_counter() - t0
    say(f"compliant drawer, lenhart2015 0-90 deg by 5: {figures['compliant_drawer_lenhart_0_90_s']:.3f} s "
        f"({int(sim.ok.sum())} of {sim.ok.size} angles held; the others are reported as failures)   baseline, IPOPT "
        f"state by state (its problem built on first use in the process): {figures['baseline_lenhart_drawer_ipopt_s']:.1f} s for the "
        "first 4 angles alone")
