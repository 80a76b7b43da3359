"""The compliant model on the measured knee lenhart2015, side by side with its peer (OpenSim-JAM's own
simulations on the same knee, peer.toml) and the experiments (Sakane et al. 1997; KSSTA 2020).

Modelling choices, fixed before the comparison (studies/lenhart2015/make_knee.py, anatomy.mesh_fits): the 55
published strands as published; the pCAP over its femoral cylinder (exact shortest path); the MCL strands over
their tibial ellipsoids (the least planar path; its difference from OpenSim's, and what straight lines would
cost, printed where OpenSim is installed); one sphere per
condyle fitted to its distal and posterior subchondral surface plus 1.7 mm of cartilage; a concave medial and a
flat lateral plateau fitted to the cartilage; rigid unilateral contacts; 10 N joint compression along the tibia.

* the peer's anterior drawer at 25 deg (force along the unloaded tibia's x at (0, -100, 0) mm, 0-100 N): the
  tibial origin's displacement along the femur's x, the ACL resultant, the AM / PL strand sums, the internal
  rotation; the ACL-deficient increase at 100 N (a knee without its ACL is "held at rest" within the reconstructed knee's
  10 mm of the intact rigid passive motion, not 6 mm);
* the peer's unloaded passive flexion (ACL strand sums);
* the 110 N drawer at 0-90 deg against Sakane's band and ATT, and 90 N intact / ACL-cut against KSSTA 2020;
* the sensitivity of the 25 deg / 100 N figures to each choice (compression 50 N, a flat medial plateau,
  cartilage 1.3 / 2.2 mm, the load at the tibia-frame origin);
* the rigid version's passive motion against the compliant one's.

Differences are the models', reported as they come out: quasi-static here, against the peer's forward dynamics
with passive muscles, gravity, the patella and elastic mesh contact.

    python -m studies.lenhart2015 [--config FILE] [--out DIR] [--json]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..common import StudyError, load_config, main as study_main, parser as study_parser, report_body

HERE = Path(__file__).parent


def peer() -> dict:
    return tomllib.loads((HERE / "peer.toml").read_text())


def _laxity():
    return tomllib.loads((HERE.parent / "part_a" / "laxity.toml").read_text())["kssta2020"]


def _sakane():
    return tomllib.loads((HERE.parent / "part_a" / "sakane1997_anterior_drawer.toml").read_text())


def _bundle_sums(ck, forces):
    """(AM, PL) strand-force sums of force rows (..., nf)."""
    am = [i for i, f in enumerate(ck.fibres) if f.bundle == "ACLam"]
    pl = [i for i, f in enumerate(ck.fibres) if f.bundle == "ACLpl"]
    return forces[..., am].sum(axis=-1), forces[..., pl].sum(axis=-1)


def peer_drawer(knee, loads=None, remove=(), motion=None) -> dict:
    """The peer's drawer on the compliant knee: 25 deg, its load point, its loads; "held at rest" judged against
    ``motion`` (default: the knee's own rigid passive motion)."""
    from planner.model.compliant import CompliantKnee
    from planner.model.drawer import drawer

    d = peer()["drawer"]
    ck = CompliantKnee(knee, remove)
    sim = drawer(ck, [math.radians(d["flexion_deg"])], d["load_N"] if loads is None else loads,
                 load_point=np.array(d["load_point_mm"]) * 1e-3, motion=motion)
    ok = sim.ok[0]
    am, pl = _bundle_sums(ck, sim.fibre_forces[0])
    return {"ok": ok.tolist(), "status": list(sim.status[0]), "loads": list(sim.loads),
            "tx_mm": sim.q[0, :, 2] * 1e3, "att_mm": (sim.q[0, :, 2] - sim.rest_q[0, 2]) * 1e3,
            "rotation_deg": np.degrees(sim.q[0, :, 1]), "rest_rotation_deg": math.degrees(sim.rest_q[0, 1]),
            "acl_N": sim.ligament_forces.get("ACL", np.full((1, len(ok)), np.nan))[0], "am_N": am, "pl_N": pl,
            "sim": sim}


def passive(knee, degs) -> dict:
    from planner.model.compliant import CompliantKnee
    from planner.model.drawer import drawer

    ck = CompliantKnee(knee)
    sim = drawer(ck, np.radians(degs), [0.0])
    am, pl = _bundle_sums(ck, sim.rest_fibre_forces)
    return {"flexion_deg": list(degs), "am_N": am, "pl_N": pl, "status": [s[0] for s in sim.status],
            "rest_offset_mm": sim.rest_offset[:, 0] * 1e3}


def drawer_at(knee, degs, load, remove=()) -> dict:
    from planner.model.compliant import CompliantKnee
    from planner.model.drawer import drawer

    sim = drawer(CompliantKnee(knee, remove), np.radians(degs), [load])  # cut: drawer.default_hold_distance
    acl = sim.ligament_forces.get("ACL", np.full((len(degs), 1), np.nan))[:, 0]
    return {"att_mm": sim.att[:, 0] * 1e3, "acl_N": acl, "status": [s[0] for s in sim.status]}


def variants(knee) -> dict:
    """The knee with each modelling choice changed (the sensitivity study)."""
    from anatomy import mesh_fits as mf
    from anatomy.meshes import read_stl

    from .make_knee import MESHES, SOURCE

    out = {"joint compression 50 N": replace(knee, compliance=replace(knee.compliance, joint_compression=50.0))}
    fem = read_stl(SOURCE / "meshes" / MESHES["femur"])
    cart = read_stl(SOURCE / "meshes" / MESHES["cartilage"])
    cond = {s: mf.condyle(fem, s) for s in ("medial", "lateral")}
    flat = mf.contact("medial", cond["medial"], mf.plateau(cart, "medial", "plane"))
    out["flat medial plateau"] = replace(knee, contacts=(_contact(flat), knee.contacts[1]))
    for t in (1.3e-3, 2.2e-3):
        cons = tuple(replace(c, radius=c.radius + (t - mf.CARTILAGE)) for c in knee.contacts)
        out[f"cartilage {t * 1e3:g} mm"] = replace(knee, contacts=cons)
    return out


def _contact(table):
    from anatomy.geometry import SphereOnPlane

    n = np.array(table["plane_normal_tibia"], float)
    return SphereOnPlane(table["name"], np.array(table["sphere_centre_femur"]) * 1e-3, np.array(table["plane_point_tibia"]) * 1e-3,
                         n / np.linalg.norm(n), table["radius"] * 1e-3)


def rigid_vs_compliant(knee, degs) -> dict:
    from planner.model.isometric import passive_motion
    from planner.model.kinematics import KneeMotion

    flex = np.radians(degs)
    states = passive_motion(knee, flex)
    poses = KneeMotion(knee).poses(flex)
    return {"flexion_deg": list(degs), "distance_mm": [float(np.linalg.norm(p.p - s.q[2:5]) * 1e3) for p, s in zip(poses, states)],
            "rotation_difference_deg": [float(math.degrees(p.coordinates[1] - s.q[1])) for p, s in zip(poses, states)]}


def straight_line_errors(knee, sims) -> dict | str:
    """Where OpenSim is installed: at the study's states, the ellipsoid-wrapped strands' largest length difference
    from OpenSim's paths, per bundle: ours (``wrapped``) and straight lines' (``straight``) [mm]."""
    import sys

    sys.path.insert(0, str(HERE.parents[1] / "tests"))
    try:
        import opensim_peer
    except ImportError:
        return "the OpenSim peer is not available (tests/opensim_peer.py)"
    poses = np.concatenate([np.column_stack([np.full(len(s.q[0]), s.flexion[0]), s.q[0, :, 0], s.q[0, :, 1], s.q[0, :, 2:]])
                            for s in sims])
    poses = poses[np.all(np.isfinite(poses), axis=1)]
    fibres = [f for f in knee.fibres if f.wrap and knee.wraps[f.wrap].kind == "ellipsoid"]
    try:
        ans = opensim_peer.ask_lenhart(poses, [f.name for f in fibres])
    except opensim_peer.PeerMissing as exc:
        return str(exc)
    from planner.model.backend import NUMPY
    from planner.model.compliant import fibre_elements
    from planner.model.elements import evaluate, groups_numpy, rotation

    groups = groups_numpy(fibre_elements(fibres, knee.wraps))
    rots = [rotation(NUMPY, q[0], q[1], q[2]) for q in poses]
    mine = np.array([evaluate(groups, r, q[3:], len(fibres))[0] for r, q in zip(rots, poses)])
    line = np.array([[np.linalg.norm(f.femur - (q[3:] + r @ f.tibia)) for f in fibres] for r, q in zip(rots, poses)])
    theirs = np.array(ans["lengths"])
    out = {}
    for j, f in enumerate(fibres):
        d = out.setdefault(f.bundle, {"wrapped": 0.0, "straight": 0.0})
        d["wrapped"] = max(d["wrapped"], float(np.max(np.abs(theirs[:, j] - mine[:, j])) * 1e3))
        d["straight"] = max(d["straight"], float(np.max(np.abs(theirs[:, j] - line[:, j])) * 1e3))
    return out


def run(override: dict | None = None, config: str | None = None) -> dict:
    from anatomy import load_knee

    cfg = load_config(HERE / "config.toml", override, config)
    if not isinstance(cfg["sensitivity"], bool):
        raise StudyError("config 'sensitivity' must be true or false")
    if cfg["out"]:
        from planner.app.report import check_out_dir

        check_out_dir(cfg["out"])
    knee = load_knee(cfg["knee"])
    res = {"knee": knee.name, "peer": peer()}
    res["drawer"] = peer_drawer(knee)
    res["acl_deficient"] = peer_drawer(knee, [res["drawer"]["loads"][-1]], remove=("ACL",))
    res["passive"] = passive(knee, cfg["passive_flexion_deg"])
    res["sakane"] = drawer_at(knee, cfg["sakane_flexion_deg"], 110.0)
    lax = _laxity()
    res["kssta"] = {"intact": drawer_at(knee, cfg["kssta_flexion_deg"], lax["load_N"]),
                    "acl_cut": drawer_at(knee, cfg["kssta_flexion_deg"], lax["load_N"], remove=("ACL",))}
    res["rigid_vs_compliant"] = rigid_vs_compliant(knee, cfg["passive_flexion_deg"])
    res["sensitivity"] = {}
    if cfg["sensitivity"]:
        from planner.model.kinematics import KneeMotion

        base = KneeMotion(knee)  # a variant changes the compliant model only: its rest is judged against the knee's
        for name, k in variants(knee).items():
            d = peer_drawer(k, [0.0, 100.0], motion=base)
            res["sensitivity"][name] = d
        origin = replace(knee, compliance=replace(knee.compliance, load_point_tibia=np.zeros(3)))
        res["sensitivity"]["load at the tibia-frame origin"] = _at_origin(origin)
    res["straight_error_mm"] = straight_line_errors(knee, [res["drawer"]["sim"]])
    res["targets"] = _targets(res)
    if cfg["out"]:
        res["written"] = _write(res, cfg["out"])
    return res


def _at_origin(knee):
    from planner.model.compliant import CompliantKnee
    from planner.model.drawer import drawer

    ck = CompliantKnee(knee)
    sim = drawer(ck, [math.radians(peer()["drawer"]["flexion_deg"])], [0.0, 100.0], load_point=np.zeros(3))
    am, pl = _bundle_sums(ck, sim.fibre_forces[0])
    return {"ok": sim.ok[0].tolist(), "status": list(sim.status[0]), "att_mm": (sim.q[0, :, 2] - sim.rest_q[0, 2]) * 1e3,
            "rotation_deg": np.degrees(sim.q[0, :, 1]), "acl_N": sim.ligament_forces["ACL"][0], "am_N": am, "pl_N": pl}


def _targets(res) -> dict:
    p, d, t = res["peer"]["drawer"], res["drawer"], res["peer"]["targets"]
    out = {}
    for key, mine, theirs in (("att_mm", d["att_mm"][-1], p["att_mm"][-1]), ("acl_N", d["acl_N"][-1], p["acl_resultant_N"][-1]),
                              ("rotation_deg", d["rotation_deg"][-1], p["rotation_deg"][-1])):
        diff = float(mine - theirs) if np.isfinite(mine) else float("nan")
        out[key] = {"model": float(mine), "peer": float(theirs), "difference": diff, "target": t[key],
                    "met": bool(np.isfinite(diff) and abs(diff) <= t[key])}
    return out


def _f(v, fmt="{:.2f}"):
    return "-" if v is None or not np.isfinite(v) else fmt.format(v)


def text(res) -> str:
    p = res["peer"]
    d, pd = res["drawer"], p["drawer"]
    lines = [f"knee {res['knee']}: the compliant model against its peer (OpenSim-JAM on the same knee) and the experiments",
             "", f"Anterior drawer at {pd['flexion_deg']:g} deg, load at (0, -100, 0) mm of the tibia (peer's conditions)",
             "load_N   ATT_mm (peer)   ACL_N (peer)   AM_N (peer)   PL_N (peer)   rotation_deg (peer)   status"]
    for i, load in enumerate(d["loads"]):
        lines.append(f"{load:6.0f}   {_f(d['att_mm'][i]):>6} ({pd['att_mm'][i]:5.2f})   {_f(d['acl_N'][i], '{:.1f}'):>6} "
                     f"({pd['acl_resultant_N'][i]:5.1f})   {_f(d['am_N'][i], '{:.1f}'):>5} ({pd['aclam_N'][i]:4.1f})   "
                     f"{_f(d['pl_N'][i], '{:.1f}'):>5} ({pd['aclpl_N'][i]:5.1f})   {_f(d['rotation_deg'][i]):>6} "
                     f"({pd['rotation_deg'][i]:5.2f})          {d['status'][i]}")
    inc = res["acl_deficient"]["tx_mm"][-1] - d["tx_mm"][-1]
    lines += [f"ACL-deficient: tibial origin {_f(inc)} mm further anterior than intact at {d['loads'][-1]:g} N "
              f"(peer {pd['acl_deficient_increase_100N_mm']:g} mm) [{res['acl_deficient']['status'][0]}]", ""]
    lines.append("Targets at 100 N (published ligament parameters untouched):")
    for key, t in res["targets"].items():
        lines.append(f"  {key}: model {_f(t['model'])}, peer {t['peer']:g}, difference {_f(t['difference'])} "
                     f"(target within {t['target']:g}): {'met' if t['met'] else 'NOT met'}")
    pp = p["passive_flexion"]
    lines += ["", "Passive flexion, no load: ACL strand sums AM + PL [N] (peer)"]
    for i, deg in enumerate(res["passive"]["flexion_deg"]):
        j = pp["flexion_deg"].index(deg) if deg in pp["flexion_deg"] else None
        ref = f"({pp['aclam_N'][j]:.1f} + {pp['aclpl_N'][j]:.1f})" if j is not None else ""
        lines.append(f"  {deg:5.0f} deg: {res['passive']['am_N'][i]:6.1f} + {res['passive']['pl_N'][i]:6.1f} {ref}  "
                     f"[{res['passive']['status'][i]}]")
    sk, s = _sakane(), res["sakane"]
    lines += ["", "110 N drawer (load at the tibia-frame origin) against Sakane et al. 1997",
              "flexion_deg   ACL_N   band_N      ATT_mm   Sakane_ATT_mm   status"]
    for i, deg in enumerate(sk["flexion_deg"]):
        lines.append(f"{deg:11.0f}   {_f(s['acl_N'][i], '{:.1f}'):>5}   {sk['acl_band_low_N'][i]:.0f}-{sk['acl_band_high_N'][i]:.0f}"
                     f"   {_f(s['att_mm'][i]):>9}   {sk['anterior_translation_mm'][i]:13.1f}   {s['status'][i]}")
    lax, k = _laxity(), res["kssta"]
    lines += ["", f"{lax['load_N']:g} N drawer, intact and ACL-cut, against KSSTA 2020 (mean)",
              "flexion_deg   intact_mm (KSSTA)   ACL-cut_mm (KSSTA)"]
    for i, deg in enumerate(lax["flexion_deg"]):
        lines.append(f"{deg:11.0f}   {_f(k['intact']['att_mm'][i]):>9} ({lax['intact_mm'][i]:4.1f})   "
                     f"{_f(k['acl_cut']['att_mm'][i]):>10} ({lax['acl_cut_mm'][i]:4.1f})")
    if res["sensitivity"]:
        lines += ["", "Sensitivity of the 25 deg / 100 N figures to each modelling choice",
                  "choice                              ATT_mm   ACL_N   rotation_deg"]
        lines.append(f"{'as built':34}   {_f(d['att_mm'][-1]):>6}   {_f(d['acl_N'][-1], '{:.1f}'):>5}   {_f(d['rotation_deg'][-1]):>6}")
        for name, v in res["sensitivity"].items():
            ok = all(v["ok"])
            lines.append(f"{name:34}   {_f(v['att_mm'][-1]):>6}   {_f(v['acl_N'][-1], '{:.1f}'):>5}   "
                         f"{_f(v['rotation_deg'][-1]):>6}" + ("" if ok else f"   [{v['status'][-1]}]"))
    rv = res["rigid_vs_compliant"]
    lines += ["", "Rigid version's passive motion against the compliant knee's (tibial origin distance [mm])",
              "  " + ", ".join(f"{deg:g} deg {dist:.1f}" for deg, dist in zip(rv["flexion_deg"], rv["distance_mm"]))]
    se = res["straight_error_mm"]
    lines.append("Strands over the tibial ellipsoids against OpenSim's paths at the drawer's states, largest length "
                 "difference (ours; straight lines'): "
                 + (", ".join(f"{b} {v['wrapped']:.3f} mm ({v['straight']:.2f} mm)" for b, v in se.items())
                    if isinstance(se, dict) else se))
    return "\n".join(lines)


def document(res) -> dict:
    def arr(v):
        return [None if not np.isfinite(x) else float(x) for x in np.asarray(v, float)]

    d = res["drawer"]
    return {"knee": res["knee"], "targets": res["targets"],
            "drawer_25deg": {k: arr(d[k]) for k in ("att_mm", "acl_N", "am_N", "pl_N", "rotation_deg")} | {"status": d["status"]},
            "acl_deficient_increase_100N_mm": float(res["acl_deficient"]["tx_mm"][-1] - d["tx_mm"][-1]),
            "passive": {k: arr(res["passive"][k]) for k in ("am_N", "pl_N")} | {"status": res["passive"]["status"]},
            "sakane": {k: arr(res["sakane"][k]) for k in ("acl_N", "att_mm")} | {"status": res["sakane"]["status"]},
            "kssta": {k: arr(v["att_mm"]) for k, v in res["kssta"].items()},
            "sensitivity": {n: {k: arr(v[k])[-1] for k in ("att_mm", "acl_N", "rotation_deg")} for n, v in res["sensitivity"].items()},
            "rigid_vs_compliant_mm": res["rigid_vs_compliant"]["distance_mm"], "straight_error_mm": res["straight_error_mm"]}


def _write(res, out) -> list:
    import json

    from planner.app.report import figure_png, pyplot, write_outputs

    plt = pyplot()
    p, d = res["peer"], res["drawer"]
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    ax[0, 0].plot(d["loads"], d["att_mm"], "o-", label="model")
    ax[0, 0].plot(p["drawer"]["load_N"], p["drawer"]["att_mm"], "s--", label="peer (OpenSim-JAM)")
    ax[0, 0].set(xlabel="anterior load [N]", ylabel="ATT, tibial origin along femur x [mm]", title="Drawer at 25 deg")
    ax[0, 1].plot(d["loads"], d["acl_N"], "o-", label="model ACL resultant")
    ax[0, 1].plot(d["loads"], d["pl_N"], "^-", label="model PL sum")
    ax[0, 1].plot(p["drawer"]["load_N"], p["drawer"]["acl_resultant_N"], "s--", label="peer ACL resultant")
    ax[0, 1].plot(p["drawer"]["load_N"], p["drawer"]["aclpl_N"], "v--", label="peer PL sum")
    ax[0, 1].set(xlabel="anterior load [N]", ylabel="force [N]", title="ACL at 25 deg")
    pp = res["passive"]
    ax[1, 0].plot(pp["flexion_deg"], np.asarray(pp["am_N"]) + np.asarray(pp["pl_N"]), "o-", label="model AM + PL")
    ax[1, 0].plot(p["passive_flexion"]["flexion_deg"], np.add(p["passive_flexion"]["aclam_N"], p["passive_flexion"]["aclpl_N"]),
                  "s--", label="peer AM + PL")
    ax[1, 0].set(xlabel="flexion [deg]", ylabel="ACL strand sum [N]", title="Passive flexion, no load")
    sk = _sakane()
    ax[1, 1].fill_between(sk["flexion_deg"], sk["acl_band_low_N"], sk["acl_band_high_N"], alpha=0.3, label="Sakane band")
    ax[1, 1].plot(sk["flexion_deg"], res["sakane"]["acl_N"], "o-", label="model ACL")
    ax[1, 1].set(xlabel="flexion [deg]", ylabel="ACL force at 110 N [N]", title="110 N drawer")
    for a in ax.ravel():
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    files = {"lenhart2015_vs_peer.png": figure_png(fig), "lenhart2015.json": json.dumps(document(res), indent=2)}
    return [str(f) for f in write_outputs(out, files)]


def main(argv=None) -> int:
    p = study_parser("lenhart2015", __doc__, "the figure and the JSON")
    return study_main(p, lambda args: report_body(args, run, document, text), argv)
