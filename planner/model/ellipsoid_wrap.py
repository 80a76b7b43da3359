"""A straight two-point fibre over an ellipsoid: the shortest path in a plane through both ends.

In the ellipsoid's frame (semi-axes s along x, y, z) the map x -> x / s turns the ellipsoid into the
unit sphere and keeps lines, planes and tangency.  Where the segment a-b passes through the ellipsoid,
every plane that contains the segment cuts it in an ellipse, and the shortest path in that plane is
tangent segment, elliptic arc, tangent segment: the tangent points are where the plane's small circle
(in sphere space) is seen tangentially from each end, and the arc's length is a 6-point Gauss-Legendre
sum of |s * dx/dt| over the circle's angle.  The planes containing the segment form a one-parameter
family (the angle psi about the segment); the path is the one of the plane of least length, found by
Newton's method on psi (central differences of the length, step 1e-3 rad) from the plane that contains
the surface normal under the segment's deepest point (a geodesic's osculating plane holds the surface
normal).  This is the path OpenSim's WrapEllipsoid settles on (the tests measure the difference) and, the
wraps of a knee being gentle, within a few micrometres of the surface's true shortest path (the tests
measure that too, against a discretised shortest path).  Ends inside the ellipsoid, or a segment clear
of it, give the straight line.

The code is written once in the element model's vocabulary (:mod:`planner.model.backend`): numpy
evaluates lengths; the derivatives come from CasADi's automatic differentiation of the same planar length at
the settled plane, the plane's dependence on the ends by the implicit function theorem, compiled where a C compiler
is found (:mod:`planner.model.compiled`).  Where the plane can be an unknown of the caller's equations (the compliant
graft's rootfinder), :func:`plane_terms` gives the length in a given plane and the plane's equation dL/dpsi = 0."""

from __future__ import annotations

import functools

import numpy as np

from anatomy import AclplanError

from .backend import NUMPY


class WrapError(AclplanError, ArithmeticError):
    """A numerical failure: the plane of a path over an ellipsoid did not settle."""

#: the arc's rule, for the length and all its derivatives: against a 40-node rule, within 1e-16 m on the crossing paths
#: of a lenhart2015 batch's drawer states and 3.4e-11 m on the tests' wraps up to 5 mm deep (10 nodes: 1e-16 m
#: there; 4 nodes: 3e-12 and 8e-9 m); the same rule for the length, its gradient and its Hessian keeps the residual
#: the exact derivative of the energy the tests check (the Hessian from 6 nodes and the length from 10 cost the
#: carried kernel ~9 % more)
GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(6)
#: the lengths' plane is settled on 5 nodes, then measured on GL_NODES: the length is stationary in psi, so the
#: plane's small offset from the settled one changes it to second order only (tests/test_wrapping.py holds the two to
#: 1e-15 m)
SETTLE_QUADRATURE = np.polynomial.legendre.leggauss(5)
FD_STEP = 1e-3  # rad: the central differences in psi
NEWTON_STEPS = 5  # unrolled in CasADi expressions (at the knee's 3,200 sampled wraps: 1e-14 mm from 14 steps)
NUMERIC_STEPS = 12  # in numbers
MAX_STEP = 0.3  # rad per Newton step
MIN_CURVATURE = 1e-7  # m / rad^2: below it a Newton step is a bounded gradient step
#: the floor under the curvature of the exact Newton step from a carried plane (:mod:`planner.model.planes`: near the
#: settled plane, where the curvature is positive; on the paths whose length is flat in the plane, with a curvature
#: below MIN_CURVATURE, MIN_CURVATURE's gradient steps converge only linearly)
CARRIED_MIN_CURVATURE = 1e-12
SETTLED = 1e-12  # m: what the last Newton step may still shorten the path by
LENGTHS_SETTLED = 1e-14  # m: the lengths' plane is settled once a step shortens the path by less (the next: ~0)
TINY = 1e-30
#: the Newton steps the compiled kernels unroll (random physiological poses of lenhart2015: after 4 steps on 5 nodes
#: 0.7 % of the crossing paths are not settled to LENGTHS_SETTLED, after 2 on 5 and 3 on 6 nodes 0.14 % not to
#: TERMS_SETTLED; those take the numpy iteration)
LENGTH_KERNEL_STEPS = 4
TERMS_KERNEL_STEPS = (SETTLE_QUADRATURE, SETTLE_QUADRATURE) + ((GL_NODES, GL_WEIGHTS),) * 3
TERMS_SETTLED = 1e-6 * SETTLED  # m: a kernel row's last step shortened its path by less (the numpy settle's test)
#: the steps of the kernel for the rows the first has not settled, from its plane, on GL_NODES (those it leaves
#: unsettled still go to numpy, which names them)
LATE_KERNEL_STEPS = ((GL_NODES, GL_WEIGHTS),) * 4


