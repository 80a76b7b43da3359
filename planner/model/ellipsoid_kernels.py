"""The compiled row kernels of the paths over ellipsoids (:mod:`planner.model.row_kernels`): the numpy iteration of
:mod:`planner.model.ellipsoid_wrap` unrolled into one CasADi expression per path (the plane's safeguarded Newton steps
from the guess, then the length; or the derivatives at the settled plane, chained through the batch's state),
compiled to a loop vectorised over the rows.  Each also gives the excess of its last step, so that the caller sends the rows it has not settled to the numpy
iteration."""

from __future__ import annotations

import functools

import numpy as np

from . import ellipsoid_wrap as ew


def _symbols():
    import casadi as ca

    from .backend import casadi_ops

    ops = casadi_ops()
    a, b, semi = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("semi", 3)
    return ca, ops, a, b, semi, ew._frame(ops, a.T / semi.T, b.T / semi.T)


#: the polygon's bound is only taken where the segment's deepest point lies at least this far from the centre (sphere
#: space: its side of the circle is then well defined) and its tangent lines meet at a positive angle
POLYGON_MIN = 1e-6


def polygon_bound(ops, a, b, semi):
    """An upper bound of the length of the path from a to b (rows, the ellipsoid's frame; segments that pass through
    the ellipsoid, both ends outside), infinite where not taken (:data:`POLYGON_MIN`): the polygon a-P-b along the
    lines from a and b tangent to the ellipse of the plane through both ends and the centre (psi = 0), on the side of
    the segment's deepest point.  In sphere space, with e1 towards the deepest point (at distance d) and e2 along the
    segment, A = (d, ya), B = (d, yb), the tangent point from (d, y) on e1's side is T = (d + h |y|, y - sgn(y) h d) /
    (d^2 + y^2), h = sqrt(d^2 + y^2 - 1), and P . T_A = P . T_B = 1.  A segment on a tangent line never enters the
    circle: the polygon is a path in that plane clear of the ellipsoid, no shorter than the plane's shortest path, nor
    than the path in the plane of least length (:func:`planner.model.ellipsoid_wrap.planar_length`: a bound of the
    model's path wherever its Newton settles on that plane, as at every crossing cell of the knee's batches, which
    the tests check).  About half the operations of the path in the guess's plane (155 against 323); longer
    than its own plane's shortest path by about 2 tan(phi / 2) - phi ~ phi^3 / 12 semi-axes for a wrap of angle phi."""
    big_a, big_b = a / semi, b / semi
    deep = ew._deepest(ops, big_a, big_b)
    d = ew._norm(ops, deep)
    e1, e2 = ops.scale_rows(1.0 / d, deep), ew._unit(ops, big_b - big_a)
    ya, yb = ew._dot(ops, big_a, e2), ew._dot(ops, big_b, e2)

    def tangent(y):
        n2 = d * d + y * y
        h = ops.sqrt(ops.fmax(n2 - 1.0, 0.0))
        return (d + h * ops.fabs(y)) / n2, (y - ops.if_else(y >= 0.0, 1.0, -1.0) * h * d) / n2

    (tax, tay), (tbx, tby) = tangent(ya), tangent(yb)
    det = tax * tby - tay * tbx
    px, py = (tby - tay) / det, (tax - tbx) / det
    p = (ops.scale_rows(px, e1) + ops.scale_rows(py, e2)) * semi
    length = ew._norm(ops, a - p) + ew._norm(ops, p - b)
    return ops.if_else((d > POLYGON_MIN) * (det > POLYGON_MIN) * (px > 0.0), length, np.inf)


