"""The drawer test across flexion: kinematics, then Davies statics at every pose."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anatomy import MIRROR, KneeGeometry, Ligament, mirror

from .kinematics import KneeMotion, Pose
from .graph import expand_to_actions
from .mechanism import LOAD_FORCE, LOAD_MOMENT, DrawerLoad, network_stack
from .statics import LAMBDA, StaticsError, batch_rank, choose_primaries, solve_secondary

#: a force this far on the wrong side of zero is flagged as non-physical [N]
SIGN_TOL = 1e-6


@dataclass(frozen=True)
class Simulation:
    """The drawer test across flexion: poses, signed forces and the Davies facts (SI, computation
    frame; :meth:`to_dict` writes mm and degrees in the knee file's own frame)."""

    knee: str
    flexion: np.ndarray  # [rad]
    poses: list[Pose]
    element_names: tuple[str, ...]
    element_kinds: tuple[str, ...]  # "ligament" | "contact"
    forces: np.ndarray  # (n, 5) signed [N]: ligaments + in tension, contacts + in compression
    moment: np.ndarray  # (n,) Mz on the tibia about the femoral Z axis [N m]
    load: DrawerLoad
    davies: dict
    equilibrium_residual: np.ndarray  # (n,) max net wrench on any body
    reachable: tuple[float, float]
    flags: list[list[str]] = field(default_factory=list)
    reachable_text: str = ""  # with how each end was found (turning point / search bound)
    mirrored: bool = False  # a left knee computed in its mirrored (right-knee) frame

    @property
    def flexion_deg(self) -> np.ndarray:
        """Flexion in degrees, rounded to 1e-9 deg so that 30 reads back as 30 after radians."""
        return np.round(np.degrees(self.flexion), 9)

    def force(self, name: str) -> np.ndarray:
        return self.forces[:, self.element_names.index(name)]

    def nonphysical(self, i: int) -> list[str]:
        """Names of the elements in a state the rigid model cannot carry, at pose i."""
        return [n for n, f in zip(self.element_names, self.forces[i]) if f < -SIGN_TOL]

    def _file(self, x):
        return mirror(x) if self.mirrored else np.asarray(x)

    @property
    def _sign(self) -> float:
        """Mirroring in Z reverses ab/adduction and rotation (M Rx(b) M = Rx(-b), M Ry(g) M = Ry(-g))."""
        return -1.0 if self.mirrored else 1.0

    def _file_rotation(self, r):
        return MIRROR @ r @ MIRROR if self.mirrored else r

    def to_dict(self) -> dict:
        return {
            "knee": self.knee,
            "frame": "knee file frame: femur fixed, tibia pose x_femur = p + R x_tibia; mm"
                     + (" (left knee)" if self.mirrored else ""),
            "load": {"Fx_N": self.load.force, "point_tibia_mm": (self._file(np.asarray(self.load.point_tibia)) * 1e3).tolist()},
            "reachable_flexion_deg": [math.degrees(v) for v in self.reachable],
            "reachable_flexion": self.reachable_text,
            "flexion_deg": self.flexion_deg.tolist(),
            "forces_N": {n: self.forces[:, i].tolist() for i, n in enumerate(self.element_names)},
            "force_magnitudes_N": {n: np.abs(self.forces[:, i]).tolist()
                                   for i, n in enumerate(self.element_names)},
            "sign_convention": "ligaments positive in tension, contacts positive in compression",
            "Mz_Nm": self.moment.tolist(),
            "pose": [{"flexion_deg": math.degrees(p.flexion), "R": self._file_rotation(p.R).tolist(),
                      "p_mm": (self._file(p.p) * 1e3).tolist(),
                      "beta_deg": math.degrees(p.beta) * self._sign, "gamma_deg": math.degrees(p.gamma) * self._sign,
                      "closure_residual_mm": p.closure_residual * 1e3} for p in self.poses],
            "flags": self.flags,
            "davies": self.davies,
            "equilibrium_residual": float(np.max(self.equilibrium_residual)),
        }


def physical_flags(names, kinds, forces) -> list[str]:
    flags = []
    for n, k, f in zip(names, kinds, forces):
        if f < -SIGN_TOL:
            state = "compression" if k == "ligament" else "tension"
            flags.append(f"{n} in {state} ({f:.1f} N): not physical for a {k}")
    return flags


def _batch_davies(knee, poses, load):
    """Davies' method at every pose at once: one topology, so one stack of A_N matrices."""
    stack = network_stack(knee, poses, load)
    network = stack.network(0)
    q_a, _ = expand_to_actions(network.graph.cutset_matrix(), list(stack.counts))
    a_n = (q_a[None, :, None, :] * stack.wrenches[:, None, :, :]).reshape(len(poses), LAMBDA * q_a.shape[0], -1)
    ranks = batch_rank(a_n)
    col = network.column(LOAD_FORCE)
    primary = choose_primaries(a_n[0], [col], int(ranks[0]))
    bad = np.flatnonzero((ranks != ranks[0]) | (batch_rank(np.delete(a_n, col, axis=2)) < ranks))
    if len(bad) or len(primary) != 1:
        at = math.degrees(poses[int(bad[0]) if len(bad) else 0].flexion)
        raise StaticsError(f"knee '{knee.name}': the statics are not determined by the drawer force at "
                           f"{at:g} deg (singular pose)")
    psi = solve_secondary(a_n, primary, np.full((len(poses), 1), load.force))
    forces = np.einsum("mec,mc->me", stack.extraction, psi)
    residual = np.max(np.abs(body_residuals(stack, psi)), axis=(1, 2))
    info = {"rows": a_n.shape[1], "cols": a_n.shape[2], "rank": int(ranks[0]),
            "primary": [network.action_labels[j] for j in primary], "bodies": len(network.bodies),
            "couplings": len(network.couplings)}
    return forces, psi[:, network.column(LOAD_MOMENT)], residual, info


def body_residuals(stack, psi) -> np.ndarray:
    """Net wrench on every body (m, bodies, 6) for action magnitudes psi (m, C)."""
    out = np.zeros((psi.shape[0], len(stack.bodies), 6))
    ends = np.cumsum((0,) + stack.counts)
    for i, (_, tail, head, _) in enumerate(stack.couplings):
        w = np.einsum("mjc,mc->mj", stack.wrenches[:, :, ends[i]:ends[i + 1]], psi[:, ends[i]:ends[i + 1]])
        out[:, head] += w
        out[:, tail] -= w
    return out


def simulate(knee: KneeGeometry, flexion, load: DrawerLoad = DrawerLoad(),
             motion: KneeMotion | None = None) -> Simulation:
    """Forces in every element under the drawer load at each flexion angle [rad].

    Parameters
    ----------
    knee : KneeGeometry
        The knee (SI units; a left knee already mirrored to a right-knee frame by the loader).
    flexion : array_like, shape (n,)
        Flexion angles [rad] inside the knee's reachable range.
    load : DrawerLoad
        The anterior drawer force [N] and where it acts (tibia frame [m]).
    motion : KneeMotion, optional
        The traced passive motion, if already at hand.

    Returns
    -------
    Simulation
        Poses, signed forces (n, 5) [N] (ligaments + in tension, contacts + in compression),
        Mz (n,) [N m], the Davies matrix facts and the non-physical flags.
    """
    motion = motion or KneeMotion(knee)
    thetas = np.atleast_1d(np.asarray(flexion, dtype=float))
    poses = motion.poses(thetas)
    kinds = tuple("ligament" if isinstance(e, Ligament) else "contact" for e in knee.elements)
    forces, moments, residuals, info = _batch_davies(knee, poses, load)
    flags = [physical_flags(knee.element_names, kinds, f) for f in forces]
    return Simulation(knee.name, thetas, poses, knee.element_names, kinds, forces, moments, load, info,
                      residuals, motion.reachable_range, flags, motion.branch.range_text(), knee.mirrored)
