"""The three graft models side by side: where each puts the tunnels, and how each plan performs in
the compliant knee -- the table a reviewer asks for first.

For every case (default: the bundled compliant demo on the measured lenhart2015, the same case on sancisi2017,
and the demo on feikes2003) the plan of each mode -- native (intact motion, the original method), reconstructed (an inextensible
graft as the fifth constraint), compliant (the graft a spring fixed with a pretension in the
compliant knee) -- and then every plan evaluated by the exact path in the case's compliant knee
(the graft of the case's stiffness and pretension, fixed at its fixation angle): graft force
against the intact compliant knee's ACL force, and ATT against its ATT.  A mode or an evaluation
that fails is reported with its reason.

    python -m studies.three_modes [--config FILE] [--out DIR] [--json]
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from anatomy import AclplanError

from ..common import report_body, StudyError, check_modes, load_config, main as study_main, parser as study_parser

HERE = Path(__file__).parent


def case_path(name: str) -> Path:
    from planner.app.case import demo_case_path

    bundled = demo_case_path().parent / f"{name}.toml"
    path = bundled if bundled.is_file() else Path(name)
    if not path.is_file():
        raise StudyError(f"config 'cases': {name}: neither a bundled case nor a case file")
    return path


def _plan_row(plan, knee) -> dict:
    from planner.graft.exact import native_insertions

    t_nat, f_nat = (knee.to_file_frame(x) for x in native_insertions(knee))
    return {"success": plan.success, "deviation_own_mode": plan.deviation,
            "tibial_insertion_tibia_mm": np.round(plan.tibial_insertion_tibia * 1e3, 3).tolist(),
            "femoral_insertion_femur_mm": np.round(plan.femoral_insertion_femur * 1e3, 3).tolist(),
            "tibial_shift_from_native_mm": float(np.linalg.norm(plan.tibial_insertion_tibia - t_nat) * 1e3),
            "femoral_shift_from_native_mm": float(np.linalg.norm(plan.femoral_insertion_femur - f_nat) * 1e3),
            "clinical": plan.clinical}


def in_compliant_knee(evaluator, model, plan) -> dict:
    """The plan's graft by the exact path in the compliant knee, against the intact compliant knee."""
    knee = model.problem.knee
    t, f = knee.from_file_frame(plan.tibial_insertion_tibia), knee.from_file_frame(plan.femoral_insertion_femur)
    m = plan.graft_mechanics  # a compliant plan's own graft (its pretension and fixation, if the optimiser chose them)
    res, why = evaluator.exact(t, f, m.get("pretension"), m.get("fixation"))
    if res is None:
        return {"ok": False, "message": why}
    n = len(res.graft_force)
    j = float(model.objective(res.graft_force[None], np.zeros((1, n)), np.ones(1), res.att[None])[0])
    return {"ok": True, "deviation": j if math.isfinite(j) else None,
            "rms_force_difference_N": float(np.sqrt(np.mean((res.graft_force - res.intact_acl_force) ** 2))),
            "rms_att_difference_mm": float(np.sqrt(np.mean((res.att - res.intact_att) ** 2)) * 1e3),
            "graft_force_N": res.graft_force.tolist(), "att_mm": (res.att * 1e3).tolist(),
            "intact_acl_force_N": res.intact_acl_force.tolist(), "intact_att_mm": (res.intact_att * 1e3).tolist()}


def _compliant_model(path):
    """The case's compliant-mode model (its evaluator and objective), or the reason there is none."""
    from planner.app.case import load_case
    from planner.planning.model import PlanModel

    try:
        return PlanModel(load_case(path, "compliant").problem), None
    except AclplanError as exc:
        return None, str(exc)


def run_case(path: Path, modes) -> dict:
    from planner.app.case import load_case
    from planner.planning.multistart import solve_plan

    out = {"case": str(path.name), "modes": {}}
    cmodel, why = _compliant_model(path)
    for mode in modes:
        try:
            case = load_case(path, mode)
            plan = solve_plan(case.problem)
        except AclplanError as exc:
            out["modes"][mode] = {"success": False, "message": str(exc)}
            continue
        row = _plan_row(plan, case.problem.knee)
        row["in_compliant_knee"] = (in_compliant_knee(cmodel.compliant, cmodel, plan) if cmodel is not None
                                    else {"ok": False, "message": why})
        out["modes"][mode] = row
        out["knee"] = plan.knee
        out.setdefault("flexion_deg", np.degrees(plan.flexion).round(9).tolist())
    return out