def _dot(ops, a, b):
    """Row-wise dot products: numpy's einsum (3x faster on (k, 3) rows than a product and a sum) or ops'."""
    return np.einsum("...i,...i->...", a, b) if ops is NUMPY else ops.dot(a, b)


def _norm(ops, v):
    return ops.sqrt(ops.fmax(_dot(ops, v, v), TINY))


def _unit(ops, v):
    return ops.scale_rows(1.0 / _norm(ops, v), v)


def _frame(ops, big_a, big_b):
    """(n0, m0): the unit normal of the plane through both ends and the centre, and the one across it."""
    n0 = _unit(ops, ops.cross(big_a, big_b))
    return n0, ops.cross(_unit(ops, big_b - big_a), n0)


def planar_length(ops, a, b, semi, psi, frame, quadrature=(GL_NODES, GL_WEIGHTS)):
    """The length of the shortest path from a to b (rows, the ellipsoid's frame) in the plane at angle psi
    about the segment (psi = 0: the plane through the centre), for segments that pass through the ellipsoid.

    On the plane's circle (centre c, radius r, axes e1 towards a, e2), the tangent points lie at the angles
    ta = sg ap and tb = th - sg aq, whose sines and cosines follow from cos ap = r / |a - c|, cos aq = r / |b - c|
    and th's own (no trigonometric call); the arc's speed is a quadratic form in the angle's sine and cosine, so one
    in the double angle's, and its Gauss nodes, symmetric about the arc's middle angle tc, take theirs from 2 tc's
    and the node's spread by the addition theorems: sines and cosines at one angle per node pair (CasADi's Hessian
    in the end and the plane: 5,956 operations against 7,555 in the single angle's); the tangent segments by the
    same form (5,556)."""
    big_a, big_b = a / semi, b / semi
    n0, m0 = frame
    n = ops.scale_rows(ops.ecos(psi), n0) + ops.scale_rows(ops.esin(psi), m0)
    dpl = _dot(ops, n, big_a)  # the plane's distance from the centre (sphere space)
    c = ops.scale_rows(dpl, n)
    r = ops.sqrt(ops.fmax(1.0 - dpl * dpl, TINY))  # its circle's radius
    pa, qb = big_a - c, big_b - c
    rp = _norm(ops, pa)
    e1 = ops.scale_rows(1.0 / rp, pa)
    e2 = ops.cross(n, e1)
    qx, qy = _dot(ops, qb, e1), _dot(ops, qb, e2)
    rq = ops.sqrt(ops.fmax(qx * qx + qy * qy, TINY))  # |b - c|: b lies in the plane
    th = ops.atan2(qy, qx)
    sg = ops.if_else(th >= 0.0, 1.0, -1.0)
    ca_, cb_ = ops.fmin(r / rp, 1.0), ops.fmin(r / rq, 1.0)  # cos ap, cos aq
    sa_, sb_ = ops.sqrt((1.0 - ca_) * (1.0 + ca_)), ops.sqrt((1.0 - cb_) * (1.0 + cb_))
    ap, aq = ops.acos(ca_), ops.acos(cb_)
    phi = ops.fabs(th) - ap - aq  # the arc's angle on the circle
    cth, sth = qx / rq, qy / rq
    # |d/dt point(t)| / r = |(-sin t e1 + cos t e2) * semi|, the root of a quadratic form in (sin t, cos t):
    # mean + half_b cos 2t - uv sin 2t; at the nodes 2t = 2 tc +- phi x, mean + pp cos(phi x) +- qq sin(phi x)
    u, v = e1 * semi, e2 * semi
    uu, uv, vv = _dot(ops, u, u), _dot(ops, u, v), _dot(ops, v, v)
    mean, half_b = 0.5 * (uu + vv), 0.5 * (vv - uu)
    tc2 = 2.0 * sg * (ap + 0.5 * phi)
    c2, s2 = ops.ecos(tc2), ops.esin(tc2)
    pp, qq = half_b * c2 - uv * s2, -uv * c2 - half_b * s2

    arc = 0.0
    nodes, weights = quadrature
    for x, w in zip(nodes, weights):
        if x < -1e-12:
            continue  # taken with its mirror node (the rules are symmetric)
        if x < 1e-12:
            arc = arc + w * ops.sqrt(ops.fmax(mean + pp, TINY))
            continue
        ch, sh = ops.ecos(phi * x), ops.esin(phi * x)
        arc = arc + w * (ops.sqrt(ops.fmax(mean + pp * ch + qq * sh, TINY))
                         + ops.sqrt(ops.fmax(mean + pp * ch - qq * sh, TINY)))

    def segment(x, y):  # |(x e1 + y e2) * semi|, by the same quadratic form
        return ops.sqrt(ops.fmax(x * x * uu + 2.0 * x * y * uv + y * y * vv, TINY))

    # the ends less their tangent points: a - c = rp e1 and b - c = qx e1 + qy e2 (b lies in the plane), the points
    # at r (cos, sin) of their angles
    ctb, stb = cth * cb_ + sg * sth * sb_, sth * cb_ - sg * cth * sb_
    return segment(rp - r * ca_, -r * sg * sa_) + 0.5 * phi * r * arc + segment(qx - r * ctb, qy - r * stb)


