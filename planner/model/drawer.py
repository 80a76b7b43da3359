"""The drawer test on the compliant knee, as the robot does it: at each flexion the unloaded
equilibrium, then the anterior force along the tibia's anterior axis of that unloaded pose
(a dead load), each state checked (converged, stable, and at rest held near the passive motion).

ATT is the displacement of the load point along the load direction from the unloaded state;
the coupled rotation is the change of gamma (internal rotation positive for a right knee).
A failed state (not converged, unstable, or a knee whose fibres do not hold it at rest) is
reported with its reason for that angle and load, never as a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from anatomy import MIRROR

from .compliant import CompliantKnee
from .kinematics import KneeMotion

#: at rest the compliant knee must stay this close to the rigid passive motion [m] (or, in a knee whose
#: ``rest_reference`` is "intact", a modified knee to the intact knee's rest: :func:`rest_reference`), and something must hold
#: it there: some fibre carrying at least HOLD_FORCE [N] or, where every fibre is slacker, its contacts
#: (:func:`held`); otherwise it slid to where nothing holds it
HOLD_DISTANCE, HOLD_FORCE = 6e-3, 1.0
#: a reconstructed knee's graft moves its rest state (a pretensioned graft pulls the tibia back): it is
#: held while it stays within this of the passive motion [m] (the screened grafts of the bundled cases
#: stay within 8.5 mm; the failures the 6 mm test was made for slide 9 mm or more, rotating 15-35 deg)
GRAFT_HOLD_DISTANCE = 10e-3
#: a contact whose gap exceeds this has lifted off [m]
LIFTOFF_GAP = 1e-6


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class CompliantSimulation:
    """Drawer states over flexion (n) and loads (m); SI, computation frame; None-free arrays use NaN
    only where ``ok`` is False (the JSON writes null there)."""

    knee: str
    mirrored: bool
    flexion: np.ndarray  # (n,) [rad]
    loads: np.ndarray  # (m,) [N]
    load_point: np.ndarray  # tibia frame [m]
    compression: float  # [N]
    fibre_names: tuple
    fibre_ligaments: tuple
    contact_names: tuple
    removed: tuple
    ok: np.ndarray  # (n, m) bool
    status: tuple  # (n, m) messages ("ok" or the reason)
    att: np.ndarray  # (n, m) [m]
    rotation: np.ndarray  # (n, m) [rad]
    fibre_forces: np.ndarray  # (n, m, nf) [N]
    ligament_forces: dict  # ligament -> (n, m) resultant of its bundles' force vectors [N]
    contact_forces: np.ndarray  # (n, m, nc) [N]
    liftoff: np.ndarray  # (n, m, nc) bool
    mz: np.ndarray  # (n, m) [N m]
    residual: np.ndarray  # (n, m)
    min_eigenvalue: np.ndarray  # (n, m)
    rest_offset: np.ndarray  # (n, 2): unloaded state's distance [m] and rotation [rad] from the rest reference
    #: (rest_reference: the passive pose, or the intact knee's rest; 0 for the intact knee that is its own reference)
    rest_contact_forces: np.ndarray  # (n, nc) [N]
    rest_fibre_forces: np.ndarray  # (n, nf) [N]
    rest_q: np.ndarray  # (n, 5): the unloaded states' coordinates (beta, gamma, px, py, pz)
    q: np.ndarray  # (n, m, 5): the loaded states' coordinates (NaN where not ok)
    fibre_strains: np.ndarray = None  # (n, m, nf)
    slack_lengths: np.ndarray = None  # (nf,) [m]
    theta_ref: float = 0.0  # the knee's reference flexion [rad] (R of a state from its coordinates)
    straightened: tuple = ()  # fibres with a wrap object the model treats as straight lines
    #: what rest_offset is measured from, in words (:func:`reference_name`; "" where the knee's rest is its own
    #: reference: the intact knee of a knee whose rest_reference is "intact")
    offset_from: str = "the passive motion"


#: the step of the central differences of the fibre lengths in the tibia's translation [m]
RESULTANT_STEP = 1e-6


def ligament_resultants(ck, flexion, q, fibre_forces) -> dict:
    """Each ligament's resultant at M states (flexion (M,), q (M, 5), fibre forces (M, nf)): the norm of the vector
    sum of its fibres' forces on the tibia, -sum_i f_i dL_i/dp (p the tibia's translation: for a straight fibre or
    one over a femoral cylinder the unit vector of its tibial free segment, for one over a tibial ellipsoid that of
    its femoral end, since the ellipsoid moves with the tibia), dL_i/dp by central differences of the batched
    lengths (:func:`planner.model.compliant_kkt.fibre_lengths`)."""
    from . import compliant_kkt as kkt

    fixed = ck.batch_terms
    m, h = len(q), RESULTANT_STEP
    grad = np.zeros((m, len(ck.fibres), 3))
    for k in range(3):
        step = np.zeros(5)
        step[2 + k] = h
        grad[:, :, k] = (kkt.fibre_lengths(fixed, flexion, q + step) - kkt.fibre_lengths(fixed, flexion, q - step)) / (2 * h)
    out = {}
    for lig in dict.fromkeys(f.ligament for f in ck.fibres):
        cols = [i for i, f in enumerate(ck.fibres) if f.ligament == lig]
        total = -np.einsum("mf,mfk->mk", fibre_forces[:, cols], grad[:, cols])
        out[lig] = np.linalg.norm(total, axis=1)
    return out


def contact_hold_stiffness(hold_distance=HOLD_DISTANCE) -> float:
    """The smallest reduced stiffness eigenvalue [J, the scaled coordinates of :mod:`planner.model.compliant`]
    with which a knee whose fibres are all slack is held by its contacts: HOLD_FORCE at the scale's lever
    (LENGTH_SCALE) then moves it less than ``hold_distance``."""
    from .compliant import LENGTH_SCALE

    return HOLD_FORCE * LENGTH_SCALE ** 2 / hold_distance


def held(fibre_forces, contact_forces, min_eigenvalue, hold_distance=HOLD_DISTANCE):
    """Whether unloaded states (fibre forces (..., nf), contact forces (..., nc), smallest reduced stiffness
    eigenvalues (...)) are held at rest: by a fibre carrying at least HOLD_FORCE or, where every fibre is
    slacker (the measured knee's mid-flexion), by its contacts: every contact carrying at least HOLD_FORCE
    (seated in both plateaus under the joint compression) and a stiffness at least
    :func:`contact_hold_stiffness`.  A generic knee's flat plateaus give a slid tibia no such stiffness."""
    by_fibres = np.max(fibre_forces, axis=-1, initial=0.0) >= HOLD_FORCE
    seated = np.min(contact_forces, axis=-1, initial=np.inf) >= HOLD_FORCE
    return by_fibres | (seated & (np.asarray(min_eigenvalue) >= contact_hold_stiffness(hold_distance)))


def _rest(ck, theta, pose, compression, point, hold_distance=HOLD_DISTANCE, s0=None, ref=None, whence="the passive motion"):
    """(state, compression direction, offset from ``ref`` (coordinates (5,); None: the knee's own rest, offset 0), why
    not held or "ok") of the unloaded state at theta."""
    c = pose.R @ np.array([0.0, 1.0, 0.0])
    if s0 is None:
        s0 = ck.solve(theta, pose.coordinates, point=point, compression=compression, comp_direction=c)
    offset = (0.0, 0.0) if ref is None else (float(np.linalg.norm(s0.q[2:5] - ref[2:5])),
                                             float(np.max(np.abs(s0.q[:2] - ref[:2]))))
    if not s0.converged:
        return s0, c, offset, f"unloaded equilibrium did not converge ({s0.failure}; IPOPT: {s0.status})"
    if not s0.stable:
        return s0, c, offset, f"unloaded equilibrium unstable (smallest stiffness eigenvalue {s0.min_eigenvalue:.3g})"
    if not held(s0.fibre_forces, s0.contact_forces, s0.min_eigenvalue, hold_distance):
        where = f"{offset[0] * 1e3:.1f} mm / {math.degrees(offset[1]):.1f} deg off {whence}, " if ref is not None else ""
        return s0, c, offset, (f"not held at rest: the tibia slides {where}to where every fibre is slack "
                               f"and the contacts do not hold it (least contact force "
                               f"{np.min(s0.contact_forces, initial=math.inf):.2g} N, smallest stiffness "
                               f"{s0.min_eigenvalue:.2g} against {contact_hold_stiffness(hold_distance):.2g})")
    if offset[0] > hold_distance:
        return s0, c, offset, (f"not held at rest: the fibres let the tibia slide {offset[0] * 1e3:.1f} mm / "
                               f"{math.degrees(offset[1]):.1f} deg off {whence} (more than "
                               f"{hold_distance * 1e3:g} mm)")
    return s0, c, offset, "ok"


#: the ligament name of a graft fibre (a reconstructed knee): its rest reference is the intact knee's, which its
#: caller gives (:func:`rest_reference`)
GRAFT_LIGAMENT = "graft"


def reconstructed(ck: CompliantKnee) -> bool:
    """Whether the knee carries a graft (a fibre of the GRAFT_LIGAMENT)."""
    return any(f.ligament == GRAFT_LIGAMENT for f in ck.fibres)


def rest_reference(ck: CompliantKnee, flexion, poses, motion=None):
    """The coordinates (n, 5) an unloaded state's "held at rest" distance is measured from, by the knee file's
    ``rest_reference``: "rigid", the five-link passive poses; "intact", the intact compliant knee's own unloaded
    states (:func:`intact_rest`) -- for the intact knee itself None (its rest is the reference: no distance test).
    A reconstructed knee (a graft fibre) of an "intact" knee has no intact knee to ask: its caller gives the
    reference."""
    if ck.knee.compliance.rest_reference == "intact" and reconstructed(ck):
        raise ValueError("a reconstructed knee's rest reference is the intact knee's: pass it (drawer(reference=...))")
    return modified_reference(ck.knee, flexion, poses, motion, own=not ck.removed)


def modified_reference(knee, flexion, poses, motion=None, own=False):
    """The rest reference (n, 5) of a knee modified from the intact ``knee`` (a ligament cut, a graft) at the flexion
    angles (``poses``: their passive poses), or of ``knee`` itself (``own``: None where its rest is its own
    reference)."""
    if knee.compliance.rest_reference == "rigid":
        return np.array([p.coordinates for p in poses])
    return None if own else intact_rest(knee, flexion, motion)


def intact_rest(knee, flexion, motion=None) -> np.ndarray:
    """The intact compliant knee's unloaded states (n, 5) at the flexion angles [rad]: the rest reference of a knee
    whose ``rest_reference`` is "intact".  A reference needs a converged, stable state, not a held one (where the intact
    knee itself is not held, its drawer says so); a named failure where there is none."""
    from anatomy import AclplanError

    flexion = np.atleast_1d(np.asarray(flexion, float))
    sim = drawer(CompliantKnee(knee), flexion, [0.0], motion=motion)
    for theta, row in zip(flexion, sim.status):
        if row[0] != "ok" and not row[0].startswith("not held at rest"):
            raise AclplanError(f"the intact compliant knee, the rest reference, fails at {math.degrees(theta):g} deg "
                               f"({row[0]})")
    return sim.rest_q


def reference_name(knee) -> str:
    """What the rest offsets of ``knee`` are measured from, in words."""
    return "the passive motion" if knee.compliance.rest_reference == "rigid" else "the intact knee's rest"


def default_hold_distance(ck: CompliantKnee) -> float:
    """The intact knee's HOLD_DISTANCE; a modified knee's GRAFT_HOLD_DISTANCE: a reconstructed knee (a graft fibre)
    rests further from the intact knee's rest, the graft's pretension pulling it, and so does a knee with a ligament
    or fibre removed (the ligament held the tibia there)."""
    return GRAFT_HOLD_DISTANCE if ck.removed or reconstructed(ck) else HOLD_DISTANCE


def drawer(ck: CompliantKnee, flexion, loads, load_point=None, motion: KneeMotion | None = None,
           hold_distance=None, newton=True, reference=None) -> CompliantSimulation:
    """The drawer test at every flexion [rad] and load [N] (ascending loads follow each other); the states by the
    batched Newton where it gives them (``newton``), else by IPOPT (:mod:`planner.model.drawer_newton`).  Each
    unloaded state must be held within ``hold_distance`` of ``reference`` (coordinates (n, 5); default
    :func:`rest_reference`); default distance :func:`default_hold_distance`."""
    knee = ck.knee
    hold_distance = default_hold_distance(ck) if hold_distance is None else hold_distance
    motion = motion or ck.motion
    flexion, loads = np.atleast_1d(np.asarray(flexion, float)), np.atleast_1d(np.asarray(loads, float))
    point = np.asarray(knee.compliance.load_point_tibia if load_point is None else load_point, float)
    comp = knee.compliance.joint_compression
    motion.check_reachable(flexion)
    n, m, nf, nc = len(flexion), len(loads), len(ck.fibres), len(knee.contacts)
    ligs = tuple(dict.fromkeys(f.ligament for f in ck.fibres))
    arr = {k: np.full((n, m) + s, np.nan) for k, s in (("att", ()), ("rot", ()), ("fib", (nf,)), ("con", (nc,)),
                                                          ("mz", ()), ("res", ()), ("eig", ()), ("q", (5,)), ("eps", (nf,)))}
    ligf = {lig: np.full((n, m), np.nan) for lig in ligs}
    ok, status, lift = np.zeros((n, m), bool), [], np.zeros((n, m, nc), bool)
    rest_off, rest_con, rest_fib, rest_q = np.zeros((n, 2)), np.zeros((n, nc)), np.zeros((n, nf)), np.zeros((n, 5))
    poses = motion.poses(flexion)
    ref = rest_reference(ck, flexion, poses, motion) if reference is None else np.asarray(reference, float).reshape(n, 5)
    whence = reference_name(knee)
    fast = _batched(ck, flexion, poses, loads, point) if newton else [[None] * (len(loads) + 1) for _ in flexion]
    for i, (theta, pose) in enumerate(zip(flexion, poses)):
        s0, c, rest_off[i], why = _rest(ck, theta, pose, comp, point, hold_distance, fast[i][0],
                                        None if ref is None else ref[i], whence)
        rest_con[i], rest_fib[i], rest_q[i] = s0.contact_forces, s0.fibre_forces, s0.q
        row, d, q, chain = [], s0.R @ np.array([1.0, 0.0, 0.0]), s0.q, fast[i][0] is not None
        for j, load in enumerate(loads):
            if why != "ok":
                row.append(why)
                continue
            chain = chain and fast[i][j + 1] is not None
            s1 = fast[i][j + 1] if chain else ck.solve(theta, q, force=load, point=point, direction=d, compression=comp,
                                                       comp_direction=c)
            q = s1.q
            good = s1.converged and s1.stable
            row.append("ok" if good else (f"did not converge ({s1.failure}; IPOPT: {s1.status})" if not s1.converged
                                          else f"unstable (smallest stiffness eigenvalue {s1.min_eigenvalue:.3g})"))
            arr["res"][i, j], arr["eig"][i, j] = s1.residual, s1.min_eigenvalue
            if not good:
                continue
            ok[i, j] = True
            arr["att"][i, j] = d @ (s1.load_point - s0.load_point)
            arr["rot"][i, j] = _wrap(s1.q[1] - s0.q[1])
            arr["fib"][i, j], arr["con"][i, j], arr["mz"][i, j], arr["q"][i, j] = s1.fibre_forces, s1.contact_forces, s1.mz, s1.q
            arr["eps"][i, j] = s1.fibre_strains
            lift[i, j] = s1.gaps > LIFTOFF_GAP
        status.append(tuple(row))
    if ok.any():
        theta = np.broadcast_to(flexion[:, None], ok.shape)[ok]
        for lig, v in ligament_resultants(ck, theta, arr["q"][ok], arr["fib"][ok]).items():
            ligf[lig][ok] = v
    return CompliantSimulation(knee.name, knee.mirrored, flexion, loads, point, comp, tuple(f.name for f in ck.fibres),
                               tuple(f.ligament for f in ck.fibres), tuple(c.name for c in knee.contacts), ck.removed,
                               ok, tuple(status), arr["att"], arr["rot"], arr["fib"], ligf, arr["con"], lift, arr["mz"],
                               arr["res"], arr["eig"], rest_off, rest_con, rest_fib, rest_q, arr["q"], arr["eps"],
                               np.array([f.slack_length for f in ck.fibres]), knee.reference_flexion, ck.straightened,
                               whence if ref is not None else "")


def _batched(ck, flexion, poses, loads, point) -> list:
    """Per angle [rest state, loaded states...] from the batched Newton (:mod:`planner.model.drawer_newton`), None
    where it gives no accepted state (that state, and the loads after it, are solved by IPOPT)."""
    from . import drawer_newton as dn

    n, m = len(flexion), len(loads)
    out = [[None] * (m + 1) for _ in range(n)]
    if not dn.applicable(ck) or not n:
        return out
    fixed, nc = dn.fixed_terms(ck, point), len(ck.knee.contacts)
    comp = np.array([p.R[:, 1] for p in poses])
    z0 = np.hstack([np.array([p.coordinates for p in poses]), np.ones((n, nc))])
    rest = dn.states(ck, fixed, flexion, z0, np.zeros(n), np.zeros((n, 3)), comp)
    prev = rest
    for i, s in enumerate(rest):
        out[i][0] = s
    for j, load in enumerate(loads):
        live = [i for i in range(n) if prev[i] is not None]
        if not live:
            break
        d = np.array([rest[i].R[:, 0] for i in live])
        z = np.array([np.concatenate([prev[i].q, prev[i].contact_forces]) for i in live])
        got = dn.states(ck, fixed, flexion[live], z, np.full(len(live), float(load)), d, comp[live])
        prev = [None] * n
        for i, s in zip(live, got):
            out[i][j + 1] = prev[i] = s
    return out


def _nullable(a):
    a = np.asarray(a, dtype=float)
    return [None if not np.isfinite(v) else float(v) for v in a.ravel()] if a.ndim <= 1 else [_nullable(r) for r in a]


def _poses(sim: CompliantSimulation, q, sign) -> list:
    """Each state's pose (R, p_mm) in the knee file's frame, null where it failed."""
    from .elements import rotation
    from .backend import NUMPY

    out = []
    for theta, row in zip(sim.flexion, q):
        cells = []
        for x in np.atleast_2d(row):
            if not np.all(np.isfinite(x)):
                cells.append(None)
                continue
            r, p = rotation(NUMPY, theta, x[0], x[1], sim.theta_ref), x[2:5]
            if sim.mirrored:
                r, p = MIRROR @ r @ MIRROR, MIRROR @ p
            cells.append({"R": np.round(r, 12).tolist(), "p_mm": np.round(p * 1e3, 9).tolist()})
        out.append(cells)
    return out


def to_dict(sim: CompliantSimulation) -> dict:
    """The JSON document of ``aclplan simulate --model compliant`` (mm, degrees, the knee file's frame)."""
    sign = -1.0 if sim.mirrored else 1.0  # mirroring in Z reverses the rotation gamma
    return {
        "model": "compliant", "knee": sim.knee, "removed": list(sim.removed),
        "fibres_treated_as_straight": list(sim.straightened),
        "flexion_deg": np.round(np.degrees(sim.flexion), 9).tolist(), "load_N": sim.loads.tolist(),
        "load_point_tibia_mm": ((MIRROR @ sim.load_point if sim.mirrored else sim.load_point) * 1e3).tolist(),
        "joint_compression_N": sim.compression,
        "sign_convention": "fibres and ligaments >= 0 in tension, contacts >= 0 in compression",
        "ok": sim.ok.tolist(), "status": [list(r) for r in sim.status],
        "att_mm": _nullable(sim.att * 1e3), "rotation_deg": _nullable(np.degrees(sim.rotation) * sign),
        "ligament_forces_N": {k: _nullable(v) for k, v in sim.ligament_forces.items()},
        "fibre_forces_N": {name: _nullable(sim.fibre_forces[:, :, i]) for i, name in enumerate(sim.fibre_names)},
        "contact_forces_N": {name: _nullable(sim.contact_forces[:, :, i]) for i, name in enumerate(sim.contact_names)},
        "contact_liftoff": {name: sim.liftoff[:, :, i].tolist() for i, name in enumerate(sim.contact_names)},
        "pose": _poses(sim, sim.q, sign), "fibre_lengths_mm": {
            name: _nullable((1.0 + sim.fibre_strains[:, :, i]) * sim.slack_lengths[i] * 1e3) for i, name in enumerate(sim.fibre_names)},
        "fibre_slack_lengths_mm": (sim.slack_lengths * 1e3).tolist(),
        "Mz_Nm": _nullable(sim.mz), "equilibrium_residual": _nullable(sim.residual),
        "min_stiffness_eigenvalue": _nullable(sim.min_eigenvalue),
        "rest": {"offset_from": sim.offset_from or "none: the intact knee's rest is its own reference",
                 "offset_from_passive_mm": (sim.rest_offset[:, 0] * 1e3).tolist(),
                 "offset_from_passive_deg": np.degrees(sim.rest_offset[:, 1]).tolist(),
                 "contact_forces_N": {n: sim.rest_contact_forces[:, i].tolist() for i, n in enumerate(sim.contact_names)},
                 "fibre_forces_N": {n: sim.rest_fibre_forces[:, i].tolist() for i, n in enumerate(sim.fibre_names)},
                 "pose": [c[0] for c in _poses(sim, sim.rest_q[:, None, :], sign)]},
    }
