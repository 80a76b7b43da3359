"""The construction of the default elastic-fibre sets of the bundled knees.

    python -m studies.fibre_defaults KNEE     # prints the [[fibre]] tables written in anatomy/data/KNEE.toml

The generic knee data have only the three isometric fibres and two contacts, so the fibres of
the compliant knee are constructed from them and the knee's landmarks, and that construction is
what this module records (the printed values are pasted into the data files):

* ACL anteromedial / posterolateral: the ACL fibre's insertions offset within the native
  footprints as in studies/part_a/bundles.toml (tibia +-4 mm along the long axis; femur +-2.5 mm
  along, +-1.5 mm across); k = 5000 N each (Blankevoort 1991; Lenhart 2015: 4920 N).
* PCL anterolateral / posteromedial: the PCL fibre's insertions +-4 mm antero-posteriorly on the
  femur and +-3 mm medio-laterally on the tibia (assumed); k = 4500 / 1500 N (Lenhart 2015).
* MCL superficial: the MCL fibre itself; k = 3000 N (Lenhart 2015).  MCL deep: from the MCL's
  femoral insertion to 8 mm below the medial plateau landmark; k = 2500 N (Lenhart 2015).
* LCL: femoral point within +-15 mm of the mirror (z -> -z) of the MCL's femoral insertion and
  tibial point around the fibular head, chosen as the pair most nearly isometric over 0-90 deg of
  the rigid passive motion with a length of 45-65 mm (the LCL is near isometric to mid flexion);
  k = 2400 N (Lenhart 2015).
* Posteromedial structure: the pair, from a grid of femoral points (x -30..0, y -5..15, z -30..30 mm)
  and posterior tibial points (x -30..15, y -30..-22, z -30..30 mm), 20-60 mm long and within 6 %
  of isometric over 0-90 deg, that leaves the fewest angles at which the other taut fibres and the
  contacts admit a motion slackening every fibre without closing a contact (a linear-programming
  force-closure check; ties: the most isometric); k = 1000 N (assumed).  Added only to a knee that
  the other fibres do not hold (feikes2003; sancisi2017 needs none).  With flat plateaus this
  is what holds feikes2003 at rest in flexion (its PCL is short and oblique: posteromedial sliding
  slackens it) -- a role the posteromedial corner and the menisci play in a real knee.
* Posterior capsule, medial and lateral: posterior femoral condyles (x = -25 mm, y = +3 mm) to the
  posterior tibial plateau (x = -28 mm, y = -22 mm), z = +-22 mm (assumed); k = 1000 N each
  (assumed); slack length = the length at the reference pose (taut only in extension).
* Reference strains: every fibre but the capsule gets the strain that leaves it 2 % strained (in
  the toe region, so it restrains from zero load) where it is shortest along 0-90 deg of the rigid
  passive motion: eps_r = 1.02 L_ref / L_min - 1.  This is the "pretension balanced by contact
  compression at rest" of the literature sets (Blankevoort 1991: ACL 0.06 / 0.10, MCL 0.03-0.04),
  fitted to this geometry; calibration (`aclplan calibrate`) refits them to measured laxity.
"""

from __future__ import annotations

import sys

import numpy as np

MM = 1e-3
TAUT_MARGIN = 0.02
LCL_SEARCH_MM = 15.0


def _footprint_offset(knee, which, point, du, dv):
    fp = knee.footprints[which]
    v = np.cross(fp.normal, fp.axis_long)
    return point + du * MM * fp.axis_long + dv * MM * v


def _lcl(knee, poses):
    """The most nearly isometric LCL pair (vectorised grid search)."""
    mcl, lat = knee.element("MCL"), knee.contacts[1].sphere_centre_femur
    x0, t0 = mcl.femur * np.array([1.0, 1.0, -1.0]), np.array([-12e-3, mcl.tibia[1] * 0.6, lat[2] + 15e-3])
    d = np.arange(-LCL_SEARCH_MM, LCL_SEARCH_MM + 0.01, 1.5) * MM
    g = np.stack(np.meshgrid(d, d, indexing="ij"), -1).reshape(-1, 2)
    fem = np.column_stack([x0[0] + g[:, 0], x0[1] + g[:, 1], np.full(len(g), x0[2])])
    dt = np.arange(-10.0, 10.01, 2.5) * MM
    h = np.stack(np.meshgrid(dt, dt, indexing="ij"), -1).reshape(-1, 2)
    tib = np.column_stack([t0[0] + h[:, 0], t0[1] + h[:, 1], np.full(len(h), t0[2])])
    lengths = np.stack([np.linalg.norm(fem[:, None] - (p.p + tib @ p.R.T)[None], axis=-1) for p in poses])
    spread = np.where((lengths[0] > 0.045) & (lengths[0] < 0.065), lengths.max(0) - lengths.min(0), np.inf)
    i, j = np.unravel_index(np.argmin(spread), spread.shape)
    return tib[j], fem[i]


def _jacobians(fibres, theta, x, theta_ref):
    from planner.model.compliant import fibre_elements
    from planner.model.kinematics import ElementModel

    scale = np.array([1.0, 1.0, 0.05, 0.05, 0.05])
    return ElementModel(fibre_elements(fibres), theta_ref).closure(theta, x)[1][:, 1:] * scale, scale