@functools.lru_cache(maxsize=None)
def _step_function(nodes: int):
    """CasADi: (a, b, semi, psi, n0, m0) -> (step, slope) of :func:`planner.model.ellipsoid_wrap.newton_step` on the
    Gauss rule of ``nodes`` nodes, made once: the unrolled iterations call it on their expressions (CasADi expands the
    call in its own code instead of the step's expression being made again in Python: the same expression, the late
    kernel's made in 0.18 s instead of 0.34)."""
    import casadi as ca

    from .backend import casadi_ops

    a, b, semi, n0, m0 = (ca.SX.sym(k, 3) for k in ("a", "b", "semi", "n0", "m0"))
    psi = ca.SX.sym("psi")
    step, slope = ew.newton_step(casadi_ops(), a.T, b.T, semi.T, psi, (n0.T, m0.T), np.polynomial.legendre.leggauss(nodes))
    return ca.Function(f"plane_step_{nodes}", [a, b, semi, psi, n0, m0], [step, slope])


def _unrolled(ops, a, b, semi, frame, quadratures, psi=None):
    """(psi, excess of its last step) after one safeguarded Newton step per quadrature, from ``psi`` (default the
    guess) (CasADi)."""
    psi, excess = ew.plane_guess(ops, a.T, b.T, semi.T, frame) if psi is None else psi, None
    for quadrature in quadratures:
        step, slope = _step_function(len(quadrature[0]))(a, b, semi, psi, frame[0].T, frame[1].T)
        psi, excess = psi + step, 0.5 * ops.fabs(slope * step)
    return psi, excess


@functools.lru_cache(maxsize=None)
def lengths_kernel():
    """The row kernel (a, b, semi) -> (length, psi, excess of the last step) of crossing paths: the numpy iteration
    of :func:`planner.model.ellipsoid_wrap.crossing_lengths` unrolled (LENGTH_KERNEL_STEPS steps on 5 nodes, then the length on GL_NODES), compiled to a loop
    vectorised over the rows (:mod:`planner.model.row_kernels`); None where it cannot be compiled."""
    from .row_kernels import row_kernel

    ca, ops, a, b, semi, frame = _symbols()
    psi, excess = _unrolled(ops, a, b, semi, frame, [ew.SETTLE_QUADRATURE] * ew.LENGTH_KERNEL_STEPS)
    length = ew.planar_length(ops, a.T, b.T, semi.T, psi, frame)
    return row_kernel(ca.Function("ellipsoid_lengths", [a, b, semi], [length, psi, excess], {"cse": True}))


#: the wrapped paths' kernel costs ~1 us a row: threads pay from a thousand rows each (a batch level's few hundred
#: states x 8 crossing strands)
WRAPPED_ROWS_PER_THREAD = 1000


def state_rotation(ca, s):
    """R = Rz(s0) Rx(s1) Ry(s2) of a batch state s = (-(theta - theta_ref), beta, gamma, p) (CasADi)."""
    ang, beta, gamma = s[0], s[1], s[2]
    rz = ca.vertcat(ca.horzcat(ca.cos(ang), -ca.sin(ang), 0), ca.horzcat(ca.sin(ang), ca.cos(ang), 0), ca.horzcat(0, 0, 1))
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(beta), -ca.sin(beta)), ca.horzcat(0, ca.sin(beta), ca.cos(beta)))
    ry = ca.vertcat(ca.horzcat(ca.cos(gamma), 0, ca.sin(gamma)), ca.horzcat(0, 1, 0), ca.horzcat(-ca.sin(gamma), 0, ca.cos(gamma)))
    return ca.mtimes([rz, rx, ry])


def chained(ca, y, q, ins, gy, hy):
    """(dL/dq, d2L/dq2) of a path's length L(y(q)) from its gradient g_y and Hessian H_y in the point y (CasADi):
    J' g_y and J' H_y J + sum_i g_y,i d2y_i/dq2 (J = dy/dq; the sum as the Hessian of w . y in q at w = g_y, w a
    symbol: g_y's own dependence on q is not differentiated again).  ``ins``: the symbols y depends on.  The path's
    derivatives in y's three coordinates and the chain rule cost fewer operations than CasADi's Hessian of L in q's
    five through the rotation (the cylinder's kernel: 1,006 against 1,489; a straight fibre's: 474 against 653)."""
    w = ca.SX.sym("w", y.numel())
    curvature = ca.Function("y2", list(ins) + [w], [ca.hessian(ca.dot(w, y), q)[0]])
    jac = ca.jacobian(y, q)
    return ca.mtimes(jac.T, gy), ca.mtimes([jac.T, hy, jac]) + curvature(*ins, gy)


