"""Monte Carlo over knees perturbed within landmark uncertainty (seeded): for every sample (a) the
deviation of the nominal plan in the perturbed knee and (b) where the re-optimised plan goes.

    python -m studies.sensitivity [CASE.toml] [--samples N] [--sigma-mm S] [--scheduler local|none|ADDRESS]
                                  [--workers N] [--out DIR] [--json]

Every ligament insertion and contact point (sphere centres, plane points) is moved by an
independent normal offset of SD sigma in each coordinate; lengths and radii are those of the
perturbed points at the reference pose, so every sample assembles there (a sample whose motion
does not reach the grid is a named failure).  The allowed regions stay where they are on the bone
(the surgeon's areas), the reference is the perturbed knee's own intact ACL.  Native mode (the knee is
perturbed by :func:`planner.planning.uncertainty.perturbed_knee`, as the robust recommendation's sampled
knees are; it moves the compliant fibres too, which native mode does not use).  The work units are pure functions of plain data, run by :mod:`studies.scheduling`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from planner.app.report import announce

from ..common import parser as study_parser, StudyError, load_config, main as study_main, positive_int
from ..scheduling import client_for, map_units

HERE = Path(__file__).parent


def sample_unit(shared: dict, seed: int) -> dict:
    """One sample: the nominal plan's J in the perturbed knee and the re-optimised plan (plain data)."""
    from anatomy import AclplanError
    from planner.planning.model import PlanModel
    from planner.planning.multistart import solve_plan

    from planner.planning.uncertainty import perturbed_knee

    problem = replace(shared["problem"], knee=perturbed_knee(shared["problem"].knee, shared["sigma"], seed),
                      robust=False, screening_points=shared["screening_points"], max_starts=shared["max_starts"],
                      candidates=())
    t0 = time.perf_counter()
    try:
        model = PlanModel(problem)
        j_nom = float(model.deviation(shared["t"][None], shared["f"][None])[0])
        best = solve_plan(problem, model)
    except AclplanError as exc:
        return {"seed": seed, "ok": False, "message": str(exc).splitlines()[0], "seconds": time.perf_counter() - t0}
    scale = float(np.sum(model.weights * model.reference ** 2) / np.sum(model.weights))
    return {"seed": seed, "ok": True, "message": "ok", "j_nominal": j_nom, "j_best": best.deviation,
            "rms_nominal_N": float(np.sqrt(j_nom * scale)), "rms_best_N": float(np.sqrt(best.deviation * scale)),
            "tibial_uv": best.tibial_uv.tolist(), "femoral_uv": best.femoral_uv.tolist(),
            "seconds": time.perf_counter() - t0}


def _check(cfg):
    positive_int(cfg, "samples", 1_000_000)
    for key in ("workers", "screening_points", "max_starts"):
        positive_int(cfg, key, 5000)
    if not isinstance(cfg["sigma_mm"], (int, float)) or isinstance(cfg["sigma_mm"], bool) or not cfg["sigma_mm"] >= 0:
        raise StudyError(f"config 'sigma_mm' must be a non-negative number (got {cfg['sigma_mm']!r})")
    if not isinstance(cfg["seed"], int) or cfg["seed"] < 0:
        raise StudyError(f"config 'seed' must be a non-negative integer (got {cfg['seed']!r})")


def run(config: dict | None = None, config_file: str | None = None, progress: bool = False) -> dict:
    from planner.app import report
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    cfg = load_config(HERE / "config.toml", config, config_file)
    _check(cfg)
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    case = load_case(cfg["case"] or None, "native")
    nominal = solve_plan(case.problem)
    kf = case.problem.knee
    shared = {"problem": case.problem, "sigma": float(cfg["sigma_mm"]) * 1e-3, "t": kf.from_file_frame(nominal.tibial_insertion_tibia),
              "f": kf.from_file_frame(nominal.femoral_insertion_femur), "screening_points": cfg["screening_points"],
              "max_starts": cfg["max_starts"]}
    seeds = [int(cfg["seed"]) * 1_000_003 + i for i in range(int(cfg["samples"]))]
    with client_for(cfg["scheduler"], int(cfg["workers"]) if cfg["scheduler"] == "local" else None) as client:
        t0 = time.perf_counter()
        rows = map_units(sample_unit, shared, seeds, client, progress, "perturbed knees")
        elapsed = time.perf_counter() - t0
    res = summary(rows, nominal, cfg, elapsed)
    files = {"samples.csv": _csv(rows), "summary.json": report.json_text(res["summary"]), "replanned.png": _plot(rows, nominal)}
    if cfg.get("out"):
        res["written"] = report.write_outputs(cfg["out"], files, "out")
    return res


