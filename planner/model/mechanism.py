"""The knee as a coupling network, and the drawer load.

Bodies: femur (fixed, node 0), tibia (node 1), and one rigid link per ``link`` element
(ligament fibres, and the centre-to-centre link of a ``sphere_on_sphere`` contact).
Couplings: a spherical pair at each end of every link (3 force unknowns), a direct
femur-tibia coupling for every other element (1 unknown: e.g. a ``sphere_on_plane``
contact's normal force), and the two external actions of the drawer test on the tibia: a
force Fx of given line and a moment Mz of given axis.  Which kind is which, and the lines of
the element forces, come from :mod:`planner.model.elements`.

Signs: ligaments positive in tension, contacts positive in compression, Fx positive
anterior (along the tibial X axis), Mz the moment on the tibia about the femoral Z axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from anatomy import KneeGeometry

from . import elements as el
from .kinematics import ElementModel, Pose, element_model
from .screws import force_rows, force_wrench, moment_wrench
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


def _model(knee: KneeGeometry, elements) -> ElementModel:
    return element_model(knee) if elements is None else ElementModel(elements, knee.reference_flexion)


def element_lines(knee: KneeGeometry, pose: Pose, frame: Frame = Frame(), elements=None):
    """For every element: (unit direction of its positive force on the tibia, a point of its line)."""
    u, x = el.lines(_model(knee, elements).groups, pose.R, pose.p, len(elements or knee.elements))
    return list(zip(frame.vector(u), frame.point(x)))


def element_wrenches(knee, pose, frame: Frame = Frame(), elements=None) -> np.ndarray:
    """(6, n) unit wrenches on the tibia of a positive force in each element."""
    return np.stack([force_wrench(u, x) for u, x in element_lines(knee, pose, frame, elements)], axis=1)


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
    extraction: np.ndarray  # (n_elements, C): element forces = extraction @ psi
    links: tuple = ()  # (name of the link's tibial pair, unit direction of the link) per link element

    def element_forces(self, psi: np.ndarray) -> np.ndarray:
        return self.extraction @ psi

    def link_transverse(self, psi: np.ndarray) -> float:
        """Largest force component across a link (zero for a two-force member) [N]."""
        worst = 0.0
        for name, u in self.links:
            c = self.network.coupling(name)
            f = force_rows(c.wrenches) @ psi[self.network.columns(name)]
            worst = max(worst, float(np.linalg.norm(f - (f @ u) * u)))
        return worst


def knee_network(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                 frame: Frame = Frame(), elements=None) -> KneeNetwork:
    """Coupling network of the knee at a pose, with the drawer load.

    ``elements`` (default the knee's five) may hold any ligament/contact elements, e.g. two
    ACL bundles; the network is then statically indeterminate.
    """
    elements = knee.elements if elements is None else tuple(elements)
    lines_ = element_lines(knee, pose, Frame(), elements)  # femur frame; re-expressed below
    bodies, couplings, extract, links = ["femur", "tibia"], [], [], []
    for e, (u_femur, x) in zip(elements, lines_):
        u = frame.vector(u_femur)
        if el.kind_of(e).link:
            link = len(bodies)
            bodies.append(f"{e.name} link")
            _, f_fem = el.link_ends(e)
            couplings.append(_spherical(f"{e.name}@femur", FEMUR, link, f_fem, frame))
            couplings.append(_spherical(f"{e.name}@tibia", link, TIBIA, x, frame))
            extract.append((len(couplings) - 1, force_rows(couplings[-1].wrenches).T @ u))
            links.append((couplings[-1].name, u))
        else:
            couplings.append(Coupling(e.name, FEMUR, TIBIA, force_wrench(u, frame.point(x))[:, None], "contact"))
            extract.append((len(couplings) - 1, np.ones(1)))
    w_f, w_m = load_wrenches(pose, load, frame)
    couplings.append(Coupling(LOAD_FORCE, FEMUR, TIBIA, w_f[:, None], "force"))
    couplings.append(Coupling(LOAD_MOMENT, FEMUR, TIBIA, w_m[:, None], "moment"))
    network = CouplingNetwork(tuple(bodies), tuple(couplings))
    extraction = np.zeros((len(elements), sum(network.action_counts)))
    for i, (c, row) in enumerate(extract):
        extraction[i, network.columns(couplings[c].name)] = row
    return KneeNetwork(network, tuple(e.name for e in elements), extraction, tuple(links))


def tibia_equilibrium(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                      frame: Frame = Frame()) -> tuple[np.ndarray, float]:
    """Direct 6x6 solve of the tibia's equilibrium: (element forces (5,), Mz) -- a check on Davies."""
    w_e = element_wrenches(knee, pose, frame)
    w_f, w_m = load_wrenches(pose, load, frame)
    sol = np.linalg.solve(np.column_stack([w_e, w_m]), -load.force * w_f)
    return sol[:5], float(sol[5])
