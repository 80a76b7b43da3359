"""The batch's equilibrium terms of everything but the wrapped paths, compiled (:mod:`planner.model.row_kernels`): the
straight fibres, the extra fibre (the graft), the contacts, the drawer load and the joint compression of
:func:`planner.model.compliant_kkt.kkt`, with their derivatives in q = (beta, gamma, p) by CasADi's automatic
differentiation.  Two kernels: one straight fibre at one state (a grid, fibre by state: the fibres' sums are taken in
numpy), and the rest of one state (the contacts of the knee's kinds, the load, the compression, the extra fibre).

The numpy form in :mod:`planner.model.compliant_kkt` writes the same terms by hand as a few hundred array operations,
about 0.3-0.7 ms a call whatever the number of states, which the batched Newton's small calls (its line searches, its
last unsettled states) pay thousands of times in a plan, and ~14 us a state at a thousand.  The kernels' expressions
depend on the contacts' kinds and whether there is an extra fibre, not on the knee's numbers (inputs): every knee with
the same kinds shares one compiled object (~1 s to build once, cached on disk).  None where nothing can be compiled
(no compiler, ``ACLPLAN_NO_COMPILE=1``) or ``ACLPLAN_KKT_NUMPY=1``: the caller keeps the numpy form.  The tests check
the two forms against each other, and kkt against the CasADi model of :mod:`planner.model.compliant`."""

from __future__ import annotations

import functools
import os

import numpy as np


CONTACT_SIZES = {"sphere_on_plane": 10, "sphere_on_sphere": 7}
#: set to 1 to keep the numpy form (a baseline for the benchmarks; the tests compare the two)
NUMPY_ENV = "ACLPLAN_KKT_NUMPY"


def _fibre(ca, s, f, t, slack, k):
    """(length, its gradient, strain, the energy's gradient F dL/dq, its Hessian dF/dL dL/dq dL/dq' + F d2L/dq2) of a
    straight fibre from f (femur) to t (tibia) at state s, q = (beta, gamma, p): the wrapped paths' law
    (:func:`planner.model.ellipsoid_kernels.law_terms`) on the straight line."""
    from .ellipsoid_kernels import chained, law_terms, state_rotation

    x = s[3:] + ca.mtimes(state_rotation(ca, s), t) - f
    length = ca.norm_2(x)
    u = x / length  # the length's gradient in x; its Hessian (I - u u') / L
    g, h = chained(ca, x, s[1:], (s, f, t), u, (ca.SX.eye(3) - ca.mtimes(u, u.T)) / length)
    return (length, g, length / slack - 1.0) + law_terms(ca, length, g, h, slack, k)


def _rows(ca, m):
    return ca.reshape(m.T, -1, 1)  # a matrix row by row


def fibre_function():
    """One straight fibre's terms at one state (CasADi): inputs s = (-(theta - theta_ref), beta, gamma, p), the
    femoral and tibial points, the slack length and k; outputs its strain, its energy's gradient F dL/dq (5) and
    Hessian dF/dL dL/dq dL/dq' + F d2L/dq2 (25, row by row) in q = (beta, gamma, p)."""
    import casadi as ca

    s, f, t, slack, k = ca.SX.sym("s", 6), ca.SX.sym("f", 3), ca.SX.sym("t", 3), ca.SX.sym("slack"), ca.SX.sym("k")
    _, _, strain, grad, hess = _fibre(ca, s, f, t, slack, k)
    return ca.Function("kkt_fibre", [s, f, t, slack, k], [strain, grad, _rows(ca, hess)], {"cse": True})