def law_terms(ca, length, grad, hess, slack, k):
    """A strand's energy terms from its path's length L and derivatives in q (CasADi): with f and f' Blankevoort's force and
    stiffness at the strain L / L0 - 1, the gradient f dL/dq and the Hessian (f' / L0) dL/dq dL/dq' + f d2L/dq2."""
    from . import fibres as law

    eps = length / slack - 1.0
    f, fs = law.force(eps, k, where=ca.if_else), law.stiffness(eps, k, where=ca.if_else) / slack
    return f * grad, fs * ca.mtimes(grad, grad.T) + f * hess


@functools.lru_cache(maxsize=None)
def cylinder_kernels():
    """The batch's paths over femoral cylinders: (lengths, cells) kernels, or None where they cannot be compiled.
    Inputs: the state s (as :func:`chain_kernels`'), the strand's insertions f (femur frame) and t (tibia frame), the
    cylinder's axes A (rows; z along its axis), centre c and radius, the strand's slack length L0 and stiffness k.
    y = A (p + R t - c), z = A (f - c) and the element model's :func:`planner.model.elements.cylinder_path`; its
    derivatives in y by CasADi's automatic differentiation (the closed form, both branches), in q = (beta, gamma, p)
    by the chain rule (:func:`chained`).

    - lengths (a grid kernel: strand by state): L alone (~1/4 of the terms' operations);
    - cells (a row kernel: the taut (strand, state) pairs only, a slack strand's terms being zero): the strand's
      energy terms (:func:`law_terms`: gradient (5), Hessian (25))."""
    import casadi as ca

    from .backend import casadi_ops
    from .elements import cylinder_path
    from .row_kernels import row_kernel

    s, f, t, axes, centre, radius = (ca.SX.sym("s", 6), ca.SX.sym("f", 3), ca.SX.sym("t", 3), ca.SX.sym("A", 3, 3),
                                     ca.SX.sym("c", 3), ca.SX.sym("radius"))
    slack, k = ca.SX.sym("L0"), ca.SX.sym("k")
    y = ca.mtimes(axes, s[3:] + ca.mtimes(state_rotation(ca, s), t) - centre)
    z = ca.mtimes(axes, f - centre)
    ys = ca.SX.sym("y", 3)
    path_length = cylinder_path(casadi_ops(), ys.T, z.T, radius)[0]
    hy, gy = ca.hessian(path_length, ys)  # in y, then the chain rule in q
    length, gy, hy = ca.Function("path", [ys, f, axes, centre, radius], [path_length, gy, hy])(y, f, axes, centre, radius)
    grad, hess = chained(ca, y, s[1:], (s, t, axes, centre), gy, hy)
    ins = [s, f, t, axes, centre, radius, slack, k]
    kernels = (row_kernel(ca.Function("cylinder_chain_lengths", ins, [length], {"cse": True}), per_row=1),
               row_kernel(ca.Function("cylinder_chain_cells", ins, list(law_terms(ca, length, grad, hess, slack, k)),
                                      {"cse": True}), cells=(0,)))
    return kernels if all(x is not None for x in kernels) else None


