"""The compliant knee's equilibrium equations for many states at once: the same model as
:mod:`planner.model.compliant` (which writes it for CasADi and IPOPT), with its first and second
derivatives as arrays, so that thousands of states can share one Newton iteration.  The terms of the
straight fibres, contacts, load and graft come from compiled kernels (:mod:`planner.model.kkt_kernel`,
CasADi's derivatives) where they build, else from the numpy form here, written out by hand; the wrapped
paths' from :mod:`planner.model.wrap_terms`.

A state is a held flexion theta and the unknowns z = (q, lambda): q = (beta, gamma, px, py, pz),
lambda the contact forces of closed rigid contacts (gap = 0).  The equations are

    r_q = grad Pi(q) - sum_j lambda_j grad gap_j(q) = 0,      r_lambda = gap(q) = 0,

with Pi the potential of the fibres (Blankevoort law), the dead drawer force F along d at the
tibial load point P and the joint compression C along c; the Jacobian is the KKT matrix
[[H - sum lambda_j grad^2 gap_j, -grad gap^T], [grad gap, 0]].  The tests check every term
against CasADi's automatic derivatives of the same model.

Geometry: a tibial point x(q) = p + R(theta, beta, gamma) t, R = Rz(-(theta - theta_ref)) Rx(beta)
Ry(gamma); a fibre's length L = |x(t) - f| has gradient u^T dx/dq and Hessian
(dx^T (I - u u^T) dx) / L + sum_k u_k d^2 x_k (u the unit vector from f to x).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from . import fibres as law
from . import kkt_kernel
from . import wrap_terms as _wraps
from .row_kernels import Constants
from .batch_newton import (GAP_STIFFNESS, LINE_SEARCH_STEPS, NEWTON_MAX_ITER, NEWTON_TOL,  # noqa: F401 (the batch's names)
                           newton, reduced_min_eigenvalues, residual_scale)
from .wrap_terms import Ellipsoids, Wrapped, angle_block as _angle_block


def _rx_ry(beta, gamma) -> np.ndarray:
    """A = Rx(beta) Ry(gamma) and its derivatives A_b, A_g, A_bb, A_bg, A_gg: (M, 6, 3, 3), closed forms."""
    cb, sb, cg, sg = np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    a = np.zeros((len(beta), 6, 3, 3))
    rows = (  # (row 0, row 1, row 2) of each matrix; None: a zero row
        ((cg, 0, sg), (sb * sg, cb, -sb * cg), (-cb * sg, sb, cb * cg)),
        (None, (cb * sg, -sb, -cb * cg), (sb * sg, cb, -sb * cg)),
        ((-sg, 0, cg), (sb * cg, 0, sb * sg), (-cb * cg, 0, -cb * sg)),
        (None, (-sb * sg, -cb, sb * cg), (cb * sg, -sb, -cb * cg)),
        (None, (cb * cg, 0, cb * sg), (sb * cg, 0, sb * sg)),
        ((-cg, 0, -sg), (-sb * sg, 0, sb * cg), (cb * sg, 0, -cb * cg)),
    )
    for k, mat in enumerate(rows):
        for i, row in enumerate(mat):
            for j, v in enumerate(row or ()):
                if isinstance(v, np.ndarray):  # 0: stays zero
                    a[:, k, i, j] = v
    return a


class Rotations:
    """R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma) and its first and second derivatives in
    (beta, gamma), stacked: ``mats`` (M, 6, 3, 3) = (R, R_b, R_g, R_bb, R_bg, R_gg)."""

    def __init__(self, mats, angles=None):
        self.mats = mats
        self.angles = angles  # (M, 3): -(theta - theta_ref), beta, gamma, where known
        self.r, self.b, self.g, self.bb, self.bg, self.gg = (mats[:, k] for k in range(6))

    @classmethod
    def of(cls, theta, q, theta_ref):
        ang = -(np.asarray(theta, float) - theta_ref)
        c, s = np.cos(ang)[:, None, None], np.sin(ang)[:, None, None]
        a = _rx_ry(q[:, 0], q[:, 1])
        mats = np.empty_like(a)
        mats[:, :, 0] = c * a[:, :, 0] - s * a[:, :, 1]  # Rz on the left mixes rows 0 and 1
        mats[:, :, 1] = s * a[:, :, 0] + c * a[:, :, 1]
        mats[:, :, 2] = a[:, :, 2]
        return cls(mats, np.column_stack([np.broadcast_to(ang, len(q)), q[:, 0], q[:, 1]]))

    def apply(self, v):
        """(R v, R_b v, R_g v, R_bb v, R_bg v, R_gg v) for v (3,) or (M, 3)."""
        if np.ndim(v) == 1:  # one gemm (a broadcast matmul of small matrices is several times slower)
            out = (self.mats.reshape(-1, 3) @ np.asarray(v, float)).reshape(len(self.mats), 6, 3)
        else:
            out = np.einsum("mkij,mj->mki", self.mats, v)
        return [out[:, k] for k in range(6)]


def plane_gap(rot: Rotations, p, centre, point, normal, radius):
    """(gap, grad, hess) of a femoral sphere on a tibial plane: gap = (R n) . (c - p) - n . point - r."""
    rn = rot.apply(normal)
    w = centre - p
    gap = np.einsum("mi,mi->m", rn[0], w) - float(normal @ point) - radius
    grad = np.concatenate([np.einsum("mi,mi->m", rn[1], w)[:, None], np.einsum("mi,mi->m", rn[2], w)[:, None], -rn[0]],
                          axis=1)
    hess = np.zeros((len(gap), 5, 5))
    _angle_block(hess, w, rn)
    hess[:, 0, 2:5] = hess[:, 2:5, 0] = -rn[1]
    hess[:, 1, 2:5] = hess[:, 2:5, 1] = -rn[2]
    return gap, grad, hess


@dataclass(frozen=True)
class Fixed:
    """The parts of the knee that every state shares: fibres (nf), contacts, load point, compression.
    The straight fibres are stacked in ``femur`` ... ``k``; those over a femoral cylinder in ``wrapped``;
    ``order`` puts (straight, wrapped) back in the knee's fibre order."""

    femur: np.ndarray  # (ns, 3)
    tibia: np.ndarray  # (ns, 3)
    slack: np.ndarray  # (ns,)
    k: np.ndarray  # (ns,) [N per unit strain]
    contacts: tuple  # the knee's contact elements (sphere_on_plane / sphere_on_sphere)
    load_point: np.ndarray  # tibia frame
    compression: float
    theta_ref: float
    wrapped: Wrapped | None = None
    order: np.ndarray | None = None  # (nf,): fibre i of the knee is column order[i] of (straight, wrapped, ellipsoids)
    ellipsoids: Ellipsoids | None = None

    @functools.cached_property
    def kernel_columns(self) -> tuple:
        """(the joint kernel's, the straight fibres' kernel's) constants as the compiled kernels take them, made once
        (:mod:`planner.model.kkt_kernel`)."""
        return (Constants([kkt_kernel.constants(self)]),
                Constants([self.femur, self.tibia, self.slack[:, None], self.k[:, None]]))

    @functools.cached_property
    def length_columns(self) -> dict:
        """The strands' constants as the length kernels take them, made once
        (:func:`planner.model.length_kernels.constants`)."""
        from .length_kernels import constants

        return constants(self)

    @classmethod
    def of(cls, knee, fibres):
        from .compliant import fibre_elements

        kinds = [e.kind for e in fibre_elements(fibres, knee.wraps)]
        straight = [f for f, kd in zip(fibres, kinds) if kd == "ligament"]
        over = [(f, knee.wraps[f.wrap]) for f, kd in zip(fibres, kinds) if kd == "cylinder_femur"]
        wrapped = None
        if over:
            wrapped = Wrapped(np.array([f.femur for f, _ in over]), np.array([f.tibia for f, _ in over]),
                              np.array([f.slack_length for f, _ in over]), np.array([f.stiffness for f, _ in over]),
                              np.array([w.centre for _, w in over]), np.array([w.axes for _, w in over]),
                              np.array([w.dimensions[0] for _, w in over]))
        ell = [(f, knee.wraps[f.wrap]) for f, kd in zip(fibres, kinds) if kd == "ellipsoid_tibia"]
        ellipsoids = Ellipsoids(*(np.array(v, float) for v in zip(*[
            (f.femur, f.tibia, f.slack_length, f.stiffness, w.centre, w.axes, w.dimensions) for f, w in ell]))) if ell else None
        cols = {id(f): i for i, f in enumerate(straight + [f for f, _ in over] + [f for f, _ in ell])}
        return cls(np.array([f.femur for f in straight]).reshape(-1, 3), np.array([f.tibia for f in straight]).reshape(-1, 3),
                   np.array([f.slack_length for f in straight]), np.array([f.stiffness for f in straight]), tuple(knee.contacts),
                   np.asarray(knee.compliance.load_point_tibia, float), knee.compliance.joint_compression,
                   knee.reference_flexion, wrapped, np.array([cols[id(f)] for f in fibres], dtype=int), ellipsoids)


