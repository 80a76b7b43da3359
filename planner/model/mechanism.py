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


@dataclass(frozen=True)
class NetworkStack:
    """The knee's coupling network at m poses of one topology: the couplings (names, bodies,
    action counts) once, their unit action wrenches per pose."""

    bodies: tuple[str, ...]
    couplings: tuple[tuple[str, int, int, str], ...]  # (name, tail, head, kind)
    counts: tuple[int, ...]
    wrenches: np.ndarray  # (m, 6, C) in the common frame
    extraction: np.ndarray  # (m, n_elements, C): element forces = extraction @ psi
    element_names: tuple[str, ...]
    links: tuple[tuple[str, int], ...]  # (tibial pair name, element index) per link element

    def network(self, k: int = 0) -> CouplingNetwork:
        ends = np.cumsum((0,) + self.counts)
        return CouplingNetwork(self.bodies, tuple(Coupling(n, t, h, self.wrenches[k, :, ends[i]:ends[i + 1]], kind)
                                                  for i, (n, t, h, kind) in enumerate(self.couplings)))


def network_stack(knee: KneeGeometry, poses, load: DrawerLoad = DrawerLoad(), frame: Frame = Frame(),
                  elements=None) -> NetworkStack:
    """Couplings and unit action wrenches of the drawer-test network at every pose (vectorised)."""
    elements = knee.elements if elements is None else tuple(elements)
    model, n, m = _model(knee, elements), len(elements), len(poses)
    lines = [el.lines(model.groups, p.R, p.p, n) for p in poses]
    u, x = frame.vector(np.stack([l[0] for l in lines])), frame.point(np.stack([l[1] for l in lines]))  # (m, n, 3)
    axes = frame.vector(np.eye(3))  # the spherical pairs' three unit forces, rows
    bodies, couplings, blocks, extract, links = ["femur", "tibia"], [], [], [], []
    for i, e in enumerate(elements):
        if el.kind_of(e).link:  # a link body with a spherical pair at each end
            bodies.append(f"{e.name} link")
            f_fem = np.broadcast_to(frame.point(el.link_ends(e)[1]), (m, 3, 3))
            couplings += [(f"{e.name}@femur", FEMUR, len(bodies) - 1, "spherical"), (f"{e.name}@tibia", len(bodies) - 1, TIBIA, "spherical")]
            blocks += [force_wrench(np.broadcast_to(axes, (m, 3, 3)), f_fem), force_wrench(np.broadcast_to(axes, (m, 3, 3)), np.repeat(x[:, i, None, :], 3, axis=1))]
            extract += [None, (i, u[:, i] @ axes.T)]
            links.append((couplings[-1][0], i))
        else:  # one normal force, directly between femur and tibia
            couplings.append((e.name, FEMUR, TIBIA, "contact"))
            blocks.append(force_wrench(u[:, i], x[:, i])[:, None, :])
            extract.append((i, np.ones((m, 1))))
    loads = [load_wrenches(p, load, frame) for p in poses]
    couplings += [(LOAD_FORCE, FEMUR, TIBIA, "force"), (LOAD_MOMENT, FEMUR, TIBIA, "moment")]
    blocks += [np.stack([w[0] for w in loads])[:, None, :], np.stack([w[1] for w in loads])[:, None, :]]
    extract += [None, None]
    counts = tuple(b.shape[1] for b in blocks)
    ends = np.cumsum((0,) + counts)
    ext = np.zeros((m, n, ends[-1]))
    for c, item in enumerate(extract):
        if item is not None:
            ext[:, item[0], ends[c]:ends[c + 1]] = item[1]
    return NetworkStack(tuple(bodies), tuple(couplings), counts, np.concatenate(blocks, axis=1).transpose(0, 2, 1),
                        ext, tuple(e.name for e in elements), tuple(links))


def knee_network(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                 frame: Frame = Frame(), elements=None) -> KneeNetwork:
    """Coupling network of the knee at a pose, with the drawer load.

    ``elements`` (default the knee's five) may hold any ligament/contact elements, e.g. two
    ACL bundles; the network is then statically indeterminate.
    """
    stack = network_stack(knee, [pose], load, frame, elements)
    ext = stack.extraction[0]
    network = stack.network(0)
    links = tuple((name, force_rows(network.coupling(name).wrenches) @ ext[i, network.columns(name)])
                  for name, i in stack.links)
    return KneeNetwork(network, stack.element_names, ext, links)


def tibia_equilibrium(knee: KneeGeometry, pose: Pose, load: DrawerLoad = DrawerLoad(),
                      frame: Frame = Frame()) -> tuple[np.ndarray, float]:
    """Direct 6x6 solve of the tibia's equilibrium: (element forces (5,), Mz) -- a check on Davies."""
    w_e = element_wrenches(knee, pose, frame)
    w_f, w_m = load_wrenches(pose, load, frame)
    sol = np.linalg.solve(np.column_stack([w_e, w_m]), -load.force * w_f)
    return sol[:5], float(sol[5])