def _deepest(ops, big_a, big_b):
    """The point of the segment nearest the centre (sphere space)."""
    dd = big_b - big_a
    t = ops.fmin(ops.fmax(-_dot(ops, big_a, dd) / ops.fmax(_dot(ops, dd, dd), TINY), 0.0), 1.0)
    return big_a + ops.scale_rows(t, dd)


def plane_guess(ops, a, b, semi, frame):
    """psi of the plane through the segment and the surface normal at the segment's deepest point."""
    deep = _deepest(ops, a / semi, b / semi)
    ns = ops.cross(b - a, deep / semi) * semi  # the plane's normal, mapped to sphere space
    return ops.atan2(_dot(ops, ns, frame[1]), _dot(ops, ns, frame[0]))


def newton_step(ops, a, b, semi, psi, frame, quadrature=(GL_NODES, GL_WEIGHTS)):
    """One safeguarded Newton step on d(length)/d(psi) = 0 (central differences in psi)."""
    h = FD_STEP
    lm, l0, lp = (planar_length(ops, a, b, semi, psi + d, frame, quadrature) for d in (-h, 0.0, h))
    slope, curvature = (lp - lm) / (2.0 * h), (lp - 2.0 * l0 + lm) / (h * h)
    return ops.fmin(ops.fmax(-slope / ops.fmax(curvature, MIN_CURVATURE), -MAX_STEP), MAX_STEP), slope


def crosses(ops, a, b, semi):
    """1 where the segment a-b passes through the ellipsoid and both ends lie outside it, else 0."""
    big_a, big_b = a / semi, b / semi
    deep = _deepest(ops, big_a, big_b)
    return (_dot(ops, deep, deep) < 1.0) * (_dot(ops, big_a, big_a) > 1.0) * (_dot(ops, big_b, big_b) > 1.0)


