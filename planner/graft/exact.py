"""The graft: an isometric fibre from a tibial insertion (tibia frame) to a femoral one
(femur frame) that replaces the ACL.

Two modes:

* ``native`` (the original method, the default): the knee keeps its intact passive motion
  and the graft takes the ACL's place in the statics.  The graft's length then changes with
  flexion; :func:`length_change` reports it relative to the fixation angle.
* ``reconstructed``: the graft becomes the fifth constraint, its length set at the fixation
  angle (default 30 deg) on the intact pose; the kinematics are solved again and the statics
  run on the new motion.

This module holds the exact per-pair reference path (Davies on every pose); the batch paths
are :mod:`planner.graft.native` and :mod:`planner.graft.reconstructed`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from anatomy import AclplanError, KneeGeometry, Ligament

from ..model.kinematics import KinematicsError, KneeMotion, Pose
from ..model.mechanism import LOAD_FORCE, DrawerLoad, knee_network
from ..model.statics import solve_davies

GRAFT = "graft"
REPLACED = "ACL"
MODES = ("native", "reconstructed")


class GraftError(AclplanError):
    pass


def with_graft(knee: KneeGeometry, tibial_tibia, femoral_femur, length: float | None = None) -> KneeGeometry:
    """The knee with its ACL replaced by a graft (length default: the ACL's, unused in native mode)."""
    if REPLACED not in knee.element_names:
        raise GraftError(f"knee '{knee.name}' has no element named '{REPLACED}' for the graft to replace")
    acl = knee.element(REPLACED)
    t = np.asarray(tibial_tibia, dtype=float)
    f = np.asarray(femoral_femur, dtype=float)
    if np.linalg.norm(f - t) < 1e-6 and length is None:
        raise GraftError("graft insertions coincide")
    graft = Ligament(GRAFT, f, t, acl.length if length is None else float(length))
    ligs = tuple(graft if e.name == REPLACED else e for e in knee.ligaments)
    return replace(knee, name=knee.name + "+graft", ligaments=ligs)


def native_insertions(knee: KneeGeometry) -> tuple[np.ndarray, np.ndarray]:
    acl = knee.element(REPLACED)
    return acl.tibia.copy(), acl.femur.copy()


def davies_forces(knee: KneeGeometry, poses, load: DrawerLoad) -> tuple[np.ndarray, np.ndarray]:
    """Element forces (n, 5) and Mz (n,) by Davies' method at given poses."""
    forces, moments = [], []
    for pose in poses:
        net = knee_network(knee, pose, load)
        sol = solve_davies(net.network, {net.network.column(LOAD_FORCE): load.force})
        forces.append(net.element_forces(sol.psi))
        moments.append(sol.psi[net.network.column("Mz")])
    return np.array(forces), np.array(moments)


def graft_lengths(poses, tibial_tibia, femoral_femur) -> np.ndarray:
    return np.array([np.linalg.norm(femoral_femur - pose.tibia2femur(tibial_tibia)) for pose in poses])


@dataclass
class GraftResult:
    """Exact (per-pair) result of one graft on a flexion grid."""

    mode: str
    flexion: np.ndarray
    poses: list[Pose]
    element_names: tuple[str, ...]
    forces: np.ndarray  # (n, 5), graft first where the ACL was
    moment: np.ndarray
    graft_length: np.ndarray  # (n,) [m]
    fixation_length: float  # [m]

    @property
    def graft_force(self) -> np.ndarray:
        return self.forces[:, self.element_names.index(GRAFT)]

    @property
    def length_change(self) -> np.ndarray:
        return self.graft_length - self.fixation_length


def solve_graft(knee: KneeGeometry, tibial_tibia, femoral_femur, flexion, mode: str = "native",
                fixation: float = math.radians(30.0), load: DrawerLoad = DrawerLoad(),
                intact: KneeMotion | None = None, search_deg=(-60.0, 180.0)) -> GraftResult:
    """The reference path: poses (intact or re-solved) and Davies statics for one graft."""
    if mode not in MODES:
        raise GraftError(f"mode must be one of {', '.join(MODES)} (got {mode!r})")
    intact = intact or KneeMotion(knee)
    t = np.asarray(tibial_tibia, dtype=float)
    f = np.asarray(femoral_femur, dtype=float)
    thetas = np.atleast_1d(np.asarray(flexion, dtype=float))
    fix_pose = intact.pose(fixation)
    l_fix = float(np.linalg.norm(f - fix_pose.tibia2femur(t)))
    if mode == "native":
        poses = intact.poses(thetas)
        knee_g = with_graft(knee, t, f)
    else:
        knee_g = with_graft(knee, t, f, length=l_fix)
        motion = KneeMotion(knee_g, search_deg=search_deg, start=(fixation, fix_pose.coordinates))
        try:
            poses = motion.poses(thetas)
        except KinematicsError as exc:
            raise GraftError(f"reconstructed knee: {exc}") from None
    forces, moments = davies_forces(knee_g, poses, load)
    return GraftResult(mode, thetas, poses, knee_g.element_names, forces, moments,
                       graft_lengths(poses, t, f), l_fix)
