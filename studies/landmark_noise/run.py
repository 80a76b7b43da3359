"""The plan's recommendation under landmark noise (issue: plans robust to landmark error).

For each case and seed, the input is made noisy and planned again, as a user would plan a second
reading of the same knee:

* ``demo``: the bundled demo case with every insertion and contact point of its knee moved by
  N(0, noise) per coordinate (:func:`planner.planning.uncertainty.perturbed_knee`); positions are
  compared in the knee file's frame (the bone frames);
* ``example_patient``: the synthetic example's markups with every landmark moved by N(0, noise) per
  coordinate, the knee rebuilt by ``aclplan knee build`` and the case planned; positions are compared
  in the scan's coordinates (where the surgeon drills), so the rebuilt frames' own movement counts.

Reported per case: how far the recommended tibial and femoral insertions move from the noise-free
plan's (median, 95th percentile, largest), the same for the point optimum, and each plan's expected
RMS force error under its own landmark uncertainty at the recommendation and at the point optimum.

    python -m studies.landmark_noise [--config FILE] [--out DIR] [--json]
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..common import StudyError, load_config, main as study_main, parser as study_parser, positive_int, report_body

HERE = Path(__file__).parent
CASES = ("demo", "example_patient")
BLOCK = 20  # inputs per block for the blocks' 95th percentiles (the target speaks of >= 20)


def _positions(plan, scan=None):
    """(recommended tibial, femoral, optimum tibial, femoral) [mm], file frame or scan coordinates."""
    o = plan.point_optimum
    pts = [plan.tibial_insertion_tibia, plan.femoral_insertion_femur, o["tibial_insertion_tibia"], o["femoral_insertion_femur"]]
    if scan is not None:
        from planner.app.plan_markups import to_scan

        return [to_scan(scan, p)[0] * 1e3 for p in pts]  # LPS metres -> mm
    return [np.asarray(p) * 1e3 for p in pts]


def _demo_plans(seeds, noise):
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan
    from planner.planning.uncertainty import perturbed_knee

    base = load_case().problem
    for s in range(seeds + 1):
        prob = base if s == 0 else replace(base, knee=perturbed_knee(base.knee, noise, 1000 + s))
        yield solve_plan(prob), None


def _patient_plans(seeds, noise):
    from planner.app.case import load_case
    from planner.app.cli import main as cli
    from planner.planning.multistart import solve_plan
    from studies.example_patient.make import make

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        make(folder)
        doc0 = json.loads((folder / "patient.mrk.json").read_text())
        for s in range(seeds + 1):
            doc, rng = json.loads(json.dumps(doc0)), np.random.default_rng(s)
            for m in doc["markups"]:
                if m["type"] == "Fiducial":
                    for c in m["controlPoints"]:
                        c["position"] = (np.array(c["position"]) + (rng.normal(0.0, noise * 1e3, 3) if s else 0.0)).tolist()
            (folder / "patient.mrk.json").write_text(json.dumps(doc))
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                if cli(["knee", "build", str(folder / "patient.mrk.json"), "--out", str(folder / "patient.toml")]) != 0:
                    raise StudyError(f"example_patient seed {s}: the noisy markups do not build a knee")
            case = load_case(folder / "case.toml")
            yield solve_plan(case.problem), case.problem.knee.scan


def _stats(d) -> dict:
    d = np.asarray(d)
    return {"median": float(np.median(d)), "p95": float(np.percentile(d, 95)), "max": float(np.max(d))}


def block_p95(d, block=BLOCK) -> list:
    """The 95th percentile of each whole block of ``block`` values in order (none unless there are two blocks)."""
    n = len(d) // block
    return [float(np.percentile(d[i * block:(i + 1) * block], 95)) for i in range(n)] if n >= 2 else []


def _case(name, seeds, noise) -> dict:
    plans = _demo_plans if name == "demo" else _patient_plans
    rows, ref = [], None
    for plan, scan in plans(seeds, noise):
        pos = _positions(plan, scan)
        e = plan.zone.get("expected") or {}
        row = {"acceptable": plan.acceptable, "expected_recommended_rms_N": e.get("recommended_rms"),
               "expected_optimum_rms_N": e.get("optimum_rms"), "rms_N": plan.zone.get("recommended_rms")}
        if ref is None:
            ref = pos
        else:
            row.update({k: float(np.linalg.norm(pos[i] - ref[i])) for i, k in enumerate(
                ("recommended_tibial_mm", "recommended_femoral_mm", "optimum_tibial_mm", "optimum_femoral_mm"))})
        rows.append(row)
    moved = rows[1:]
    out = {"seeds": seeds, "noise_mm": noise * 1e3, "frame": "knee file frame" if name == "demo" else "scan (LPS mm)",
           "rows": rows, "noise_free_acceptable": rows[0]["acceptable"]}
    for k in ("recommended_tibial_mm", "recommended_femoral_mm", "optimum_tibial_mm", "optimum_femoral_mm"):
        out[k] = _stats([r[k] for r in moved])
        out[k]["p95_blocks"] = block_p95([r[k] for r in moved])
    gain = [r["expected_optimum_rms_N"] - r["expected_recommended_rms_N"] for r in rows
            if r["expected_optimum_rms_N"] is not None and r["expected_recommended_rms_N"] is not None]
    out["expected_gain_N"] = {"mean": float(np.mean(gain)), "min": float(np.min(gain)), "plans": len(gain)} if gain else None
    return out


def run(config: dict | None = None, config_file: str | None = None) -> dict:
    from planner.app import report

    cfg = load_config(HERE / "config.toml", config, config_file)
    positive_int(cfg, "seeds", 1000)
    if not isinstance(cfg["noise_mm"], (int, float)) or not 0 < cfg["noise_mm"] <= 5:
        raise StudyError(f"config 'noise_mm' must lie in (0, 5] mm (got {cfg['noise_mm']!r})")
    bad = [c for c in cfg["cases"] if c not in CASES]
    if bad or not cfg["cases"]:
        raise StudyError(f"config 'cases': each of {', '.join(CASES)} (got {cfg['cases']!r})")
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    res = {"target_mm": cfg["target_mm"], "cases": {c: _case(c, int(cfg["seeds"]), cfg["noise_mm"] * 1e-3) for c in cfg["cases"]}}
    files = {"landmark_noise.json": report.json_text(res), "landmark_noise.txt": table(res)}
    if cfg.get("out"):
        res["written"] = report.write_outputs(cfg["out"], files, "out")
    return res


def table(res) -> str:
    lines = []
    for name, c in res["cases"].items():
        lines.append(f"{name}: {c['seeds']} noisy inputs ({c['noise_mm']:g} mm SD per coordinate), distances from the "
                     f"noise-free plan's insertions in the {c['frame']} [mm]: median / 95th percentile / largest")
        for who in ("recommended", "optimum"):
            lines.append(f"  {who:12s} tibial {_s(c[who + '_tibial_mm'])}   femoral {_s(c[who + '_femoral_mm'])}")
        blocks = c["recommended_tibial_mm"].get("p95_blocks")
        if blocks:
            lines.append(f"  recommended, 95th percentile of each block of {BLOCK} inputs: tibial "
                         f"{' / '.join(f'{b:.2f}' for b in blocks)}   femoral "
                         f"{' / '.join(f'{b:.2f}' for b in c['recommended_femoral_mm']['p95_blocks'])}")
        g = c["expected_gain_N"]
        if g:
            lines.append(f"  expected RMS force error under landmark error: the recommendation is {g['mean']:.2f} N lower on "
                         f"average than the point optimum's (at least {g['min']:.2f} N lower) over {g['plans']} plans")
        p95 = max(c["recommended_tibial_mm"]["p95"], c["recommended_femoral_mm"]["p95"])
        over = sum(max(a, b) > res["target_mm"] for a, b in zip(c["recommended_tibial_mm"].get("p95_blocks", []),
                                                             c["recommended_femoral_mm"].get("p95_blocks", [])))
        lines.append(f"  target: 95th percentile <= {res['target_mm']:g} mm: {'met' if p95 <= res['target_mm'] else 'NOT met'} "
                     f"({p95:.2f} mm)" + (f"; not in {over} of {len(blocks)} blocks of {BLOCK}" if blocks and over else ""))
    return "\n".join(lines)


def _s(d):
    return f"{d['median']:.2f} / {d['p95']:.2f} / {d['max']:.2f}"


def _body(args) -> int:
    return report_body(args, run, lambda r: {k: v for k, v in r.items() if k != "written"}, table)


def main(argv=None) -> int:
    parser = study_parser("landmark_noise", __doc__, "landmark_noise.json and landmark_noise.txt")
    return study_main(parser, _body, argv)
