"""The compiled row kernels of the paths over ellipsoids (:mod:`planner.model.row_kernels`): the numpy iteration of
:mod:`planner.model.ellipsoid_wrap` unrolled into one CasADi expression per path (the plane's safeguarded Newton steps
from the guess, then the length, or the derivatives at the settled plane), compiled to a loop vectorised over the
rows.  Each also gives the excess of its last step, so that the caller sends the rows it has not settled to the numpy
iteration."""

from __future__ import annotations

import functools

from . import ellipsoid_wrap as ew


def _symbols():
    import casadi as ca

    from .backend import casadi_ops

    ops = casadi_ops()
    a, b, semi = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("semi", 3)
    return ca, ops, a, b, semi, ew._frame(ops, a.T / semi.T, b.T / semi.T)


def _unrolled(ops, a, b, semi, frame, quadratures):
    """(psi, excess of its last step) after one safeguarded Newton step per quadrature, from the guess (CasADi)."""
    psi, excess = ew.plane_guess(ops, a.T, b.T, semi.T, frame), None
    for quadrature in quadratures:
        step, slope = ew.newton_step(ops, a.T, b.T, semi.T, psi, frame, quadrature)
        psi, excess = psi + step, 0.5 * ops.fabs(slope * step)
    return psi, excess


@functools.lru_cache(maxsize=None)
def lengths_kernel():
    """The row kernel (a, b, semi) -> (length, psi, excess of the last step) of crossing paths: the numpy iteration
    of :func:`planner.model.ellipsoid_wrap.crossing_lengths` unrolled (LENGTH_KERNEL_STEPS steps on 5 nodes, then the length on 10), compiled to a loop
    vectorised over the rows (:mod:`planner.model.row_kernels`); None where it cannot be compiled."""
    from .row_kernels import row_kernel

    ca, ops, a, b, semi, frame = _symbols()
    psi, excess = _unrolled(ops, a, b, semi, frame, [ew.SETTLE_QUADRATURE] * ew.LENGTH_KERNEL_STEPS)
    length = ew.planar_length(ops, a.T, b.T, semi.T, psi, frame)
    return row_kernel(ca.Function("ellipsoid_lengths", [a, b, semi], [length, psi, excess], {"cse": True}))


@functools.lru_cache(maxsize=None)
def terms_kernel(hessian: bool):
    """The row kernel (a, b, semi) -> (length, gradient, [Hessian], excess) of crossing paths: the plane settled by
    TERMS_KERNEL_STEPS unrolled Newton steps (the numpy iteration's, on 5 then 10 nodes) and
    :func:`planner.model.ellipsoid_wrap._derivative_function`'s expressions at it; None where it cannot be compiled."""
    from .row_kernels import row_kernel

    ca, ops, a, b, semi, frame = _symbols()
    psi, excess = _unrolled(ops, a, b, semi, frame, ew.TERMS_KERNEL_STEPS)
    outs = ew._derivative_function(hessian, compile_it=False)(a, b, semi, psi)
    return row_kernel(ca.Function("ellipsoid_terms" + ("_hessian" if hessian else ""), [a, b, semi],
                                  [*outs, excess], {"cse": True}))