def _chain(ca, ops, wrapped: bool, late: bool = False, carried: bool = False, part: str = "lengths"):
    """The chain kernel's Function: (s, f, a, A, c, semi, L0, k) -> (L, the strand's energy terms (:func:`law_terms`:
    gradient, Hessian), excess, psi[, dpsi/ds]); a straight one's ``part``: "lengths" the straight line's length and
    the crossing test, "bound" the bound alone, "cells" the straight line's energy terms alone;
    a wrapped one after TERMS_KERNEL_STEPS unrolled Newton steps of its plane from the guess, its plane psi a fifth
    output, the plane's derivative in the state s (6: the flexion's angle too) a sixth; a late one after
    LATE_KERNEL_STEPS from a given plane (a ninth input: the wrapped kernel's); a carried one at the given plane itself, no step: its excess is what its plane's exact
    Newton step (the derivatives' own L_psi, L_psipsi) would shorten the path by, its fifth output the plane after
    that step (:func:`carried_kernel`)."""
    s, f, a, axes, centre, semi = (ca.SX.sym("s", 6), ca.SX.sym("f", 3), ca.SX.sym("a", 3), ca.SX.sym("A", 3, 3),
                                   ca.SX.sym("c", 3), ca.SX.sym("semi", 3))
    slack, k = ca.SX.sym("L0"), ca.SX.sym("k")
    q, r = s[1:], state_rotation(ca, s)
    y = ca.mtimes(axes, ca.mtimes(r.T, f - s[3:]) - centre)
    jac_s = ca.jacobian(y, s)  # (the plane's derivative in the whole state)
    b = ca.SX.sym("b", 3)  # the path's femoral end
    psi0 = ca.SX.sym("psi0")
    if wrapped:  # at the plane settled by the unrolled steps (carried: at the given plane)
        psi, last = (psi0, None) if carried else _unrolled(
            ops, a, b, semi, ew._frame(ops, a.T / semi.T, b.T / semi.T),
            ew.LATE_KERNEL_STEPS if late else ew.TERMS_KERNEL_STEPS, psi0 if late else None)
        length, gy, hy, slope, lpp, moves = ew._derivative_function(True, compile_it=False, plane=True)(a, b, semi, psi)
        if carried:  # the exact Newton step on the plane, bounded; the excess by the curvature itself (an estimate of
            # the path's excess over the least, never below it for lack of curvature: huge where it is not positive)
            step = ca.fmin(ca.fmax(-slope / ca.fmax(lpp, ew.CARRIED_MIN_CURVATURE), -ew.MAX_STEP), ew.MAX_STEP)
            last, psi = 0.5 * slope * slope / ca.fmax(lpp, ew.TINY), psi + step
        path = ca.Function("path", [a, b, semi, psi0], [length, gy, hy, last, psi, moves])
    else:  # the straight line, whether the segment crosses the ellipsoid, and a bound over the wrapped length
        d = b - a
        length = ca.norm_2(d)
        u = d / length
        cut = ew.crosses(ops, a.T, b.T, semi.T)
        bound = ca.if_else(cut, polygon_bound(ops, a.T, b.T, semi.T), length)
        path = ca.Function("path", [a, b, semi, psi0], [length, u, (ca.SX.eye(3) - ca.mtimes(u, u.T)) / length,
                                                        cut, bound])
    length, gy, hy, last, psi, *moves = path(a, y, semi, psi0)
    ins = [s, f, a, axes, centre, semi, slack, k]
    if not wrapped and part != "cells":  # straight: psi the bound
        outs = [length, last] if part == "lengths" else [psi]
        return ca.Function(f"ellipsoid_chain_straight_{part}", ins, outs, {"cse": True})
    gq, hq = chained(ca, y, q, (s, f, axes, centre), gy, hy)
    terms = law_terms(ca, length, gq, hq, slack, k)
    if not wrapped:  # the straight line's terms, for the cells that do not cross (the wrapped kernels give the others')
        return ca.Function("ellipsoid_chain_straight_cells", ins, list(terms), {"cse": True})
    name = "ellipsoid_chain_terms" + ("_late" if late else "") + ("_carried" if carried else "")
    outs = [length, *terms, last, psi] + [ca.mtimes(jac_s.T, m) for m in moves]
    return ca.Function(name, ins + ([psi0] if late or carried else []), outs, {"cse": True})


