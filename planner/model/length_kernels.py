"""Every fibre's length at many states through compiled grid kernels (:mod:`planner.model.row_kernels`): one loop
over (strand, state) pairs per kind of fibre, the strands' constants per group and the states' rotation and
translation per row, so that no (state x strand) array is built in numpy.

- straight fibres: |f - p - R t|;
- fibres over a femoral cylinder: :func:`planner.model.elements.cylinder_path` of y = A (p + R t - c), z = A (f - c);
- fibres over a tibial ellipsoid: the femoral insertion in the ellipsoid's frame, y = A (R'(f - p) - c), whether the
  segment crosses the ellipsoid and its straight length; the crossing paths then go to the ellipsoid's own row
  kernel (:func:`planner.model.ellipsoid_wrap.crossing_lengths`).

The expressions are the element model's own, in its CasADi vocabulary.  Where nothing compiles,
:func:`fibre_lengths` gives None and the caller keeps the numpy path (:func:`planner.model.compliant_kkt.fibre_lengths`
either way gives the same numbers; the tests hold them to 1e-15 m)."""

from __future__ import annotations

import functools

import numpy as np


def _state_symbols(ca):
    return ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)


@functools.lru_cache(maxsize=None)
def _kernels():
    """{kind: RowKernel} of the three grid kernels, or None where any of them cannot be compiled."""
    import casadi as ca

    from .backend import casadi_ops
    from .elements import cylinder_path
    from .ellipsoid_wrap import crosses
    from .row_kernels import row_kernel

    ops = casadi_ops()
    r, p = _state_symbols(ca)
    f, t, axes, centre = ca.SX.sym("f", 3), ca.SX.sym("t", 3), ca.SX.sym("A", 3, 3), ca.SX.sym("c", 3)
    radius, a, semi = ca.SX.sym("radius"), ca.SX.sym("a", 3), ca.SX.sym("semi", 3)
    x = p + ca.mtimes(r, t)
    straight = ca.Function("fibres_straight", [r, p, f, t], [ca.norm_2(f - x)], {"cse": True})
    y, z = ca.mtimes(axes, x - centre), ca.mtimes(axes, f - centre)
    cylinder = ca.Function("fibres_cylinder", [r, p, f, t, axes, centre, radius],
                           [cylinder_path(ops, y.T, z.T, radius)[0]], {"cse": True})
    y = ca.mtimes(axes, ca.mtimes(r.T, f - p) - centre)
    ellipsoid = ca.Function("fibres_ellipsoid_ends", [r, p, f, a, axes, centre, semi],
                            [y, crosses(ops, a.T, y.T, semi.T), ca.norm_2(a - y)], {"cse": True})
    kernels = {name: row_kernel(fn, per_row=2) for name, fn in
               (("straight", straight), ("cylinder", cylinder), ("ellipsoid", ellipsoid))}
    return kernels if all(k is not None for k in kernels.values()) else None


def constants(fixed) -> dict:
    """{kind: the strands' constants as its grid kernel takes them (a :class:`planner.model.row_kernels.Constants`)}
    of ``fixed``'s straight fibres and those over cylinders and ellipsoids present, and "a" (the tibial ends in the
    ellipsoids' frames): made once (``Fixed.length_columns``)."""
    from .row_kernels import Constants, entries

    out = {"straight": Constants([fixed.femur, fixed.tibia])} if len(fixed.femur) else {}
    cyl, el = fixed.wrapped, fixed.ellipsoids
    if cyl is not None:
        out["cylinder"] = Constants([cyl.femur, cyl.tibia, entries(cyl.axes), cyl.centre, cyl.radius[:, None]])
    if el is not None:
        out["a"] = np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)
        out["ellipsoid"] = Constants([el.femur, out["a"], entries(el.axes), el.centre, el.semi])
    return out


def lengths(fixed, r, p) -> np.ndarray:
    """Lengths (M, nf) in (straight, cylinders, ellipsoids) column order at M states (r (M, 3, 3), p (M, 3)): by the
    kernels, else by numpy."""
    out = fibre_lengths(fixed, r, p)
    if out is None:
        from .wrap_terms import all_lengths

        d = fixed.femur.T[None] - p[:, :, None] - r @ fixed.tibia.T  # (M, 3, F): one batched gemm
        out = np.hstack([np.sqrt(np.einsum("mkf,mkf->mf", d, d)), all_lengths(fixed, r, p)])
    return out


def fibre_lengths(fixed, r, p) -> np.ndarray | None:
    """Lengths (M, nf) in (straight, cylinders, ellipsoids) column order at M states (r (M, 3, 3), p (M, 3)), or
    None where the kernels are not compiled."""
    kernels = _kernels()
    if kernels is None:
        return None
    from .ellipsoid_wrap import crossing_lengths
    from .row_kernels import entries

    made = fixed.length_columns
    rows = [entries(r).T, np.ascontiguousarray(p.T)]
    parts = [kernels["straight"].columns(rows, made["straight"])[0][0]] if "straight" in made else []
    if "cylinder" in made:
        parts.append(kernels["cylinder"].columns(rows, made["cylinder"])[0][0])
    el = fixed.ellipsoids
    if el is not None:
        a = made["a"]
        y, cut, length = kernels["ellipsoid"].columns(rows, made["ellipsoid"])
        length = length[0]
        w, m = np.nonzero(cut[0])
        if len(w):
            length[w, m] = crossing_lengths(a[w].T, y[:, w, m], el.semi[w].T)
        parts.append(length)
    return np.vstack(parts).T if parts else np.zeros((len(p), 0))
