"""The deviation J of a graft from the reference force, as numbers and as CasADi expressions.

Both forms implement :class:`~planner.planning.problem.ObjectiveSpec` and are tested against
each other and against a hand computation.
"""

from __future__ import annotations

import numpy as np

from .problem import ObjectiveSpec


def deviation_values(force, dl, lfix, weights, reference, spec: ObjectiveSpec, att=None, att_reference=None) -> np.ndarray:
    """The objective J of each pair (rows of force (N, n), length change dl (N, n), fixation
    length lfix (N,)); inf where infeasible.  A pure function of arrays, so work units sent to
    other processes or machines compute exactly what the planner computes."""
    w, ref = weights, reference
    force = np.asarray(force, dtype=float)
    with np.errstate(invalid="ignore"):
        if spec.kind == "minimax":
            j = np.max(w * np.abs(force - ref), axis=1) / np.max(w * np.abs(ref))
        else:
            j = np.sum(w * (force - ref) ** 2, axis=1) / np.sum(w * ref ** 2)
        if spec.isometry_weight:
            j = j + spec.isometry_weight * np.sum(w * (dl / lfix[:, None]) ** 2, axis=1) / np.sum(w)
        if spec.att_weight and att is not None:
            j = j + spec.att_weight * np.sum(w * (att - att_reference) ** 2, axis=1) / np.sum(w * att_reference ** 2)
    bad = ~np.all(np.isfinite(force), axis=1) | ~np.isfinite(j)
    if spec.tension_only:
        bad |= np.any(force < 0, axis=1)
    return np.where(bad, np.inf, j)


def expressions(ca, spec: ObjectiveSpec, force, length, lfix, weights, reference, k, native: bool, att=None,
                att_reference=None):
    """(objective, constraints g <= 0, extra decision variables) for K pairs at once: force and
    length n x K, lfix 1 x K, att n x K or None (CasADi); the mean of J over the K pairs."""
    n = len(weights)
    one = np.ones((1, k))
    w_col = ca.DM(weights[:, None])
    ref = ca.mtimes(ca.DM(reference[:, None]), one)
    g, z = [], None
    if spec.kind == "minimax":
        z = ca.MX.sym("z", k)
        dev = ca.mtimes(ca.diag(w_col), force - ref) / float(np.max(weights * np.abs(reference)))
        zz = ca.mtimes(np.ones((n, 1)), z.T)
        g += [ca.vec(dev - zz), ca.vec(-dev - zz)]  # |dev| <= z
        obj = ca.sum1(z) / k
    else:
        obj = ca.sum1(ca.sum2(ca.mtimes(ca.diag(w_col), (force - ref) ** 2))) / (float(np.sum(weights * reference ** 2)) * k)
    if spec.isometry_weight and native:
        lf = ca.mtimes(np.ones((n, 1)), lfix)
        rel = (length - lf) / lf
        obj = obj + spec.isometry_weight * ca.sum1(ca.sum2(ca.mtimes(ca.diag(w_col), rel ** 2))) / (float(np.sum(weights)) * k)
    if spec.att_weight and att is not None:
        a_ref = ca.mtimes(ca.DM(att_reference[:, None]), one)
        obj = obj + spec.att_weight * ca.sum1(ca.sum2(ca.mtimes(ca.diag(w_col), (att - a_ref) ** 2))) / (
            float(np.sum(weights * att_reference ** 2)) * k)
    if spec.tension_only:
        g.append(-ca.vec(force))
    return obj, g, z
