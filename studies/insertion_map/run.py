"""Insertion-site map over whole regions (native mode), at a million evaluations and more.

The work is cut into independent units -- a block of tibial grid points against every
femoral grid point -- each a pure function of plain numpy data (:func:`evaluate_unit`), so the
units run serially, on a local Dask cluster or on an existing one (:mod:`studies.scheduling`),
unchanged in every case.

    python -m studies.insertion_map [CASE.toml] [--points N] [--scheduler local|none|ADDRESS] [--workers N]
                                    [--out DIR] [--json]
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


def model_data(model) -> dict:
    """What a work unit needs: the native batch evaluator (numpy arrays only), the objective's data and
    the clinical limits of a pair (roof, shortening) -- all picklable and small."""
    return {"batch": model.batch, "reference": model.reference, "weights": model.weights,
            "objective": model.problem.objective, "limits": model.limits}


def unit(shared: dict, t_block: np.ndarray):
    """One work unit: a block of tibial points against every femoral point (see :func:`evaluate_unit`)."""
    return evaluate_unit(shared["data"], t_block, shared["f_all"])


def evaluate_unit(data: dict, t_block: np.ndarray, f_all: np.ndarray):
    """Deviation of every pair (t in the block, f in f_all), computed as the planner computes it;
    returns per-t best (J, f index) and per-f best J over the block."""
    from planner.planning.objective import deviation_values

    nt, nf = len(t_block), len(f_all)
    t, f = np.repeat(t_block, nf, axis=0), np.tile(f_all, (nt, 1))
    force, length, lfix = data["batch"].evaluate(t, f)
    dl = length - lfix[:, None]
    j = deviation_values(force, dl, lfix, data["weights"], data["reference"], data["objective"])
    for broken in data["limits"].violations(t, f, dl).values():  # a pair that breaks a clinical limit is infeasible
        j = np.where(broken, np.inf, j)
    j = j.reshape(nt, nf)
    return j.min(axis=1), j.argmin(axis=1), j.min(axis=0)


def _progress(items, total, enabled):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc="insertion map", unit="block", leave=False)


def run(config: dict | None = None, config_file: str | None = None, progress: bool = False) -> dict:
    """Best-partner deviation maps of both regions of a case (native mode); a progress bar if asked."""
    from planner.app import report
    from planner.app.case import load_case
    from planner.planning.model import PlanModel

    cfg = load_config(HERE / "config.toml", config, config_file)
    for key, cap in (("points_per_region", 100_000), ("block", 100_000), ("workers", 256)):
        positive_int(cfg, key, cap)
    if not isinstance(cfg["scheduler"], str) or not cfg["scheduler"]:
        raise StudyError(f"config 'scheduler' must be \"local\", \"none\" or a scheduler address (got {cfg['scheduler']!r})")
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    case = load_case(cfg["case"] or None)
    if case.problem.mode != "native":
        raise StudyError(f"{case.path}: the insertion map runs in native mode (the case says {case.problem.mode!r})")
    model = PlanModel(case.problem)
    rt, rf = case.problem.tibial_region, case.problem.femoral_region
    from planner.planning.multistart import aperture_grid

    uv_t, uv_f = (aperture_grid(replace(case.problem, screening_points=int(cfg["points_per_region"])), w, r)
                  for w, r in (("tibial", rt), ("femoral", rf)))  # with tunnels: the centres whose tunnel fits
    t_all, f_all = rt.plane.to_bone(uv_t), rf.plane.to_bone(uv_f)
    data = model_data(model)
    blocks = [t_all[i:i + int(cfg["block"])] for i in range(0, len(t_all), int(cfg["block"]))]
    with client_for(cfg["scheduler"], int(cfg["workers"]) if cfg["scheduler"] == "local" else None) as client:
        t0 = time.perf_counter()
        parts = map_units(unit, {"data": data, "f_all": f_all}, blocks, client, progress, "insertion map")
        elapsed = time.perf_counter() - t0
    best_t = np.concatenate([p[0] for p in parts])
    partner = np.concatenate([p[1] for p in parts])
    best_f = np.min(np.array([p[2] for p in parts]), axis=0)
    n_pairs = len(t_all) * len(f_all)
    k = int(np.argmin(best_t))
    res = {"pairs": n_pairs, "seconds": elapsed, "pairs_per_s": n_pairs / elapsed,
           "best_deviation": float(best_t[k]), "best_tibial_mm": (t_all[k] * 1e3).tolist(),
           "best_femoral_mm": (f_all[partner[k]] * 1e3).tolist(),
           "uv_t": uv_t, "uv_f": uv_f, "best_t": best_t, "best_f": best_f}
    rows = [["tibial", *(uv_t[i] * 1e3), best_t[i], *(uv_f[partner[i]] * 1e3)] for i in range(len(uv_t))]
    rows += [["femoral", *(uv_f[i] * 1e3), best_f[i], "", ""] for i in range(len(uv_f))]
    files = {  # one tidy table: a row per grid point of either region
        "insertion_map.csv": report.csv_text(["bone", "u_mm", "v_mm", "best_deviation", "partner_u_mm", "partner_v_mm"], rows),
        "maps.png": _plot(res, rt, rf),
    }
    if cfg.get("out"):
        res["written"] = report.write_outputs(cfg["out"], files, "out")
    return res


def _plot(res, rt, rf) -> bytes:
    from planner.app import report

    plt = report.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for ax, uv, best, title in ((axes[0], res["uv_t"], res["best_t"], "tibial region"),
                                (axes[1], res["uv_f"], res["best_f"], "femoral region")):
        sc = ax.scatter(uv[:, 0] * 1e3, uv[:, 1] * 1e3, c=np.log10(np.where(np.isfinite(best), best, np.nan)), s=4,
                        cmap="viridis")  # blank: no partner keeps the clinical limits
        fig.colorbar(sc, ax=ax, label="log10 J, best partner")
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("u [mm]")
        ax.set_ylabel("v [mm]")
    fig.suptitle(f"insertion-site map: {res['pairs']:,} pairs")
    return report.figure_png(fig)


def _body(args) -> int:
    import warnings

    cfg = {k: v for k, v in (("case", args.case), ("points_per_region", args.points), ("workers", args.workers),
                             ("out", args.out), ("scheduler", args.scheduler)) if v is not None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run(cfg, args.config, progress=not args.json and sys.stderr.isatty())
    if args.json:
        keys = ("pairs", "seconds", "pairs_per_s", "best_deviation", "best_tibial_mm", "best_femoral_mm")
        print(json.dumps({k: res[k] for k in keys}, indent=2))
    else:
        print(f"{res['pairs']:,} pairs in {res['seconds']:.2f} s ({res['pairs_per_s']:,.0f} pairs/s); best J "
              f"{res['best_deviation']:.4g} at tibial {np.round(res['best_tibial_mm'], 2).tolist()} mm, "
              f"femoral {np.round(res['best_femoral_mm'], 2).tolist()} mm")
    announce(res.get("written"))
    return 0


def main(argv=None) -> int:
    parser = study_parser("insertion_map", __doc__, "the maps (CSV, PNG)", case=True)
    parser.add_argument("--points", type=int, default=None, help="grid points per region (default 1000: 1M pairs)")
    parser.add_argument("--scheduler", default=None, help="local (a LocalCluster, the default), none (serial), "
                                                          "or the address of a running Dask scheduler")
    parser.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster (default 2)")
    return study_main(parser, _body, argv)