def _stepped_plane(ops, a, b, semi, frame, steps, psi=None, quadrature=(GL_NODES, GL_WEIGHTS)):
    """The plane after ``steps`` safeguarded Newton steps from ``psi`` (default: the guess); a fixed count, for
    CasADi expressions (numbers: :func:`_settle`)."""
    psi = plane_guess(ops, a, b, semi, frame) if psi is None else psi
    for _ in range(steps):
        psi = psi + newton_step(ops, a, b, semi, psi, frame, quadrature)[0]
    return psi


def wrap_length(ops, a, b, semi, steps=NEWTON_STEPS, psi=None):
    """The length of the path from a to b over the ellipsoid (rows, its frame) after ``steps`` Newton steps on the
    plane from ``psi`` (default: the guess); a fixed count, for CasADi expressions (numbers: :func:`_settle`)."""
    frame = _frame(ops, a / semi, b / semi)
    psi = _stepped_plane(ops, a, b, semi, frame, steps, psi)
    return ops.if_else(crosses(ops, a, b, semi), planar_length(ops, a, b, semi, psi, frame), _norm(ops, a - b))


def plane_terms(ops, a, b, semi, psi):
    """(lengths, plane equations) of CasADi rows a, b, semi (k x 3, the ellipsoid's frame) whose planes psi (k x 1) are
    unknowns of the caller's equations instead of settled inside the expression: the length of the path in plane
    psi (the straight line where the segment clears the ellipsoid) and the equation that makes psi the plane of
    least length, dL/dpsi = 0, where the segment crosses, else psi = the guess's plane (the length does not depend
    on psi there).  A stationary point of an energy in the lengths is then one at fixed planes (the envelope
    theorem: dL/dpsi = 0), so no Newton iteration is unrolled into the expression."""
    ca = ops.ca
    frame = _frame(ops, a / semi, b / semi)
    cut = crosses(ops, a, b, semi)
    planar = planar_length(ops, a, b, semi, psi, frame)
    slope = ca.jtimes(planar, psi, ca.DM.ones(psi.shape))  # row i depends on psi_i alone: the diagonal
    equation = ops.if_else(cut, slope, psi - plane_guess(ops, a, b, semi, frame))
    return ops.if_else(cut, planar, _norm(ops, a - b)), equation


def plane_guesses(ops, a, b, semi, steps=NEWTON_STEPS):
    """The planes (k x 1) the caller's Newton starts from, of CasADi rows a, b, semi: the guess's plane and ``steps``
    safeguarded Newton steps (bounded, a floor under the curvature): the caller's Newton, which has no safeguard,
    then starts within its quadratic convergence."""
    return _stepped_plane(ops, a, b, semi, _frame(ops, a / semi, b / semi), steps, quadrature=SETTLE_QUADRATURE)


def settled_planes(a, b, semi) -> np.ndarray:
    """The planes of least length in numbers (M,) (the guess's plane where the segment clears the ellipsoid)."""
    a, b, semi = _rows(a, b, semi)
    with np.errstate(all="ignore"):
        frame = _frame(NUMPY, a / semi, b / semi)
        psi = plane_guess(NUMPY, a, b, semi, frame)
        cut = crosses(NUMPY, a, b, semi).astype(bool)
        if np.any(cut):
            psi[cut] = _settle(a[cut], b[cut], semi[cut])[0]
    return psi


def _rows(*vs):
    shape = np.broadcast(*(np.atleast_2d(v) for v in vs)).shape
    return tuple(np.ascontiguousarray(np.broadcast_to(np.atleast_2d(v), shape), float) for v in vs)