def joint_function(kinds: tuple, extra: bool):
    """The rest of one state's terms (CasADi): inputs s, the contact multipliers, the load F d (3), the compression's
    direction (3)[, the extra fibre: f, t, slack, k] and the constants (the contacts', the load point, the
    compression); outputs the gradient (5) and the Lagrangian's Hessian (25, row by row) in q of the extra fibre's
    energy, the load's and compression's potential and -lambda . gap, then the gaps, their gradients (row by row), the
    load point, R (row by row)[, the extra fibre's strain, length and gradient]."""
    import casadi as ca

    from .ellipsoid_kernels import state_rotation

    nc = len(kinds)
    s, lam, fd, cd = ca.SX.sym("s", 6), ca.SX.sym("lam", nc), ca.SX.sym("fd", 3), ca.SX.sym("cd", 3)
    c = ca.SX.sym("c", sum(CONTACT_SIZES[k] for k in kinds) + 4)
    q, p, r = s[1:], s[3:], state_rotation(ca, s)
    grad, hess, more = ca.SX.zeros(5), ca.SX.zeros(5, 5), []
    if extra:
        e = ca.SX.sym("extra", 8)
        length, g, strain, grad, hess = _fibre(ca, s, e[0:3], e[3:6], e[6], e[7])
        more = [strain, length, g]
    at, gaps, gap_grads = 0, [], []
    for j, kind in enumerate(kinds):
        v = c[at:at + CONTACT_SIZES[kind]]
        at += CONTACT_SIZES[kind]
        if kind == "sphere_on_plane":  # femoral centre, plane point and normal (tibia), radius
            gap = ca.dot(ca.mtimes(r, v[6:9]), v[0:3] - p) - ca.dot(v[6:9], v[3:6]) - v[9]
        else:  # femoral centre, tibial centre, centre distance
            gap = v[6] - ca.norm_2(p + ca.mtimes(r, v[3:6]) - v[0:3])
        h, g = ca.hessian(gap, q)
        grad -= lam[j] * g
        hess -= lam[j] * h
        gaps.append(gap)
        gap_grads.append(g.T)
    x_load = p + ca.mtimes(r, c[at:at + 3])
    h, g = ca.hessian(-ca.dot(fd, x_load) - c[at + 3] * ca.dot(cd, p), q)
    outs = [grad + g, _rows(ca, hess + h), ca.vertcat(*gaps) if nc else ca.SX(0, 1),
            _rows(ca, ca.vertcat(*gap_grads)) if nc else ca.SX(0, 1), x_load, _rows(ca, r)] + more
    name = f"kkt_joint_{''.join('p' if k == 'sphere_on_plane' else 's' for k in kinds)}{'_x' if extra else ''}"
    return ca.Function(name, [s, lam, fd, cd] + ([e] if extra else []) + [c], outs, {"cse": True})


@functools.lru_cache(maxsize=None)
def fibre_kernel():
    """:func:`fibre_function` compiled to a grid (fibre by state), or None."""
    from .row_kernels import row_kernel

    return row_kernel(fibre_function(), per_row=1, summed=(1, 2))  # the fibres' terms summed in the kernel


@functools.lru_cache(maxsize=None)
def joint_kernel(kinds: tuple, extra: bool):
    """:func:`joint_function` compiled (the constants one group, the rest per row), or None."""
    from .row_kernels import row_kernel

    return row_kernel(joint_function(kinds, extra), per_row=5 if extra else 4)


def constants(fixed) -> np.ndarray:
    """The joint kernel's constants (one row): the contacts' numbers, the load point, the compression."""
    parts = [np.zeros(0)]
    for con in fixed.contacts:
        if con.kind == "sphere_on_plane":
            parts.append(np.concatenate([con.sphere_centre_femur, con.plane_point_tibia, con.plane_normal_tibia,
                                         [con.radius]]))
        else:
            parts.append(np.concatenate([con.sphere_centre_femur, con.tibial_centre_tibia, [con.centre_distance]]))
    parts.append(np.concatenate([fixed.load_point, [fixed.compression]]))
    return np.concatenate(parts)[None]


def terms(fixed, angles, q, lam, fd, comp_direction, extra=None):
    """The compiled terms of M states (``angles`` (M, 3): -(theta - theta_ref), beta, gamma): (grad (M, 5), Lagrangian
    Hessian (M, 5, 5), gap (M, nc), gap Jacobian (M, nc, 5), load point (M, 3), R (M, 3, 3), strains (M, ne + nf): the
    extra fibre first, extra length (M,) or None, extra gradient (M, 5) or None); None where a kernel cannot be
    compiled, the numpy form is asked for or there is no state."""
    kinds = tuple(c.kind for c in fixed.contacts)
    if os.environ.get(NUMPY_ENV) or any(k not in CONTACT_SIZES for k in kinds) or not len(q):
        return None
    fib, joint = fibre_kernel(), joint_kernel(kinds, extra is not None)
    if fib is None or joint is None:
        return None
    m, nc = len(q), len(kinds)
    state = np.column_stack([angles, q[:, 2:5]])
    rows = [state, lam, fd, comp_direction]
    if extra is not None:
        rows.append(np.column_stack([extra.femur, extra.tibia, extra.slack, extra.k]))
    joint_columns, fibre_columns = fixed.kernel_columns
    out = [o[:, 0].T for o in joint.grid(rows, joint_columns)]
    grad, hess, gap, gjac, point, r = out[:6]
    strain = np.zeros((m, 0))
    if len(fixed.slack):
        eps, fg, fh = fib.grid([state], fibre_columns)
        grad, hess, strain = grad + fg[:, 0].T, hess + fh[:, 0].T, eps[0].T
    if extra is not None:
        strain = np.hstack([out[6], strain])
    return (grad, hess.reshape(m, 5, 5), gap, gjac.reshape(m, nc, 5), point, r.reshape(m, 3, 3), strain,
            out[7][:, 0] if extra is not None else None, out[8] if extra is not None else None)
