"""The knee as a coupling network, and the drawer load.

Bodies: femur (fixed, node 0), tibia (node 1), and one rigid link per ligament fibre and per
``sphere_on_sphere`` contact (its centre-to-centre link).  Couplings: a spherical pair at
each end of every link (3 force unknowns), a ``sphere_on_plane`` contact directly from the
femur to the tibia (1 unknown: the normal force), and the two external actions of the
drawer test, applied to the tibia: a force Fx of given line and a moment Mz of given axis.

Signs: ligaments positive in tension, contacts positive in compression, Fx positive
anterior (along the tibial X axis), Mz the moment on the tibia about the femoral Z axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from anatomy import KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere

from .kinematics import Pose
from .screws import force_wrench, moment_wrench
from .statics import Coupling, CouplingNetwork

FEMUR, TIBIA = 0, 1
LOAD_FORCE, LOAD_MOMENT = "Fx", "Mz"


@dataclass(frozen=True)
class DrawerLoad:
    """Anterior drawer: a force along the tibial anterior axis at a tibial point, and the
    moment Mz about the femoral Z axis that locks flexion (solved for)."""

    force: float = 110.0  # [N], positive anterior on the tibia
    point_tibia: tuple = (0.0, 0.0, 0.0)  # [m]
    direction_tibia: tuple = (1.0, 0.0, 0.0)
    moment_axis_femur: tuple = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Frame:
    """Where the common frame of the wrenches sits: x_common = translation + rotation x_femur."""

    rotation: np.ndarray = None
    translation: np.ndarray = None

    def point(self, x):
        x = np.asarray(x, dtype=float)
        if self.rotation is None:
            return x
        return self.translation + x @ self.rotation.T

    def vector(self, v):
        v = np.asarray(v, dtype=float)
        return v if self.rotation is None else v @ self.rotation.T


def _link_ends(e):
    """(tibial point in tibia frame, femoral point in femur frame) of a link element."""
    if isinstance(e, Ligament):
        return e.tibia, e.femur
    return e.tibial_centre_tibia, e.sphere_centre_femur


def element_lines(knee: KneeGeometry, pose: Pose, frame: Frame = Frame()):
    """For every element: (unit direction of its positive force on the tibia, a point of its line)."""
    out = []
    for e in knee.elements:
        if isinstance(e, (Ligament, SphereOnSphere)):
            t_tib, f_fem = _link_ends(e)
            t = pose.tibia2femur(t_tib)
            u = (f_fem - t) / np.linalg.norm(f_fem - t)
            # ligament tension pulls the tibia towards the femur; for a sphere inside a
            # concave tibial sphere, compression pushes the tibial centre towards the femoral one
            out.append((frame.vector(u), frame.point(t)))
        elif isinstance(e, SphereOnPlane):
            n_f = pose.R @ e.plane_normal_tibia
            contact = e.sphere_centre_femur - e.radius * n_f
            out.append((frame.vector(-n_f), frame.point(contact)))  # compression pushes tibia distally
        else:  # pragma: no cover
            raise TypeError(type(e))
    return out


def element_wrenches(knee, pose, frame: Frame = Frame()) -> np.ndarray:
    """(6, 5) unit wrenches on the tibia of a positive force in each element."""
    return np.stack([force_wrench(u, x) for u, x in element_lines(knee, pose, frame)], axis=1)


def load_wrenches(pose: Pose, load: DrawerLoad, frame: Frame = Frame()) -> tuple[np.ndarray, np.ndarray]:
    """Unit wrenches on the tibia of Fx and Mz."""
    d = pose.R @ np.asarray(load.direction_tibia, dtype=float)
    d = d / np.linalg.norm(d)
    x = pose.tibia2femur(np.asarray(load.point_tibia, dtype=float))
    axis = np.asarray(load.moment_axis_femur, dtype=float)
    return force_wrench(frame.vector(d), frame.point(x)), moment_wrench(frame.vector(axis / np.linalg.norm(axis)))


def _spherical(name, tail, head, point, frame):
    """Three unit forces along the common frame's axes through the pair's centre."""
    axes = frame.vector(np.eye(3))
    return Coupling(name, tail, head, force_wrench(axes, np.broadcast_to(frame.point(point), (3, 3))).T)


@dataclass(frozen=True)
class KneeNetwork:
    network: CouplingNetwork
    element_names: tuple[str, ...]
    # per element: ("link", coupling name of its tibial spherical pair, unit u) or ("contact", name)
    extraction: tuple

    def _pair_force(self, coupling: str, psi: np.ndarray) -> np.ndarray:
        """Force vector (common frame) that a spherical pair transmits to its head body."""
        c = next(c for c in self.network.couplings if c.name == coupling)
        return c.wrenches[3:, :] @ psi[self.network.columns(coupling)]

    def element_forces(self, psi: np.ndarray) -> np.ndarray:
        forces = []
        for kind, coupling, u in self.extraction:
            if kind == "link":
                forces.append(float(self._pair_force(coupling, psi) @ u))
            else:
                forces.append(float(psi[self.network.columns(coupling)][0]))
        return np.array(forces)

    def link_transverse(self, psi: np.ndarray) -> float:
        """Largest force component across a link (zero for a two-force member) [N]."""
        worst = 0.0
        for kind, coupling, u in self.extraction:
            if kind == "link":
                f = self._pair_force(coupling, psi)
                worst = max(worst, float(np.linalg.norm(f - (f @ u) * u)))
        return worst


def knee_network(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                 frame: Frame = Frame(), elements=None) -> KneeNetwork:
    """Coupling network of the knee at a pose, with the drawer load.

    ``elements`` (default the knee's five) may hold any ligament/contact elements, e.g. two
    ACL bundles; the network is then statically indeterminate.
    """
    elements = knee.elements if elements is None else tuple(elements)
    bodies = ["femur", "tibia"]
    couplings = []
    extraction = []
    for e in elements:
        if isinstance(e, (Ligament, SphereOnSphere)):
            link = len(bodies)
            bodies.append(f"{e.name} link")
            t_tib, f_fem = _link_ends(e)
            t = pose.tibia2femur(t_tib)
            couplings.append(_spherical(f"{e.name}@femur", FEMUR, link, f_fem, frame))
            couplings.append(_spherical(f"{e.name}@tibia", link, TIBIA, t, frame))
            u = frame.vector((f_fem - t) / np.linalg.norm(f_fem - t))
            extraction.append(("link", f"{e.name}@tibia", u))
        elif isinstance(e, SphereOnPlane):
            n_f = pose.R @ e.plane_normal_tibia
            contact = e.sphere_centre_femur - e.radius * n_f
            w = force_wrench(frame.vector(-n_f), frame.point(contact))[:, None]
            couplings.append(Coupling(e.name, FEMUR, TIBIA, w, "contact"))
            extraction.append(("contact", e.name, None))
        else:  # pragma: no cover
            raise TypeError(type(e))
    w_f, w_m = load_wrenches(pose, load, frame)
    couplings.append(Coupling(LOAD_FORCE, FEMUR, TIBIA, w_f[:, None], "force"))
    couplings.append(Coupling(LOAD_MOMENT, FEMUR, TIBIA, w_m[:, None], "moment"))
    return KneeNetwork(CouplingNetwork(tuple(bodies), tuple(couplings)),
                       tuple(e.name for e in elements), tuple(extraction))


def tibia_equilibrium(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                      frame: Frame = Frame()) -> tuple[np.ndarray, float]:
    """Direct 6x6 solve of the tibia's equilibrium: (element forces (5,), Mz) -- a check on Davies."""
    w_e = element_wrenches(knee, pose, frame)
    w_f, w_m = load_wrenches(pose, load, frame)
    sol = np.linalg.solve(np.column_stack([w_e, w_m]), -load.force * w_f)
    return sol[:5], float(sol[5])