@dataclass
class Extra:
    """One more fibre per state (the graft): femoral and tibial points (M, 3), slack (M,), k (M,)."""

    femur: np.ndarray
    tibia: np.ndarray
    slack: np.ndarray
    k: np.ndarray


def _stacked_points(rot: Rotations, tib_fixed, extra):
    """(M, 6, 3, F): R t and its derivatives for every tibial point (the extra one first when given)."""
    mats = rot.mats
    m = len(mats)
    out = (mats.reshape(-1, 3) @ tib_fixed.T).reshape(m, 6, 3, len(tib_fixed))  # one gemm: (M, 6, 3, F)
    if extra is not None:
        out = np.concatenate([np.einsum("mkij,mj->mki", mats, extra.tibia)[..., None], out], axis=3)
    return out


def _distance_terms(rv, p, fem, force, stiff_of):
    """Gradient (M, 5) and Hessian (M, 5, 5) of sum_i U_i(L_i) for F distance elements whose dU/dL is
    force(L) and d2U/dL2 stiff_of(L); rv (M, 6, 3, F), fem (M, 3, F).  Returns (grad, hess, L, dL/dq).
    (Contractions by einsum: summing over a short middle axis is several times slower in numpy.)"""
    d = p[:, :, None] + rv[:, 0] - fem
    length = np.sqrt(np.einsum("mkf,mkf->mf", d, d))  # (M, F)
    u = d / length[:, None, :]
    a, b = rv[:, 1], rv[:, 2]
    g = np.concatenate([np.einsum("mkf,mkf->mf", u, a)[:, None], np.einsum("mkf,mkf->mf", u, b)[:, None], u], axis=1)
    f, s = force(length), stiff_of(length)
    w = f / length
    hess = (g * (s - w)[:, None, :]) @ np.swapaxes(g, 1, 2)  # (M, 5, 5)
    wa, wb, fu = a * w[:, None, :], b * w[:, None, :], u * f[:, None, :]
    hess[:, 0, 0] += np.einsum("mkf,mkf->m", wa, a) + np.einsum("mkf,mkf->m", fu, rv[:, 3])
    hess[:, 1, 1] += np.einsum("mkf,mkf->m", wb, b) + np.einsum("mkf,mkf->m", fu, rv[:, 5])
    cross = np.einsum("mkf,mkf->m", wa, b) + np.einsum("mkf,mkf->m", fu, rv[:, 4])
    hess[:, 0, 1] += cross
    hess[:, 1, 0] += cross
    sa, sb = wa.sum(axis=2), wb.sum(axis=2)
    hess[:, 0, 2:5] += sa
    hess[:, 2:5, 0] += sa
    hess[:, 1, 2:5] += sb
    hess[:, 2:5, 1] += sb
    hess[:, 2:5, 2:5] += w.sum(axis=1)[:, None, None] * np.eye(3)
    return np.einsum("mif,mf->mi", g, f), hess, length, g


