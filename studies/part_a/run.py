"""Part A: forces in every element across flexion under the 110 N drawer, and the ACL force
against the robotic experiment (Sakane et al. 1997), for both bundled knees.

    python -m studies.part_a [--config FILE] [--out DIR] [--json]
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from anatomy import Ligament, load_knee
from planner.app import report, simulate_report
from planner.model.convex import MinimumEnergyStatics
from planner.model.kinematics import KneeMotion
from planner.model.mechanism import DrawerLoad
from planner.model.simulate import simulate

from planner.app.report import announce

from ..common import StudyError, parser as study_parser, load_config, main as study_main

HERE = Path(__file__).parent


def load_experiment(name: str = "sakane1997_anterior_drawer.toml") -> dict:
    path = Path(name) if Path(name).is_absolute() else HERE / name
    data = tomllib.loads(path.read_text())
    return {k: (np.array(v) if isinstance(v, list) else v) for k, v in data.items()}


def bundle_elements(knee, bundles: dict):
    """The knee's elements with the ACL split into AM and PL fibres (offsets in the footprint planes)."""
    acl = knee.element("ACL")
    fp_t, fp_f = knee.footprints["tibial"], knee.footprints["femoral"]
    v_t, v_f = np.cross(fp_t.normal, fp_t.axis_long), np.cross(fp_f.normal, fp_f.axis_long)
    off = {k: np.array(v) * 1e-3 for k, v in bundles["offsets_mm"].items()}

    def fibre(name, key):
        t = acl.tibia + off[f"{key}_tibial"][0] * fp_t.axis_long + off[f"{key}_tibial"][1] * v_t
        f = acl.femur + off[f"{key}_femoral"][0] * fp_f.axis_long + off[f"{key}_femoral"][1] * v_f
        return Ligament(name, f, t, float(np.linalg.norm(f - t)))

    return (fibre("AM", "am"), fibre("PL", "pl")) + tuple(e for e in knee.elements if e.name != "ACL")


def bundle_split(knee, motion, flexion_deg, bundles, load):
    """Minimum-energy AM/PL forces at the intact poses: with sign constraints, and without."""
    elements = bundle_elements(knee, bundles)
    k = {e.name: bundles["stiffness"]["ligament" if isinstance(e, Ligament) else "contact"] for e in elements}
    poses = motion.poses(np.radians(flexion_deg))
    out = {}
    for signs in (True, False):
        solver = MinimumEnergyStatics(knee, elements, k, load, pose=poses[0], sign_constraints=signs)
        out["signed" if signs else "unconstrained"] = [solver.solve(p) for p in poses]
    out["n_primary"] = out["signed"][0].n_primary
    return out


def band_error(model, low, high):
    """Signed distance of the model from the band: 0 inside, + above, - below [N]."""
    return np.where(model > high, model - high, np.where(model < low, model - low, 0.0))


def run(config: dict | None = None, config_file: str | None = None) -> dict:
    """Both figures of Part A for the configured knees; writes the files when ``out`` is set."""
    cfg = load_config(HERE / "config.toml", config, config_file)
    if cfg.get("out"):
        report.check_out_dir(cfg["out"], "out")
    exp = load_experiment(cfg["experiment"])
    bundles = tomllib.loads((HERE / cfg.get("bundles", "bundles.toml")).read_text())
    fl = cfg["flexion_deg"]
    if not (isinstance(fl, list) and len(fl) == 3 and all(isinstance(v, (int, float)) for v in fl) and fl[2] > 0
            and fl[1] >= fl[0]):
        raise StudyError(f"config 'flexion_deg' must be [start, stop, step] in degrees, step > 0 (got {fl!r})")
    start, stop, step = fl
    grid = np.arange(start, stop + 1e-9, step)
    load = DrawerLoad(force=float(cfg["load_N"]))
    results = {"experiment": exp, "knees": {}}
    files: dict[str, bytes | str] = {}
    for name in cfg["knees"]:
        knee = load_knee(name)
        sim = simulate(knee, np.radians(grid), load)
        at_exp = simulate(knee, np.radians(exp["flexion_deg"]), load)
        acl = at_exp.force("ACL")
        err = band_error(acl, exp["acl_band_low_N"], exp["acl_band_high_N"])
        split = bundle_split(knee, KneeMotion(knee), exp["flexion_deg"], bundles, load)
        results["knees"][name] = {"sim": sim, "acl_at_experiment": acl, "band_error": err, "bundles": split}
        header, rows = simulate_report.simulation_rows(sim)
        files[f"forces_{name}.csv"] = report.csv_text(header, rows)
        files[f"forces_{name}.png"] = simulate_report.simulation_plot(sim)
    if cfg.get("compliant", True):
        from .compliant import laxity_data, plot as compliant_plot, run_compliant, table as compliant_table

        lax = laxity_data()
        for name, r in results["knees"].items():
            r["compliant"] = run_compliant(load_knee(name), exp, lax)
        results["compliant_table"] = compliant_table(results["knees"], exp, lax)
        files["compliant_vs_experiment.png"] = compliant_plot(results["knees"], exp)
        files["compliant_vs_experiment.txt"] = results["compliant_table"]
    files["acl_vs_experiment.csv"] = _comparison_csv(results)
    files["acl_vs_experiment.png"] = _comparison_plot(results, grid)
    files["bundles_vs_experiment.csv"] = report.csv_text(*_bundle_rows(results))
    results["table"] = comparison_table(results) + "\n\n" + bundle_table(results) + (
        "\n\n" + results["compliant_table"] if "compliant_table" in results else "")
    results["files"] = files
    if cfg.get("out"):
        results["written"] = report.write_outputs(cfg["out"], files, "out")
    return results