def run(config: dict | None = None, config_file: str | None = None) -> dict:
    from planner.app import report

    cfg = load_config(HERE / "config.toml", config, config_file)
    check_modes(cfg["modes"])
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    res = {"cases": [run_case(case_path(c), cfg["modes"]) for c in cfg["cases"]], "modes": list(cfg["modes"])}
    files = {"three_modes.json": report.json_text(res), "three_modes.txt": table(res), "three_modes.png": plot(res)}
    if cfg.get("out"):
        res["written"] = report.write_outputs(cfg["out"], files, "out")
    return res


def _fmt(v, spec):
    return "n/a" if v is None else format(v, spec)


def table(res) -> str:
    lines = ["Three graft models: the plan of each, and each plan in the compliant knee (exact path; graft of the "
             "case's stiffness and pretension; against the intact compliant knee)"]
    for c in res["cases"]:
        lines += ["", f"case {c['case']} (knee {c.get('knee', '?')})",
                  f"{'mode':>14} {'J own':>9} {'tibial mm':>24} {'shift':>6} {'femoral mm':>24} {'shift':>6} "
                  f"{'J compl.':>9} {'dF RMS N':>9} {'dATT RMS mm':>11}"]
        for mode, r in c["modes"].items():
            if not r.get("success", False) and "tibial_insertion_tibia_mm" not in r:
                lines.append(f"{mode:>14} FAILED: {r['message']}")
                continue
            k = r["in_compliant_knee"]
            tail = (f"{_fmt(k['deviation'], '9.4g')} {k['rms_force_difference_N']:9.2f} {k['rms_att_difference_mm']:11.2f}"
                    if k["ok"] else f"in the compliant knee FAILED: {k['message']}")
            t, f = r["tibial_insertion_tibia_mm"], r["femoral_insertion_femur_mm"]
            lines.append(f"{mode:>14} {r['deviation_own_mode']:9.4g} {str(np.round(t, 1).tolist()):>24} "
                         f"{r['tibial_shift_from_native_mm']:6.2f} {str(np.round(f, 1).tolist()):>24} "
                         f"{r['femoral_shift_from_native_mm']:6.2f} {tail}")
    return "\n".join(lines)


def plot(res) -> bytes:
    from planner.app import report

    plt = report.pyplot()
    cases = [c for c in res["cases"] if any(r.get("in_compliant_knee", {}).get("ok") for r in c["modes"].values())]
    fig, axes = plt.subplots(max(len(cases), 1), 2, figsize=(12, 4.5 * max(len(cases), 1)), squeeze=False)
    for row, c in zip(axes, cases):
        degs, intact = c["flexion_deg"], None
        for i, (mode, r) in enumerate(c["modes"].items()):
            k = r.get("in_compliant_knee", {})
            if not k.get("ok"):
                continue
            intact = k
            row[0].plot(degs, k["graft_force_N"], "o-", ms=3, color=f"C{i}", label=f"{mode} plan")
            row[1].plot(degs, k["att_mm"], "o-", ms=3, color=f"C{i}", label=f"{mode} plan")
        row[0].plot(degs, intact["intact_acl_force_N"], "k-", lw=2, label="intact ACL (compliant knee)")
        row[1].plot(degs, intact["intact_att_mm"], "k-", lw=2, label="intact knee")
        for ax, ylab in zip(row, ("graft force in the compliant knee [N]", "ATT under the drawer [mm]")):
            ax.set_xlabel("flexion [deg]")
            ax.set_ylabel(ylab)
            ax.set_title(f"{c['case']} ({c['knee']}): each mode's plan in the compliant knee")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="best")
    return report.figure_png(fig)


def _body(args) -> int:
    return report_body(args, run, lambda r: {k: v for k, v in r.items() if k != "written"}, table)


def main(argv=None) -> int:
    parser = study_parser("three_modes", __doc__, "three_modes.json, three_modes.txt and three_modes.png")
    return study_main(parser, _body, argv)