def _plane_contacts(fixed: Fixed, rot, p, lam, grad, hess):
    """Add -lambda_j (grad, hess) of every plane contact; return {contact index: (gap, grad)}."""
    out = {}
    for j, c in enumerate(fixed.contacts):
        if c.kind == "sphere_on_plane":
            gap, g, h = plane_gap(rot, p, c.sphere_centre_femur, c.plane_point_tibia, c.plane_normal_tibia, c.radius)
            grad -= lam[:, j:j + 1] * g
            hess -= lam[:, j, None, None] * h
            out[j] = (gap, g)
    return out


def _laws(fixed: Fixed, extra, lam, m):
    """(force(L), dforce/dL(L)) of the stacked distance elements: the extra fibre first, the knee's
    fibres, then the concave-sphere contacts, whose 'force' on the distance is their multiplier."""
    slack, k = fixed.slack[None, :], fixed.k[None, :]
    if extra is not None:
        slack = np.concatenate([extra.slack[:, None], np.broadcast_to(slack, (m, slack.shape[1]))], axis=1)
        k = np.concatenate([extra.k[:, None], np.broadcast_to(k, (m, k.shape[1]))], axis=1)
    nfib = slack.shape[1]
    lam_s = lam[:, [j for j, c in enumerate(fixed.contacts) if c.kind == "sphere_on_sphere"]]

    def force(length):
        return np.concatenate([law.force(length[:, :nfib] / slack - 1.0, k), lam_s], axis=1)

    def stiff(length):
        return np.concatenate([law.stiffness(length[:, :nfib] / slack - 1.0, k) / slack, 0.0 * lam_s], axis=1)
    return force, stiff, slack