def _settle(a, b, semi, quadrature=(GL_NODES, GL_WEIGHTS), done=1e-6 * SETTLED):
    """(psi, excess) of the least planar paths in numbers: Newton on the rows not yet settled only, a row settled
    once its step shortened the path by less than ``done`` [m] (quadratic convergence: the next step would shorten
    it by nothing)."""
    frame = _frame(NUMPY, a / semi, b / semi)
    psi = plane_guess(NUMPY, a, b, semi, frame)
    excess = np.full(len(a), np.inf)
    live = np.arange(len(a))
    for _ in range(NUMERIC_STEPS):
        step, slope = newton_step(NUMPY, a[live], b[live], semi[live], psi[live], (frame[0][live], frame[1][live]),
                                  quadrature)
        psi[live] += step
        excess[live] = 0.5 * np.abs(slope * step)
        live = live[excess[live] > done]
        if not len(live):
            break
    return psi, excess, frame


def path_lengths(a, b, semi) -> np.ndarray:
    """Lengths (M,) of the paths from a to b (M, 3 each, the ellipsoid's frame) over ellipsoids semi (M, 3)."""
    a, b, semi = _rows(a, b, semi)
    out = np.linalg.norm(a - b, axis=1)
    rows = np.flatnonzero(crosses(NUMPY, a, b, semi).astype(bool))
    if len(rows):
        out[rows] = crossing_lengths(a[rows].T, b[rows].T, semi[rows].T)
    return out


def crossing_lengths(a, b, semi) -> np.ndarray:
    """Lengths (n,) of paths that cross their ellipsoids, from columns a, b, semi (3, n each).  Where the row kernel
    is compiled (:func:`_lengths_kernel`) it takes every path; the paths its unrolled steps have not settled, and
    every one where it is not compiled, take the numpy iteration."""
    out = np.empty(a.shape[1])
    rows = np.arange(len(out))
    kernel = _lengths_kernel() if len(out) else None
    if kernel is not None:
        length, _, excess = kernel.columns([a, b, semi])
        done = excess[0, 0] <= LENGTHS_SETTLED
        out[done] = length[0, 0, done]
        rows = rows[~done]
    if len(rows):
        ra, rb, rs = (np.ascontiguousarray(v[:, rows].T) for v in (a, b, semi))
        with np.errstate(all="ignore"):
            psi, _, frame = _settle(ra, rb, rs, SETTLE_QUADRATURE, LENGTHS_SETTLED)
            out[rows] = planar_length(NUMPY, ra, rb, rs, psi, frame)
    return out


def _lengths_kernel():
    from .ellipsoid_kernels import lengths_kernel

    return lengths_kernel()


@functools.lru_cache(maxsize=None)
def _derivative_function(hessian: bool, compile_it: bool = True, plane: bool = False):
    """CasADi: (a, b, semi, psi) (3, 3, 3, 1) -> (length, d/db (3), [d2/db2 (3, 3)]) of a path that crosses the
    ellipsoid, at the settled plane psi, by the implicit function theorem: psi(b) keeps dL/dpsi = 0, so
    dL/db = L_b - L_psi L_psib / L_psipsi and d2L/db2 = L_bb - L_bpsi L_psib^T / L_psipsi (the terms in L_psi, which
    is zero at the settled plane to SETTLED, kept in the gradient, dropped from the Hessian).  One planar length in
    the expression instead of a Newton iteration's dozen.  With ``plane`` (and ``hessian``) also L_psi, L_psipsi
    and the plane's derivative dpsi/db = -L_psib / L_psipsi (3, L_psipsi floored at MIN_CURVATURE): an unrolled caller's
    Newton step on the plane and its move with b, from the same expressions.  The gradient's error at a plane
    dpsi off the settled one is of second order in dpsi (the L_psi term cancels the first), the Hessian's of first.
    The length and every derivative are those of the arc on GL_NODES (one expression: the gradient is the Hessian's
    by-product)."""
    import casadi as ca

    from .backend import casadi_ops
    from .compiled import compiled

    ops = casadi_ops()
    a, b, semi, psi = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("semi", 3), ca.SX.sym("psi")
    frame = _frame(ops, a.T / semi.T, b.T / semi.T)
    length = planar_length(ops, a.T, b.T, semi.T, psi, frame)
    x = ca.vertcat(b, psi)
    h, g = ca.hessian(length, x)
    curvature = ca.fmax(h[3, 3], MIN_CURVATURE)
    grad = g[:3] - g[3] * h[:3, 3] / curvature
    outs = [length, grad] + ([h[:3, :3] - ca.mtimes(h[:3, 3], h[3, :3]) / curvature] if hessian else [])
    if plane:
        outs += [g[3], h[3, 3], -h[:3, 3] / curvature]
    f = ca.Function("ellipsoid_path" + ("_hessian" if hessian else "") + ("_plane" if plane else ""), [a, b, semi, psi],
                    outs)
    return compiled(f) if compile_it else f


