"""Part A for the compliant knee: rigid and compliant side by side against the experiment.

Fitted: the reference strains, to the KSSTA 2020 intact ATT under 90 N at the angles in
laxity.toml [calibration].  Predicted (not fitted): ATT under 110 N against Sakane et al. 1997's
read-offs, the ACL force against the derived band, and the ACL-deficient ATT (KSSTA 2020's
ACL-cut column).  Also the sensitivity of ACL force and ATT to the load point (+-10 mm along
each tibial axis) for both models.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from planner.model.calibration import LaxityPoint, calibrate
from planner.model.compliant import CompliantKnee
from planner.model.drawer import drawer
from planner.model.mechanism import DrawerLoad
from planner.model.simulate import simulate

HERE = Path(__file__).parent


def laxity_data() -> dict:
    return tomllib.loads((HERE / "laxity.toml").read_text())


def _att(knee, degs, load, remove=(), point=None):
    sim = drawer(CompliantKnee(knee, remove), np.radians(degs), [load], point)
    acl = sim.ligament_forces.get("ACL", np.full((len(degs), 1), np.nan))[:, 0]
    return sim.att[:, 0], acl, sim.status


def calibrated(knee, lax):
    cal = lax["calibration"]
    data = lax[cal["dataset"]]
    pts = [LaxityPoint(math.radians(d), data["load_N"], np.interp(d, data["flexion_deg"], data["intact_mm"]) * 1e-3)
           for d in cal["flexion_deg"]]
    from anatomy import AclplanError

    try:
        return calibrate(knee, pts)
    except AclplanError as exc:  # a knee the compliant model cannot fit: reported, not hidden
        return exc


def sensitivity(knee, degs, load, step=0.01):
    """ACL force (rigid, compliant) and ATT (compliant) with the load point moved +-step along x, y, z."""
    rows = []
    for axis, name in enumerate("xyz"):
        for sign in (-1.0, 1.0):
            point = np.zeros(3)
            point[axis] = sign * step
            rigid = simulate(knee, np.radians(degs), DrawerLoad(force=load, point_tibia=tuple(point))).force("ACL")
            att, acl, _ = _att(knee, degs, load, point=point)
            rows.append((f"{'+' if sign > 0 else '-'}{step * 1e3:g} mm {name}", rigid, acl, att))
    return rows


def run_compliant(knee, exp, lax) -> dict:
    degs = exp["flexion_deg"]
    out = {"rigid_acl": simulate(knee, np.radians(degs), DrawerLoad(force=float(exp["load_N"]))).force("ACL")}
    out["default_att"], out["default_acl"], out["default_status"] = _att(knee, degs, float(exp["load_N"]))
    cal = calibrated(knee, lax)
    out["calibration"] = cal
    if not isinstance(cal, Exception) and cal.success and np.all(np.isfinite(cal.model_att)):
        k = cal.knee
        out["cal_att"], out["cal_acl"], out["cal_status"] = _att(k, degs, float(exp["load_N"]))
        d = lax[lax["calibration"]["dataset"]]
        out["cut_degs"] = np.array(d["flexion_deg"])
        out["cal_att_90"], _, _ = _att(k, d["flexion_deg"], d["load_N"])
        out["cal_cut_90"], _, _ = _att(k, d["flexion_deg"], d["load_N"], ("ACL",))
    out["sensitivity"] = sensitivity(knee, [0.0, 30.0, 90.0], float(exp["load_N"]))
    return out


def _f(v, fmt="{:.1f}"):
    return "-" if v is None or not np.isfinite(v) else fmt.format(v)


def table(results, exp, lax) -> str:
    lines = ["Compliant knee (elastic fibres, unilateral contacts) vs rigid, 110 N drawer.  FITTED: reference strains "
             "to KSSTA 2020 intact ATT (90 N) at " + ", ".join(f"{d:g}" for d in lax["calibration"]["flexion_deg"])
             + " deg.  PREDICTED: everything below.", ""]
    for name, r in results.items():
        c = r["compliant"]
        lines.append(f"{name}: ACL force [N] (band) and ATT [mm] (Sakane read-off); compliant default | calibrated")
        lines.append("  flexion   band        rigid ACL  compl. ACL  calib. ACL   ATT exp  compl. ATT  calib. ATT")
        for i, deg in enumerate(exp["flexion_deg"]):
            lines.append(f"  {deg:5.0f}   {exp['acl_band_low_N'][i]:3.0f}-{exp['acl_band_high_N'][i]:<3.0f}   {_f(c['rigid_acl'][i]):>9}  "
                         f"{_f(c['default_acl'][i]):>10}  {_f(c.get('cal_acl', [np.nan] * 5)[i]):>10}   "
                         f"{exp['anterior_translation_mm'][i]:7.1f}  {_f(c['default_att'][i] * 1e3, '{:.2f}'):>10}  "
                         f"{_f(c.get('cal_att', [np.nan] * 5)[i] * 1e3, '{:.2f}'):>10}")
        failed = sorted({row[0][:90] for row in c["default_status"] if row[0] != "ok"})
        if failed:
            lines.append("  default compliant knee failed at some angles: " + "; ".join(failed))
        cal = c["calibration"]
        if isinstance(cal, Exception) or not cal.success:
            lines.append(f"  calibration failed: {cal if isinstance(cal, Exception) else cal.failure() or cal.status}")
        elif not np.all(np.isfinite(cal.model_att)):
            bad = [f"{math.degrees(p.flexion):g}" for p, a in zip(cal.points, cal.model_att) if not np.isfinite(a)]
            lines.append(f"  calibration: IPOPT {cal.status}, but the fitted knee is not held by the forward model at "
                         f"{', '.join(bad)} deg (its fibres relax until the tibia slides): no calibrated figures")
        else:
            i30 = int(np.argmin(np.abs(c["cut_degs"] - 30.0)))
            d = lax[lax["calibration"]["dataset"]]
            lines.append(f"  ACL-deficient increase of ATT at 30 deg, 90 N: model {1e3 * (c['cal_cut_90'][i30] - c['cal_att_90'][i30]):.1f} mm, "
                         f"KSSTA 2020 {d['acl_cut_mm'][i30] - d['intact_mm'][i30]:.1f} mm (predicted, not fitted)")
        lines.append("  load-point sensitivity at 0/30/90 deg (ACL force rigid | compliant; ATT compliant):")
        for label, rigid, acl, att in c["sensitivity"]:
            lines.append(f"    {label:>9}: rigid {' '.join(_f(v) for v in rigid):>20} | compliant {' '.join(_f(v) for v in acl):>20}"
                         f" | ATT {' '.join(_f(v * 1e3, '{:.2f}') for v in att)}")
        lines.append("")
    return "\n".join(lines)


def plot(results, exp) -> bytes:
    from planner.app import report

    plt = report.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    degs = exp["flexion_deg"]
    axes[0].fill_between(degs, exp["acl_band_low_N"], exp["acl_band_high_N"], color="0.85", label="ACL band (derived)")
    axes[1].plot(degs, exp["anterior_translation_mm"], "ks--", label="Sakane 1997 (read-off)")
    for k, (name, r) in enumerate(results.items()):
        c = r["compliant"]
        axes[0].plot(degs, c["rigid_acl"], ":", color=f"C{k}", label=f"{name} rigid")
        axes[0].plot(degs, c["default_acl"], "o-", color=f"C{k}", label=f"{name} compliant")
        axes[1].plot(degs, c["default_att"] * 1e3, "o-", color=f"C{k}", label=f"{name} compliant")
        if "cal_acl" in c:
            axes[0].plot(degs, c["cal_acl"], "^--", color=f"C{k}", label=f"{name} calibrated")
            axes[1].plot(degs, c["cal_att"] * 1e3, "^--", color=f"C{k}", label=f"{name} calibrated")
    axes[0].set_ylabel("ACL force [N]")
    axes[1].set_ylabel("anterior tibial translation [mm]")
    for ax in axes:
        ax.set_xlabel("flexion [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"rigid vs compliant knee under {exp['load_N']:g} N anterior drawer")
    return report.figure_png(fig)