def kkt(fixed: Fixed, theta, q, lam, load, direction, comp_direction, extra: Extra | None = None,
        slack_bounds: bool = False, forces: bool = True, planes=None) -> dict:
    """Residual r (M, 5 + nc) and KKT Jacobian J (M, 5 + nc, 5 + nc) of M states under the drawer
    force ``load`` (M,) along ``direction`` (M, 3), and what they are made of: the Lagrangian's
    Hessian in q, the gaps and their gradients, the load point and R, the fibre strains (the extra
    fibre first) and the extra fibre's length and gradient.  Everything but the wrapped paths by the
    compiled kernels of :mod:`planner.model.kkt_kernel` where they build, else by numpy (:func:`_numpy_terms`).
    ``slack_bounds``: a slack path over an ellipsoid may have an upper bound of its length as its length (and
    strain; its force and terms are zero either way: :func:`planner.model.wrap_terms.ellipsoid_terms`).  ``forces``
    False: the fibres' strains and forces left to the caller (:func:`fibre_outputs` of the outputs "lengths": the
    straight fibres' strains and the wrapped paths' lengths; a Newton needs them at its last states only).
    ``planes``: the planes of the paths over ellipsoids carried from the states' last evaluations
    (:meth:`planner.model.planes.Planes.rows`); the output "unsettled" marks the states whose carried planes are not
    settled yet (never converged states: :func:`planner.model.batch_newton.newton`)."""
    m, nc = len(q), len(fixed.contacts)
    fd = np.broadcast_to(np.asarray(load, float).reshape(-1, 1) * direction, (m, 3))
    angles = np.column_stack([np.broadcast_to(-(np.asarray(theta, float) - fixed.theta_ref), (m,)), q[:, 0], q[:, 1]])
    terms = kkt_kernel.terms(fixed, angles, q, lam, fd, comp_direction, extra)
    if terms is None:
        rot = Rotations.of(theta, q, fixed.theta_ref)
        terms = _numpy_terms(fixed, rot, q, lam, fd, comp_direction, extra)
    else:
        rot = _LazyRotations(angles, theta, q, fixed.theta_ref)
    grad, hess, gap, jac_g, load_point, r, strain, extra_length, extra_grad = terms
    wl = _wraps.all_terms(fixed, rot, q[:, 2:5], grad, hess, slack_bounds, planes)
    big = np.zeros((m, 5 + nc, 5 + nc))
    big[:, :5, :5] = hess
    big[:, :5, 5:] = -np.swapaxes(jac_g, 1, 2)
    big[:, 5:, :5] = jac_g
    out = dict(r=np.concatenate([grad, gap], axis=1), J=big, hessian=hess, gap=gap, gap_jacobian=jac_g,
               load_point=load_point, R=r, **(fibre_outputs(fixed, extra, strain, wl) if forces else
                                              {"lengths": np.hstack([strain, wl])}))
    if extra is not None:
        out["extra_length"], out["extra_grad"] = extra_length, extra_grad
    if planes is not None:
        out["unsettled"] = planes.unsettled
    return out


class _LazyRotations:
    """The states' angles, and R with its derivatives made only if a wrapped path's numpy form asks for them."""

    def __init__(self, angles, theta, q, theta_ref):
        self.angles, self._of = angles, (theta, q, theta_ref)

    @functools.cached_property
    def mats(self):
        return Rotations.of(*self._of).mats


