"""Speed figures, each next to a naive baseline run in the same process.

    python -m studies.benchmark [--json] [--quick]

A script, not a timed test: it prints what it measured and asserts nothing.  With --json the
figures are one JSON document on stdout and the readable lines go to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
import warnings

import numpy as np
from pathlib import Path


OUT = sys.stdout


def say(text: str) -> None:
    print(text, file=OUT)


def best_time(fn, repeat=3, min_time=0.2):
    """Best wall time of one call of fn over a few rounds (each round long enough to time)."""
    best = math.inf
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time or n >= 1000:
                break
        best = min(best, dt / n)
    return best


def rref_solve(a_n, primary_col, value):
    """Literal Davies: reduced row-echelon form of A_N (partial pivoting, row by row), then
    read the secondary variables off the echelon rows.  The naive baseline."""
    a = a_n.copy()
    rows, cols = a.shape
    order = [j for j in range(cols) if j != primary_col] + [primary_col]
    a = a[:, order]
    r = 0
    pivots = []
    for c in range(cols - 1):
        p = r + int(np.argmax(np.abs(a[r:, c])))
        if abs(a[p, c]) < 1e-12:
            continue
        a[[r, p]] = a[[p, r]]
        a[r] /= a[r, c]
        for i in range(rows):
            if i != r:
                a[i] -= a[i, c] * a[r]
        pivots.append(c)
        r += 1
    psi = np.zeros(cols)
    psi[-1] = value
    for i, c in enumerate(pivots):
        psi[c] = -a[i, -1] * value
    out = np.zeros(cols)
    out[order] = psi
    return out


def naive_poses(knee, thetas):
    """Baseline kinematics: fsolve with finite-difference Jacobian from the reference pose at
    every angle independently (no continuation, no branch tracking)."""
    from scipy.optimize import fsolve

    from planner.model.kinematics import closure

    out = []
    for th in thetas:
        out.append(fsolve(lambda z: closure(knee, th, z, False)[0], np.zeros(5), xtol=1e-13))
    return np.array(out)


def _simulate_per_pose(knee, thetas):
    """Baseline: the same simulation with one Davies solve (SVD rank + QR) per pose."""
    from planner.model.kinematics import KneeMotion
    from planner.model.mechanism import knee_network
    from planner.model.statics import solve_davies

    out = []
    for pose in KneeMotion(knee).poses(thetas):
        net = knee_network(knee, pose)
        out.append(net.element_forces(solve_davies(net.network, {net.network.column("Fx"): 110.0}).psi))
    return np.array(out)


def _process_time(cmd, repeat=3) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def bench_processes(figures, quick=False):
    """Whole-process time of the commands a surgeon types, next to importing numpy and scipy."""
    exe = shutil.which("aclplan") or str(Path(sys.executable).with_name("aclplan"))
    n = 1 if quick else 3
    figures["process_import_numpy_scipy_s"] = _process_time([sys.executable, "-c", "import numpy, scipy"], n)
    figures["process_simulate_s"] = _process_time([exe, "simulate"], n)
    figures["process_plan_s"] = _process_time([exe, "plan"], n)
    import tempfile

    from planner.app.case import demo_case_path

    with tempfile.TemporaryDirectory() as tmp:  # the demo recommending its point optimum: the plan without the
        case = Path(tmp) / "demo_optimum.toml"  # robust recommendation (clinical limits included)
        case.write_text(demo_case_path().read_text().replace("seed = 0", 'seed = 0\nrecommendation = "optimum"'))
        figures["process_plan_optimum_s"] = _process_time([exe, "plan", str(case)], n)

    example = Path(__file__).parent / "example_patient" / "data" / "patient.mrk.json"
    with tempfile.TemporaryDirectory() as tmp:
        figures["process_knee_build_s"] = _process_time([exe, "knee", "build", str(example), "--out",
                                                         str(Path(tmp) / "patient.toml")], n)
    say(f"whole process: aclplan plan on the demo recommending its point optimum {figures['process_plan_optimum_s']:.2f} s "
        f"(clinical limits included), with the recommendation robust to landmark error {figures['process_plan_s']:.2f} s")
    say(f"whole process: aclplan simulate {figures['process_simulate_s']:.2f} s, aclplan plan {figures['process_plan_s']:.2f} s, "
        f"aclplan knee build (example patient: fits + assembly check 0-90 deg) {figures['process_knee_build_s']:.2f} s; "
        f"baseline python -c 'import numpy, scipy' {figures['process_import_numpy_scipy_s']:.2f} s")


def bench_model(figures):
    from anatomy import load_knee
    from planner.model.kinematics import KneeMotion
    from planner.model.mechanism import knee_network
    from planner.model.simulate import simulate
    from planner.model.statics import solve_davies

    knee = load_knee("feikes2003")
    thetas = np.radians(np.arange(0.0, 120.0 + 1e-9, 1.0))
    t_sim = best_time(lambda: simulate(knee, thetas), repeat=3, min_time=0.0)
    t_sim_loop = best_time(lambda: _simulate_per_pose(knee, thetas), repeat=2, min_time=0.0)
    t_naive_kin = best_time(lambda: naive_poses(knee, thetas), repeat=1, min_time=0.0)
    t_kin = best_time(lambda: KneeMotion(knee).poses(thetas), repeat=3, min_time=0.0)
    pose = KneeMotion(knee).pose(math.radians(45))
    net = knee_network(knee, pose)
    a_n = net.network.unit_action_matrix()
    col = net.network.column("Fx")
    t_davies = best_time(lambda: solve_davies(net.network, {col: 110.0}, a_n=a_n))
    t_rref = best_time(lambda: rref_solve(a_n, col, 110.0))
    psi_q = solve_davies(net.network, {col: 110.0}, a_n=a_n).psi
    psi_r = rref_solve(a_n, col, 110.0)
    figures.update({
        "simulate_0_120_by_1_s": t_sim,
        "baseline_simulate_davies_per_pose_s": t_sim_loop,
        "kinematics_0_120_by_1_s": t_kin,
        "baseline_kinematics_fsolve_s": t_naive_kin,
        "davies_solve_s": t_davies,
        "baseline_davies_rref_s": t_rref,
        "davies_qr_vs_rref_max_diff_N": float(np.max(np.abs(psi_q - psi_r))),
    })
    say(f"full simulation 0-120 deg by 1 deg (121 poses, kinematics + batched Davies): {t_sim * 1e3:8.1f} ms   "
        f"baseline, one Davies solve per pose: {t_sim_loop * 1e3:8.1f} ms")
    say(f"  kinematics alone (trace + Newton):   {t_kin * 1e3:8.1f} ms   "
        f"baseline fsolve per angle: {t_naive_kin * 1e3:8.1f} ms   ratio {t_naive_kin / t_kin:5.1f}x")
    say(f"one Davies solve (24x22, QR with pivoting, incl. rank and null space): {t_davies * 1e6:8.1f} us   "
          f"baseline row-echelon: {t_rref * 1e6:8.1f} us   ratio {t_rref / t_davies:5.2f}x   "
          f"(same answer to {figures['davies_qr_vs_rref_max_diff_N']:.1e} N)")


def main(argv=None) -> int:
    global OUT
    parser = argparse.ArgumentParser(prog="python -m studies.benchmark", description="speed figures next to baselines")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON document (text to stderr)")
    parser.add_argument("--quick", action="store_true", help="smaller batches (for a smoke run)")
    args = parser.parse_args(argv)
    OUT = sys.stderr if args.json else sys.stdout
    figures: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bench_model(figures)
        from . import benchmark_plan

        benchmark_plan.bench(figures, say, quick=args.quick)
        from . import benchmark_compliant

        benchmark_compliant.bench(figures, say, quick=args.quick)
        benchmark_compliant.bench_graft(figures, say, quick=args.quick)
        from . import benchmark_lenhart

        benchmark_lenhart.bench_lenhart(figures, say, quick=args.quick)
        from . import benchmark_studies

        benchmark_studies.bench(figures, say, quick=args.quick)
        bench_processes(figures, args.quick)
    if args.json:
        print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