def _comparison_rows(results):
    exp = results["experiment"]
    rows = []
    for i, deg in enumerate(exp["flexion_deg"]):
        row = [deg, exp["am_bundle_N"][i], exp["pl_bundle_N"][i], exp["acl_band_low_N"][i], exp["acl_band_high_N"][i]]
        for name, r in results["knees"].items():
            row += [r["acl_at_experiment"][i], r["band_error"][i]]
        rows.append(row)
    header = ["flexion_deg", "AM_N", "PL_N", "band_low_N", "band_high_N"]
    for name in results["knees"]:
        header += [f"{name}_ACL_N", f"{name}_error_N"]
    return header, rows


def _comparison_csv(results) -> str:
    return report.csv_text(*_comparison_rows(results))


def comparison_table(results) -> str:
    header, rows = _comparison_rows(results)
    lines = [f"ACL force under {results['experiment']['load_N']:g} N anterior drawer: model vs "
             "experiment (Sakane et al. 1997; whole-ACL band derived from bundle values)",
             "error = distance of the model from the band (0 inside, + above, - below)", "",
             report.format_table(header, rows)]
    for name, r in results["knees"].items():
        e = r["band_error"]
        lines.append(f"{name}: inside the band at {int(np.sum(e == 0))} of {len(e)} angles; "
                     f"largest miss {e[np.argmax(np.abs(e))]:+.1f} N; RMS miss {np.sqrt(np.mean(e ** 2)):.1f} N")
        fl = sorted({n for i in range(len(r['sim'].flexion)) for n in r["sim"].nonphysical(i)})
        lines.append(f"{name}: elements in a non-physical state somewhere on the grid: {', '.join(fl) or 'none'}")
    return "\n".join(lines)


def _bundle_rows(results):
    exp = results["experiment"]
    header = ["flexion_deg", "AM_exp_N", "PL_exp_N"]
    for name in results["knees"]:
        header += [f"{name}_AM_N", f"{name}_PL_N", f"{name}_status", f"{name}_AM_unconstrained_N", f"{name}_PL_unconstrained_N"]
    rows = []
    for i, deg in enumerate(exp["flexion_deg"]):
        row = [deg, exp["am_bundle_N"][i], exp["pl_bundle_N"][i]]
        for name, r in results["knees"].items():
            sgn, unc = r["bundles"]["signed"][i], r["bundles"]["unconstrained"][i]
            if sgn.feasible:
                row += [sgn.forces[0], sgn.forces[1], "feasible"]
            else:
                row += ["-", "-", sgn.status]
            row += [unc.forces[0], unc.forces[1]] if unc.feasible else ["-", "-"]
        rows.append(row)
    return header, rows


def bundle_table(results) -> str:
    header, rows = _bundle_rows(results)
    n_p = {name: r["bundles"]["n_primary"] for name, r in results["knees"].items()}
    lines = ["AM/PL split by minimum elastic energy (cvxpy + Clarabel), ACL as two assumed bundles "
             f"(studies/part_a/bundles.toml); primary variables left by Davies' method: {n_p}",
             "signed: ligaments in tension and contacts in compression imposed ('infeasible' = the rigid model "
             "cannot carry the load with those signs); unconstrained: signs free", "",
             report.format_table(header, rows)]
    return "\n".join(lines)


def _comparison_plot(results, grid) -> bytes:
    plt = report.pyplot()
    exp = results["experiment"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.fill_between(exp["flexion_deg"], exp["acl_band_low_N"], exp["acl_band_high_N"], color="0.85",
                    label="whole-ACL band (derived)")
    ax.plot(exp["flexion_deg"], exp["am_bundle_N"], "s--", color="0.4", label="AM bundle (exp.)")
    ax.plot(exp["flexion_deg"], exp["pl_bundle_N"], "^--", color="0.6", label="PL bundle (exp.)")
    for name, r in results["knees"].items():
        ax.plot(grid, r["sim"].force("ACL"), "-", lw=2, label=f"model ACL, {name}")
    ax.set_xlabel("flexion [deg]")
    ax.set_ylabel("ACL force [N]")
    ax.set_title(f"ACL force under {exp['load_N']:g} N anterior tibial load")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return report.figure_png(fig)


def summary(results) -> dict:
    """The figures as plain data (for --json and the pinned expectations)."""
    return {"flexion_deg": results["experiment"]["flexion_deg"].tolist(),
            "acl_N": {k: r["acl_at_experiment"].tolist() for k, r in results["knees"].items()},
            "band_error_N": {k: r["band_error"].tolist() for k, r in results["knees"].items()}}


def _body(args) -> int:
    import json
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run({"out": args.out} if args.out is not None else {}, args.config)
    print(json.dumps(summary(res), indent=2) if args.json else res["table"])
    announce(res.get("written"))
    return 0


def main(argv=None) -> int:
    parser = study_parser("part_a", __doc__, "the CSV and PNG files")
    return study_main(parser, _body, argv)