def summary(rows, nominal, cfg, elapsed) -> dict:
    ok = [r for r in rows if r["ok"]]
    gap = np.array([r["rms_nominal_N"] - r["rms_best_N"] for r in ok])
    shift_t = np.array([np.linalg.norm(np.subtract(r["tibial_uv"], nominal.tibial_uv)) * 1e3 for r in ok])
    shift_f = np.array([np.linalg.norm(np.subtract(r["femoral_uv"], nominal.femoral_uv)) * 1e3 for r in ok])
    pct = lambda a: {f"p{q}": float(np.percentile(a, q)) for q in (5, 25, 50, 75, 95)} if len(a) else {}  # noqa: E731
    s = {"samples": len(rows), "failed": len(rows) - len(ok), "sigma_mm": cfg["sigma_mm"], "seed": cfg["seed"],
         "nominal_rms_force_error_N": pct(np.array([r["rms_nominal_N"] for r in ok])),
         "replanned_rms_force_error_N": pct(np.array([r["rms_best_N"] for r in ok])),
         "nominal_minus_replanned_N": pct(gap),
         "replanned_shift_mm": {"tibial": pct(shift_t), "femoral": pct(shift_f)},
         "probability_nominal_within_N": {f"{x:g}": float(np.mean(gap <= x)) if len(gap) else None for x in cfg["within_N"]},
         "seconds": elapsed, "seconds_per_sample": elapsed / max(len(rows), 1),
         "cpu_seconds_per_sample": float(np.mean([r["seconds"] for r in rows])) if rows else 0.0,
         "failures": sorted({r["message"] for r in rows if not r["ok"]})[:10]}
    return {"summary": s, "rows": rows}


def _csv(rows) -> str:
    from planner.app.report import csv_text

    header = ["seed", "ok", "j_nominal", "j_best", "rms_nominal_N", "rms_best_N", "tibial_u_mm", "tibial_v_mm",
              "femoral_u_mm", "femoral_v_mm", "seconds", "message"]
    out = []
    for r in rows:
        vals = [r["j_nominal"], r["j_best"], r["rms_nominal_N"], r["rms_best_N"], *(np.array(r["tibial_uv"]) * 1e3),
                *(np.array(r["femoral_uv"]) * 1e3)] if r["ok"] else ["nan"] * 8
        out.append([str(r["seed"]), "1" if r["ok"] else "0", *vals, r["seconds"], r["message"].replace(",", ";")])
    return csv_text(header, out)


def _plot(rows, nominal) -> bytes:
    from planner.app import report

    plt = report.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, which, key in ((axes[0], 0, "tibial_uv"), (axes[1], 1, "femoral_uv")):
        pic = nominal.regions[which]
        ax.plot(*(pic.outline_uv * 1e3).T, "k-", lw=1.2, label="allowed region")
        for k, ex in enumerate(pic.exclusions_uv):
            ax.plot(*(ex * 1e3).T, "r--", lw=1.2, label="excluded area" if k == 0 else None)
        pts = np.array([r[key] for r in rows if r["ok"]]) * 1e3
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], s=6, alpha=0.4, label="re-optimised plans")
        ax.plot(*((nominal.tibial_uv, nominal.femoral_uv)[which] * 1e3), "w*", ms=16, mec="k", label="nominal plan")
        ax.set_aspect("equal")
        ax.set_xlabel("u [mm]")
        ax.set_ylabel("v [mm]")
        ax.set_title(("tibial", "femoral")[which] + " region")
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"plans re-optimised in {sum(r['ok'] for r in rows)} perturbed knees")
    return report.figure_png(fig)


def _body(args) -> int:
    import warnings

    cfg = {k: v for k, v in (("case", args.case), ("samples", args.samples), ("sigma_mm", args.sigma_mm),
                             ("scheduler", args.scheduler), ("workers", args.workers), ("out", args.out)) if v is not None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run(cfg, args.config, progress=not args.json and sys.stderr.isatty())
    s = res["summary"]
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(f"{s['samples']} perturbed knees (sigma {s['sigma_mm']} mm), {s['failed']} failed; "
              f"{s['seconds']:.1f} s ({s['seconds_per_sample']:.3f} s per sample, {s['cpu_seconds_per_sample']:.3f} s of one worker)")
        for key in ("nominal_rms_force_error_N", "replanned_rms_force_error_N", "nominal_minus_replanned_N"):
            print(f"  {key}: " + ", ".join(f"{q} {v:.2f}" for q, v in s[key].items()))
        print("  re-optimised plan moves [mm]: tibial " + ", ".join(f"{q} {v:.2f}" for q, v in s["replanned_shift_mm"]["tibial"].items())
              + "; femoral " + ", ".join(f"{q} {v:.2f}" for q, v in s["replanned_shift_mm"]["femoral"].items()))
        print("  P(nominal within x N of the re-optimised plan): "
              + ", ".join(f"{x} N: {p:.0%}" for x, p in s["probability_nominal_within_N"].items()))
    announce(res.get("written"))
    return 0


def main(argv=None) -> int:
    parser = study_parser("sensitivity", __doc__, "samples.csv, summary.json and replanned.png", case=True)
    parser.add_argument("--samples", type=int, default=None, help="perturbed knees (default 1000)")
    parser.add_argument("--sigma-mm", type=float, default=None, help="SD of every point, each coordinate [mm] (default 1.5)")
    parser.add_argument("--scheduler", default=None, help="local (default), none, or a Dask scheduler address")
    parser.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster (default 2)")
    return study_main(parser, _body, argv)
