"""The compliant graft's curves and their Jacobians from the numpy batch, for the linearised local search.

:class:`~planner.planning.linearised.LinearisedNLP` linearises the graft's force and ATT curves (and the states its
held conditions read) at each iterate.  The graft Function (:func:`planner.graft.compliant_functions.build`) gives
their exact Jacobians by the implicit function theorem through its rootfinder, but costs ~13 s to build on
``lenhart2015`` and ~0.3 s per call (a Newton on hundreds of unknowns on CasADi's virtual machine).  Here the same
curves come from the batch (:class:`planner.graft.compliant_batch.CompliantBatch`, the same model: the two agree to
2e-7 N), and their Jacobian in the Function's six directions (u_t, v_t, u_f, v_f along the regions' planes [m], the
pretension [N], the fixation [rad]) by the implicit function theorem through the batch's stages
(:func:`planner.graft.batch_tangents.tangents`: the pair's own solution and its equations' partial derivatives, no
Newton iteration for the neighbours)."""

from __future__ import annotations

import numpy as np

#: the steps of the equations' central differences along the six directions: 0.1 um of insertion, 0.01 N of
#: pretension (the equations are linear in it), 1e-5 rad of fixation.  Measured on sancisi2017's demo pair, the
#: tangents' truncation error goes as (h / 4.5 mm)^2 along the insertions (5e-6 relative at 10 um, 5e-10 at 0.1 um;
#: rounding ~2e-8) and as (h / 0.06 rad)^2 along the fixation (3e-9 at 1e-5 rad)
H = np.array([1e-7, 1e-7, 1e-7, 1e-7, 1e-2, 1e-5])


def curves(evaluator, planes, args, directions, jacobian: bool, guess=None, march_failures=True):
    """(force (n,), ATT (n,), ok, states (S,), d(force; ATT; states)/d(directions) ((2n + S) x 6) or None) of one
    pair: ``args`` = (t, f, pretension, fixation, stiffness) as the graft Function takes them, ``planes`` the regions'
    (e_u, e_v) columns (3 x 2 each), ``directions`` which of the six are moved (the others' columns are zero),
    ``guess`` the pair's states near there (the batch then solves every angle at once from them; with
    ``march_failures`` False a failure from them is not marched again: a trial point's)."""
    t, f, pret, fix = (np.asarray(args[0], float), np.asarray(args[1], float), float(args[2]), float(args[3]))
    res = evaluator.evaluate(t[None], f[None], pret, fix, guesses=None if guess is None else np.asarray(guess)[None],
                             march_failures=march_failures)
    if not jacobian:
        return res.graft_force[0], res.att[0], bool(res.ok[0]), res.states[0], None
    ok, moved = bool(res.ok[0]), [k for k in range(6) if directions[k]]
    jac = np.zeros((2 * res.graft_force.shape[1] + res.states.shape[1], 6))
    if ok and moved:
        moves = np.zeros((len(moved), 8))
        for i, k in enumerate(moved):
            if k < 2:
                moves[i, :3] = planes[0][:, k]
            elif k < 4:
                moves[i, 3:6] = planes[1][:, k - 2]
            else:
                moves[i, 2 + k] = 1.0  # 6: the pretension, 7: the fixation angle
        jac[:, moved] = evaluator.tangents(t, f, pret, fix, res.states[0], moves, H[moved])
    return res.graft_force[0], res.att[0], ok, res.states[0], jac