def _numpy_terms(fixed: Fixed, rot, q, lam, fd, comp_direction, extra):
    """:func:`planner.model.kkt_kernel.terms` by numpy: the same tuple (grad, Lagrangian Hessian, gaps, their Jacobian,
    load point, R, strains, the extra fibre's length and gradient or None) from the hand-written derivatives."""
    m, nc = len(q), len(fixed.contacts)
    p = q[:, 2:5]
    spheres = [j for j, c in enumerate(fixed.contacts) if c.kind == "sphere_on_sphere"]
    fem = np.concatenate([fixed.femur] + [np.array([fixed.contacts[j].sphere_centre_femur for j in spheres]).reshape(-1, 3)])
    tib = np.concatenate([fixed.tibia] + [np.array([fixed.contacts[j].tibial_centre_tibia for j in spheres]).reshape(-1, 3)])
    rv = _stacked_points(rot, tib, extra)
    fem = np.broadcast_to(fem.T[None], (m, 3, len(fem)))
    if extra is not None:
        fem = np.concatenate([extra.femur[:, :, None], fem], axis=2)
    force, stiff, slack = _laws(fixed, extra, lam, m)
    grad, hess, length, g = _distance_terms(rv, p, fem, force, stiff)
    planes = _plane_contacts(fixed, rot, p, lam, grad, hess)
    rp = rot.apply(fixed.load_point)
    grad[:, 0] -= np.einsum("mi,mi->m", fd, rp[1])
    grad[:, 1] -= np.einsum("mi,mi->m", fd, rp[2])
    grad[:, 2:5] -= fd + fixed.compression * comp_direction
    _angle_block(hess, -fd, rp)
    nfib = slack.shape[1]
    gap, jac_g = np.zeros((m, nc)), np.zeros((m, nc, 5))
    for j in range(nc):
        if j in planes:
            gap[:, j], jac_g[:, j] = planes[j]
        else:
            i = nfib + spheres.index(j)
            gap[:, j], jac_g[:, j] = fixed.contacts[j].centre_distance - length[:, i], -g[:, :, i]
    ex = (length[:, 0], g[:, :, 0]) if extra is not None else (None, None)
    return (grad, hess, gap, jac_g, p + rp[0], rot.r, length[:, :nfib] / slack - 1.0) + ex


def fibre_outputs(fixed: Fixed, extra, strain, wrapped_lengths=None) -> dict:
    """Strains and forces of the fibres in the knee's order (the extra fibre first), from the straight fibres' strains
    (the extra fibre first) and the wrapped paths' lengths (default: kkt's "lengths", both side by side, as ``strain``)."""
    if wrapped_lengths is None:
        nw = sum(len(g.slack) for g in _wraps.groups_of(fixed))
        strain, wrapped_lengths = strain[:, :strain.shape[1] - nw], strain[:, strain.shape[1] - nw:]
    forces = law.force(strain, np.concatenate([extra.k[:, None], np.broadcast_to(fixed.k, (len(strain), len(fixed.k)))],
                                              axis=1) if extra is not None else fixed.k[None, :])
    groups = _wraps.groups_of(fixed)
    for g, wl in zip(groups, np.split(wrapped_lengths, np.cumsum([len(g.slack) for g in groups])[:-1], axis=1)):
        we = wl / g.slack - 1.0
        strain, forces = np.hstack([strain, we]), np.hstack([forces, law.force(we, g.k)])
    if fixed.order is not None:
        cols = np.concatenate([[0], 1 + fixed.order]) if extra is not None else fixed.order
        strain, forces = strain[:, cols], forces[:, cols]
    return {"strain": strain, "fibre_forces": forces}


def fibre_lengths(fixed: Fixed, theta, q) -> np.ndarray:
    """Every fibre's length (M, nf), in the knee's fibre order, at M states (theta (M,), q (M, 5)): the batch's
    vectorised form of the element model's lengths (straight lines, paths over femoral cylinders and tibial
    ellipsoids; compiled grid kernels where they build, :mod:`planner.model.length_kernels`)."""
    from .length_kernels import lengths

    out = lengths(fixed, rotation_matrices(theta, q[:, 0], q[:, 1], fixed.theta_ref), q[:, 2:5])
    return out[:, fixed.order] if fixed.order is not None else out


def rotation_matrices(theta, beta, gamma, theta_ref=0.0) -> np.ndarray:
    """R = Rz(-(theta - theta_ref)) Rx(beta) Ry(gamma) for M states (M, 3, 3), without its derivatives."""
    a = -(np.asarray(theta, float) - theta_ref)
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    r = np.empty((len(a), 3, 3))
    rx_ry = ((cg, 0.0 * cg, sg), (sb * sg, cb, -sb * cg), (-cb * sg, sb, cb * cg))
    for j in range(3):
        r[:, 0, j] = ca * rx_ry[0][j] - sa * rx_ry[1][j]
        r[:, 1, j] = sa * rx_ry[0][j] + ca * rx_ry[1][j]
        r[:, 2, j] = rx_ry[2][j]
    return r