def escape_angles(knee, fibres, poses) -> list[float]:
    """Angles [deg] at which the taut fibres and the contacts admit a motion that shortens every
    taut fibre and closes no contact (no force closure at rest): a linear programme per angle."""
    from scipy.optimize import linprog

    from planner.model.kinematics import ElementModel

    contacts = ElementModel(knee.contacts, knee.reference_flexion)
    out = []
    for pose in poses:
        x = pose.coordinates
        jf, scale = _jacobians(fibres, pose.flexion, x, knee.reference_flexion)
        jc = contacts.closure(pose.flexion, x)[1][:, 1:] * scale * -contacts.work_sign[:, None]
        taut = np.array([np.linalg.norm(f.femur - pose.tibia2femur(f.tibia)) > f.slack_length for f in fibres])
        a = np.vstack([jf[taut], -jc])
        b = np.concatenate([-1e-3 * np.ones(int(taut.sum())), np.zeros(len(jc))])
        if linprog(np.zeros(5), A_ub=a, b_ub=b, bounds=[(-1, 1)] * 5).status == 0:
            out.append(float(np.degrees(pose.flexion)))
    return out


def _posteromedial(knee, poses, fibres):
    from anatomy import Fibre

    best = None
    for fx in (-30, -20, -10, 0):
        for fy in (-5, 5, 15):
            for fz in (-30, -15, 0, 15, 30):
                for tx in (-30, -15, 0, 15):
                    for ty in (-30, -22):
                        for tz in (-30, -15, 0, 15, 30):
                            f, t = np.array([fx, fy, fz]) * MM, np.array([tx, ty, tz]) * MM
                            lengths = np.array([np.linalg.norm(f - p.tibia2femur(t)) for p in poses])
                            spread = (lengths.max() - lengths.min()) / lengths.min()
                            if not 0.02 < lengths[0] < 0.06 or spread > 0.06:
                                continue
                            trial = Fibre("pm", "pm", f, t, 1000.0, 0.0, lengths.min() / (1 + TAUT_MARGIN))
                            key = (len(escape_angles(knee, fibres + (trial,), poses[::2])), spread)
                            if best is None or key < best[0]:
                                best = (key, t, f)
    return best[1], best[2]


def construct(knee):
    """[(name, ligament, tibia point, femur point, k, eps_r)] in the computation frame [m]."""
    from planner.model.kinematics import KneeMotion

    poses = KneeMotion(knee).poses(np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0)))
    acl, pcl, mcl = knee.element("ACL"), knee.element("PCL"), knee.element("MCL")
    lcl_t, lcl_f = _lcl(knee, poses)
    rows = [
        ("ACL_AM", "ACL", _footprint_offset(knee, "tibial", acl.tibia, 4, -1), _footprint_offset(knee, "femoral", acl.femur, -2.5, 1.5), 5000.0),
        ("ACL_PL", "ACL", _footprint_offset(knee, "tibial", acl.tibia, -4, 1), _footprint_offset(knee, "femoral", acl.femur, 2.5, -1.5), 5000.0),
        ("PCL_AL", "PCL", pcl.tibia + np.array([0, 0, 3]) * MM, pcl.femur + np.array([4, 0, 0]) * MM, 4500.0),
        ("PCL_PM", "PCL", pcl.tibia - np.array([0, 0, 3]) * MM, pcl.femur - np.array([4, 0, 0]) * MM, 1500.0),
        ("MCL_superficial", "MCL", mcl.tibia, mcl.femur, 3000.0),
        ("MCL_deep", "MCL", knee.landmarks["plateau_medial_tibia"] + np.array([0, -8, 0]) * MM, mcl.femur, 2500.0),
        ("LCL", "LCL", lcl_t, lcl_f, 2400.0),
        ("capsule_medial", "capsule", np.array([-28, -22, -22]) * MM, np.array([-25, 3, -22]) * MM, 1000.0),
        ("capsule_lateral", "capsule", np.array([-28, -22, 22]) * MM, np.array([-25, 3, 22]) * MM, 1000.0),
    ]
    out = [_row(poses, *r) for r in rows]
    if escape_angles(knee, tuple(_fibre(r) for r in out), poses[::2]):  # only where the others do not hold the knee
        pm_t, pm_f = _posteromedial(knee, poses, tuple(_fibre(r) for r in out))
        out.insert(7, _row(poses, "posteromedial", "posteromedial", pm_t, pm_f, 1000.0))
    return out


def _row(poses, name, lig, t, f, k):
    lengths = np.array([np.linalg.norm(f - p.tibia2femur(t)) for p in poses])
    eps = 0.0 if lig == "capsule" else (1.0 + TAUT_MARGIN) * float(np.linalg.norm(f - t)) / lengths.min() - 1.0
    return (name, lig, t, f, k, eps)


def _fibre(row):
    from anatomy import Fibre

    name, lig, t, f, k, eps = row
    return Fibre(name, lig, f, t, k, eps, float(np.linalg.norm(f - t)) / (1 + eps))


def toml_text(knee) -> str:
    def v(x):
        return "[" + ", ".join(f"{c:.2f}" for c in knee.to_file_frame(x) * 1e3) + "]"

    lines = []
    for name, lig, t, f, k, eps in construct(knee):
        lines += ["[[fibre]]", f'name = "{name}"', f'ligament = "{lig}"', f"femur = {v(f)}", f"tibia = {v(t)}",
                  f"stiffness_N = {k:g}", f"reference_strain = {eps:.4f}", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    import warnings

    from anatomy import load_knee

    args = sys.argv[1:] if argv is None else argv
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in args or ["feikes2003", "sancisi2017"]:
            print(f"# {name}\n" + toml_text(load_knee(name)))
    return 0