def path_terms(a, b, semi, hessian=False, unsettled="raise"):
    """Length (M,), gradient in b (M, 3) and, if asked, Hessian in b (M, 3, 3) of the paths (rows, the
    ellipsoid's frame).  Where the plane's Newton iteration did not settle: a WrapError, or with
    ``unsettled="nan"`` NaN in those rows (the batched Newton then backtracks from that trial state, or reports the
    state as not converged).  (The batch takes its terms from the compiled chain kernel where it builds,
    :func:`planner.model.ellipsoid_kernels.chain_kernel`.)"""
    a, b, semi = _rows(a, b, semi)
    d = b - a
    length = np.linalg.norm(d, axis=1)
    grad = d / length[:, None]
    hess = (np.eye(3)[None] - grad[:, :, None] * grad[:, None, :]) / length[:, None, None]
    rows = np.flatnonzero(crosses(NUMPY, a, b, semi))
    if len(rows):
        _numpy_terms(a, b, semi, rows, (length, grad, hess), hessian, unsettled)
    return (length, grad, hess) if hessian else (length, grad)


def _numpy_terms(a, b, semi, rows, out, hessian, unsettled):
    """path_terms at the given crossing rows by the numpy iteration and the derivatives' CasADi function."""
    length, grad, hess = out
    with np.errstate(all="ignore"):
        psi, excess, _ = _settle(a[rows], b[rows], semi[rows])
    bad = ~(excess < SETTLED)
    if np.any(bad) and unsettled == "raise":
        raise WrapError(f"the path over an ellipsoid did not settle (its plane's last Newton step still "
                        f"shortens it by {np.max(excess[bad]) * 1e3:.1e} mm)")
    length[rows[bad]], grad[rows[bad]], hess[rows[bad]] = np.nan, np.nan, np.nan
    rows, psi = rows[~bad], psi[~bad]
    if len(rows):
        res = _derivative_function(hessian)(a[rows].T, b[rows].T, semi[rows].T, psi[None, :])  # mapped over rows
        length[rows] = np.asarray(res[0]).ravel()
        grad[rows] = np.asarray(res[1]).T
        if hessian:
            hess[rows] = np.asarray(res[2]).reshape(3, len(rows), 3).transpose(1, 0, 2)


@functools.lru_cache(maxsize=None)
def _symbolic_function():
    """CasADi: (a, b, semi) (3 each) -> (length, d/db (3)), the whole iteration from the guess."""
    import casadi as ca

    from .backend import casadi_ops

    a, b, semi = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("semi", 3)
    length = wrap_length(casadi_ops(), a.T, b.T, semi.T)
    return ca.Function("ellipsoid_path_symbolic", [a, b, semi], [length, ca.gradient(length, b)])


def symbolic_path(ops, a, b, semi):
    """(length (k, 1), gradient in b (k, 3)) of CasADi rows a, b, semi (k x 3 expressions)."""
    f = _symbolic_function()
    outs = [f(a[i, :].T, b[i, :].T, semi[i, :].T) for i in range(a.shape[0])]
    return ops.ca.vertcat(*[o[0] for o in outs]), ops.ca.vertcat(*[o[1].T for o in outs])
