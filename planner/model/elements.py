"""The element model, written once for numpy and CasADi (see :mod:`planner.model.backend`).

Each element kind (ligament fibre, sphere_on_plane, sphere_on_sphere) is one :class:`Kind`:
its parameters (in the order of the flat geometry vector the CasADi Functions take), its
closure residual h and the line of its unit force on the tibia.  Everything else -- the
kinematics' Jacobian, the Davies network, the native and reconstructed batches, the CasADi
Functions -- is derived from these two functions.  Adding a contact kind means adding one
:class:`Kind` here (and its parser in :mod:`anatomy.io`).

Residual h: a ligament's stretch |f - t| - L; a sphere on a plane's gap n.(c - q) - r; a
sphere in a concave sphere: the centre distance minus (R_t - r), as a link.  ``work_sign``
relates h to the element's unit wrench $ and the tibia's twist T: dh = -work_sign ($ . T).
A positive ligament force resists stretching (+1); a positive contact force resists the
closing of the gap (-1).  ``link`` kinds are two-force links with a spherical pair at each
end in the Davies network; the others act directly between femur and tibia.

The pose: x_femur = p + R x_tibia, R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from anatomy import KneeGeometry

from .backend import NUMPY


def rotation(ops, theta, beta, gamma, theta_ref=0.0):
    """R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma) in either namespace."""
    a = -(theta - theta_ref)
    ca, sa, cb, sb, cg, sg = ops.cos(a), ops.sin(a), ops.cos(beta), ops.sin(beta), ops.cos(gamma), ops.sin(gamma)
    rz = ops.matrix([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    rx = ops.matrix([[1.0, 0.0, 0.0], [0.0, cb, -sb], [0.0, sb, cb]])
    ry = ops.matrix([[cg, 0.0, sg], [0.0, 1.0, 0.0], [-sg, 0.0, cg]])
    return ops.matmul(ops.matmul(rz, rx), ry)


def _link(ops, r, p, q):
    """A two-force link from the tibial anchor to the femoral one: h = |f - t| - L, force along f - t at t."""
    t = ops.transform(r, p, q["tibial"])
    d = q["femoral"] - t
    dist = ops.sqrt(ops.dot(d, d))
    return dist - q["length"], ops.scale_rows(1.0 / dist, d), t


def _plane(ops, r, p, q):
    """A femoral sphere on a tibial plane: h = n.(c - q) - r (the gap), force -n at the contact point."""
    n_f = ops.rotate(r, q["normal"])
    gap = ops.dot(n_f, q["centre"] - ops.transform(r, p, q["point"])) - q["radius"]
    return gap, -n_f, q["centre"] - ops.scale_rows(q["radius"], n_f)


def cylinder_path(ops, y, z, radius):
    """The shortest path from y to z (rows, in a cylinder's frame: axis along z) that does not enter the
    cylinder of the given radius, and its gradient in y (rows).

    Where the straight segment passes through the cylinder the path is tangent segment, helix, tangent
    segment; unrolled onto the tangent plane it is a straight line, so its length is
    L = sqrt((a_y + R phi + a_z)^2 + dz^2), a = sqrt(rho^2 - R^2) the tangent lengths of the projections,
    phi = |psi_y - psi_z| - acos(R / rho_y) - acos(R / rho_z) the arc on the circle, dz the axial offset.
    phi > 0 is exactly the straight segment entering the cylinder; at phi = 0 both forms agree with their
    first derivatives.  An end inside the cylinder gives the straight line (as OpenSim does).
    The gradient: the unit tangent of the unrolled line, (s t, dz) / L with t = (a / rho) e_rho +
    sign(dpsi) (R / rho) e_psi on the projection."""
    y0, y1, y2, z0, z1, z2 = y[:, 0], y[:, 1], y[:, 2], z[:, 0], z[:, 1], z[:, 2]
    d0, d1, d2 = y0 - z0, y1 - z1, y2 - z2
    straight = ops.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    ry, rz = ops.sqrt(y0 * y0 + y1 * y1), ops.sqrt(z0 * z0 + z1 * z1)
    ay, az = ops.sqrt(ops.fmax(ry * ry - radius * radius, 0.0)), ops.sqrt(ops.fmax(rz * rz - radius * radius, 0.0))
    dpsi = ops.atan2(z0 * y1 - z1 * y0, z0 * y0 + z1 * y1)  # psi_y - psi_z in (-pi, pi]
    phi = ops.fabs(dpsi) - ops.acos(ops.fmin(radius / ry, 1.0)) - ops.acos(ops.fmin(radius / rz, 1.0))
    wrapped = (phi > 0.0) * (ry > radius) * (rz > radius)
    s = ay + az + radius * phi
    lw = ops.sqrt(s * s + d2 * d2)
    sigma = ops.if_else(dpsi >= 0.0, 1.0, -1.0)
    tx = (ay * y0 - sigma * radius * y1) / (ry * ry)
    ty = (ay * y1 + sigma * radius * y0) / (ry * ry)
    length = ops.if_else(wrapped, lw, straight)
    grad = ops.columns([ops.if_else(wrapped, s * tx / lw, d0 / straight), ops.if_else(wrapped, s * ty / lw, d1 / straight),
                        ops.if_else(wrapped, d2 / lw, d2 / straight)])
    return length, grad


def _to_object(ops, q, v):
    """Rows v (femur frame) in the wrap object's frame (its centre and axis rows in the same frame)."""
    w = v - q["centre"]
    return ops.columns([ops.dot(q["axis_x"], w), ops.dot(q["axis_y"], w), ops.dot(q["axis_z"], w)])


def _from_object(ops, q, g):
    """Directions g (rows, the object's frame) back in the frame of its axes."""
    return (ops.scale_rows(g[:, 0], q["axis_x"]) + ops.scale_rows(g[:, 1], q["axis_y"]) +
            ops.scale_rows(g[:, 2], q["axis_z"]))


def _cylinder_femur(ops, r, p, q):
    """A fibre wrapping over a cylinder fixed in the femur: h = path length - L; the tibia feels the
    tension along its own free segment, at its insertion (the unit force is -dL/dx)."""
    x = ops.transform(r, p, q["tibial"])
    length, g = cylinder_path(ops, _to_object(ops, q, x), _to_object(ops, q, q["femoral"]), q["radius"])
    return length - q["length"], -_from_object(ops, q, g), x


def _ellipsoid_ends(ops, r, p, q):
    """(tibial insertion, femoral insertion seen from the tibia) of fibres over tibial ellipsoids, in their frames."""
    return _to_object(ops, q, q["tibial"]), _to_object(ops, q, ops.untransform(r, p, q["femoral"]))


def _ellipsoid_tibia(ops, r, p, q):
    """A fibre wrapping over an ellipsoid fixed in the tibia (:mod:`planner.model.ellipsoid_wrap`): h = path
    length - L, the path found in the ellipsoid's frame from the tibial insertion and the femoral one seen
    from the tibia; the tibia (with its ellipsoid) feels the tension along the femoral free segment, at the
    femoral insertion: the unit force is dL/df."""
    from .ellipsoid_wrap import path_terms, symbolic_path

    a, b = _ellipsoid_ends(ops, r, p, q)
    length, g = path_terms(a, b, q["semi"]) if ops.name == "numpy" else symbolic_path(ops, a, b, q["semi"])
    return length - q["length"], ops.rotate(r, _from_object(ops, q, g)), q["femoral"]


@dataclass(frozen=True)
class Kind:
    """One element kind: (role, attribute of the anatomy type, size) per parameter, and the model."""

    name: str
    params: tuple[tuple[str, str, int], ...]
    evaluate: Callable  # (ops, R, p, params) -> (residual h (k,), force directions (k, 3), points (k, 3))
    work_sign: float
    link: bool

    def values(self, element) -> dict:
        """The element's parameters by role (numpy, SI)."""
        return {role: np.asarray(getattr(element, attr), dtype=float) for role, attr, _ in self.params}


LINK = (("tibial", "tibia", 3), ("femoral", "femur", 3), ("length", "length", 1))
KINDS = {
    "ligament": Kind("ligament", LINK, _link, +1.0, True),
    "sphere_on_sphere": Kind("sphere_on_sphere", (("tibial", "tibial_centre_tibia", 3),
                                                  ("femoral", "sphere_centre_femur", 3),
                                                  ("length", "centre_distance", 1)),
                             _link, +1.0, True),
    "sphere_on_plane": Kind("sphere_on_plane", (("centre", "sphere_centre_femur", 3), ("point", "plane_point_tibia", 3),
                                                ("normal", "plane_normal_tibia", 3), ("radius", "radius", 1)),
                            _plane, -1.0, False),
    # an elastic fibre's path over a wrap object (the compliant knee's fibres only; not a Davies link)
    "cylinder_femur": Kind("cylinder_femur", LINK + (("centre", "wrap_centre", 3), ("axis_x", "wrap_x", 3),
                                                     ("axis_y", "wrap_y", 3), ("axis_z", "wrap_z", 3),
                                                     ("radius", "wrap_radius", 1)), _cylinder_femur, +1.0, False),
    "ellipsoid_tibia": Kind("ellipsoid_tibia", LINK + (("centre", "wrap_centre", 3), ("axis_x", "wrap_x", 3),
                                                       ("axis_y", "wrap_y", 3), ("axis_z", "wrap_z", 3),
                                                       ("semi", "wrap_semi_axes", 3)), _ellipsoid_tibia, +1.0, False),
}


@dataclass(frozen=True)
class _OverObject:
    """A fibre whose path goes around a wrap object: its insertions, ``length`` (0: h is the path length), and
    the object's centre and axis rows in the frame of the bone it is fixed to."""

    name: str
    femur: np.ndarray
    tibia: np.ndarray
    length: float
    wrap_centre: np.ndarray
    wrap_x: np.ndarray
    wrap_y: np.ndarray
    wrap_z: np.ndarray


@dataclass(frozen=True)
class EllipsoidLink(_OverObject):
    """A fibre over an ellipsoid fixed in the tibia (kind ``ellipsoid_tibia``; the ellipsoid in the tibia frame)."""

    wrap_semi_axes: np.ndarray
    kind: str = "ellipsoid_tibia"


@dataclass(frozen=True)
class WrappedLink(_OverObject):
    """A fibre over a cylinder fixed in the femur (kind ``cylinder_femur``; the cylinder in the femur frame)."""

    wrap_radius: float
    kind: str = "cylinder_femur"


def kind_of(element) -> Kind:
    return KINDS[element.kind]


def link_ends(element) -> tuple[np.ndarray, np.ndarray]:
    """(tibial anchor, tibia frame; femoral anchor, femur frame) of a link element."""
    q = kind_of(element).values(element)
    return q["tibial"], q["femoral"]


@dataclass(frozen=True)
class Group:
    """The elements of one kind, stacked: parameters by role, rows in ``indices`` order."""

    kind: Kind
    indices: tuple[int, ...]
    params: dict


def groups_numpy(elements) -> tuple[Group, ...]:
    """Elements grouped by kind with stacked numpy parameters ((k, 3) points, (k,) scalars)."""
    out = []
    for name, kind in KINDS.items():
        idx = tuple(i for i, e in enumerate(elements) if e.kind == name)
        if idx:
            vals = [kind.values(elements[i]) for i in idx]
            params = {role: (np.array([v[role] for v in vals]) if size == 3 else np.array([float(v[role]) for v in vals]))
                      for role, _, size in kind.params}
            out.append(Group(kind, idx, params))
    return tuple(out)


def geometry_size(kinds) -> int:
    return sum(size for k in kinds for _, _, size in KINDS[k].params)


def geometry_layout(knee: KneeGeometry, elements=None) -> list[tuple[str, str, int]]:
    """(element name, attribute, size) in the order of the flat geometry vector (then theta_ref)."""
    elements = knee.elements if elements is None else elements
    return [(e.name, attr, size) for e in elements for _, attr, size in kind_of(e).params] + [("knee", "reference_flexion", 1)]


def geometry_vector(knee: KneeGeometry, elements=None) -> np.ndarray:
    """The flat geometry vector: every element's parameters in order, then theta_ref [rad]."""
    elements = knee.elements if elements is None else elements
    parts = [np.atleast_1d(np.asarray(getattr(e, attr), dtype=float)) for e in elements for _, attr, _ in kind_of(e).params]
    return np.concatenate(parts + [np.array([knee.reference_flexion])])


def groups_symbolic(ops, kinds, geometry) -> tuple[tuple[Group, ...], object]:
    """Groups whose parameters are slices of a symbolic geometry vector; also theta_ref."""
    per_element, k = [], 0
    for name in kinds:
        d = {}
        for role, _, size in KINDS[name].params:
            d[role] = geometry[k:k + size].T  # a row
            k += size
        per_element.append(d)
    out = []
    for name, kind in KINDS.items():
        idx = tuple(i for i, kn in enumerate(kinds) if kn == name)
        if idx:
            params = {role: ops.ca.vertcat(*[per_element[i][role] for i in idx]) for role, _, _ in kind.params}
            out.append(Group(kind, idx, params))
    return tuple(out), geometry[k]


def evaluate(groups, r, p, n, ops=NUMPY):
    """(closure residuals h (n,), unit force directions (n, 3), points of the force lines (n, 3)),
    in element order: each element's positive force on the tibia."""
    out = [g.kind.evaluate(ops, r, p, g.params) for g in groups]
    idx = [g.indices for g in groups]
    return (ops.gather([o[0] for o in out], idx, n), ops.gather_rows([o[1] for o in out], idx, n),
            ops.gather_rows([o[2] for o in out], idx, n))


def closure(groups, r, p, n, ops=NUMPY):
    """Closure residuals h of all elements, in element order."""
    return evaluate(groups, r, p, n, ops)[0]


def lines(groups, r, p, n, ops=NUMPY):
    """(unit directions (n, 3), points (n, 3)) of each element's positive force on the tibia."""
    return evaluate(groups, r, p, n, ops)[1:]


def work_signs(groups, n) -> np.ndarray:
    return NUMPY.gather([np.full(len(g.indices), g.kind.work_sign) for g in groups], [g.indices for g in groups], n)


def plane_closure(groups, r, p, n, planes, ops):
    """(closure residuals h (n,), plane equations) of CasADi groups whose ellipsoid paths lie in the planes ``planes``
    (unknowns, one per fibre over a tibial ellipsoid in its group's row order; see
    :func:`planner.model.ellipsoid_wrap.plane_terms`); no force lines."""
    from .ellipsoid_wrap import plane_terms

    hs, equations = [], ops.ca.SX(0, 1)
    for g in groups:
        if g.kind.name == "ellipsoid_tibia":
            length, equations = plane_terms(ops, *_ellipsoid_ends(ops, r, p, g.params), g.params["semi"], planes)
            hs.append(length - g.params["length"])
        else:
            hs.append(g.kind.evaluate(ops, r, p, g.params)[0])
    return ops.gather(hs, [g.indices for g in groups], n), equations


def plane_guesses(groups, r, p, ops):
    """The guess's planes of the fibres over tibial ellipsoids (CasADi; empty without any)."""
    from .ellipsoid_wrap import plane_guesses as guesses

    for g in groups:
        if g.kind.name == "ellipsoid_tibia":
            return guesses(ops, *_ellipsoid_ends(ops, r, p, g.params), g.params["semi"])
    return ops.ca.SX(0, 1)