@functools.lru_cache(maxsize=None)
def chain_kernels():
    """The batch's paths over tibial ellipsoids: (straight, wrapped, straight cells, bounds) kernels, or None where
    they cannot be compiled.
    Inputs: the state s = (-(theta - theta_ref), beta, gamma, p), the strand's femoral insertion f (femur frame), its
    tibial end a in the ellipsoid's frame, the ellipsoid's axes A (rows), centre c and semi-axes, the strand's slack
    length L0 and stiffness k.  The femoral end in the ellipsoid's frame is y(q) = A (R(s)'(f - p) - c), q = (beta,
    gamma, p); the path's length, gradient g_y and Hessian H_y in y, and the chain rule dL/dq = J' g_y,
    d2L/dq2 = J' H_y J + sum_i g_y,i d2y_i/dq2 (J = dy/dq).  Outputs: L, the strand's energy terms from dL/dq and
    d2L/dq2 (:func:`law_terms`: gradient (5), Hessian (25)) and

    - straight (a grid kernel: strand by state): the straight line's length alone (not its terms) and whether the
      segment crosses the ellipsoid;
    - straight cells (a row kernel: the taut (strand, state) pairs that do not cross, a slack strand's terms being
      zero): the straight line's energy terms alone;
    - bounds (a row kernel: the crossing pairs): an upper bound of the path's length, the tangent polygon of
      :func:`polygon_bound`: a crossing path below its slack length there is slack (at a lenhart2015 batch's
      crossing cells it shows 99.3 % of those slack that the path in the guess's plane shows, with half its
      operations; those it misses take the wrapped kernels, whose terms for them are zero);
    - wrapped (a row kernel: the crossing (strand, state) pairs only): at the plane settled by the unrolled steps
      (:func:`planner.model.ellipsoid_wrap._derivative_function`'s expressions there), and the excess of the
      plane's last step, and the plane.  (:func:`late_kernel` continues from that plane.)"""
    from .row_kernels import row_kernel

    ca, ops, _, _, _, _ = _symbols()
    kernels = (row_kernel(_chain(ca, ops, False), per_row=1), row_kernel(_chain(ca, ops, True), cells=(0,)),
               row_kernel(_chain(ca, ops, False, part="cells"), cells=(0,)),
               row_kernel(_chain(ca, ops, False, part="bound"), cells=(0,)))
    if not all(k is not None for k in kernels):
        return None
    kernels[1].rows_per_thread = WRAPPED_ROWS_PER_THREAD
    return kernels


@functools.lru_cache(maxsize=None)
def late_kernel():
    """The row kernel for the crossing paths the wrapped kernel has not settled (0.14 % of random physiological poses):
    its inputs and the wrapped kernel's plane, LATE_KERNEL_STEPS more unrolled steps from it, the same outputs; built
    on first need (its expression costs ~0.4 s to make); None where it cannot be compiled.  Numpy's iteration, which
    costs ~100x a kernel row in a small batch, takes the paths it does not settle either."""
    from .row_kernels import row_kernel

    ca, ops, _, _, _, _ = _symbols()
    return row_kernel(_chain(ca, ops, True, late=True), cells=(0, 8))


@functools.lru_cache(maxsize=None)
def carried_kernel():
    """The row kernel for the crossing paths whose plane is carried from the state's last evaluation (moved with the
    state by that evaluation's dpsi/ds: :class:`planner.model.planes.Planes`): the wrapped kernel's inputs and
    the plane, no unrolled step, the derivatives at that plane, the excess of the exact Newton step from it, the plane
    after that step and dpsi/ds (~0.45x the wrapped kernel's time a row); None where it cannot be compiled."""
    from .row_kernels import row_kernel

    ca, ops, _, _, _, _ = _symbols()
    kernel = row_kernel(_chain(ca, ops, True, carried=True), cells=(0, 8))
    if kernel is not None:
        kernel.rows_per_thread = WRAPPED_ROWS_PER_THREAD
    return kernel
