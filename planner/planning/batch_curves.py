"""The compliant graft's curves and their Jacobians from the numpy batch, for the linearised local search.

:class:`~planner.planning.linearised.LinearisedNLP` linearises the graft's force and ATT curves (and the states its
held conditions read) at each iterate.  The graft Function (:func:`planner.graft.compliant_functions.build`) gives
their exact Jacobians by the implicit function theorem through its rootfinder, but costs ~13 s to build on
``lenhart2015`` and ~0.3 s per call (a Newton on hundreds of unknowns on CasADi's virtual machine).  Here the same
curves come from the batch (:class:`planner.graft.compliant_batch.CompliantBatch`, the same model: the two agree to
2e-7 N), and their Jacobian in the Function's six directions (u_t, v_t, u_f, v_f along the regions' planes [m], the
pretension [N], the fixation [rad]) from central differences: the base pair and its 2 x 6 neighbours in one batch call
(the fixation's by per-pair offsets of the batch's fixation angle).  The batch's Newton converges to ~1e-12 m of displacement, so with steps of H the
differences are good to ~1e-7 relative, far below what the trust region asks of its linearisation."""

from __future__ import annotations

import numpy as np

#: the central differences' steps along the six directions: 10 um of insertion, 0.01 N of pretension, 1e-4 rad
H = np.array([1e-5, 1e-5, 1e-5, 1e-5, 1e-2, 1e-4])


def curves(evaluator, planes, args, directions, jacobian: bool, guess=None):
    """(force (n,), ATT (n,), ok, states (S,), d(force; ATT; states)/d(directions) ((2n + S) x 6) or None) of one
    pair: ``args`` = (t, f, pretension, fixation, stiffness) as the graft Function takes them, ``planes`` the regions'
    (e_u, e_v) columns (3 x 2 each), ``directions`` which of the six are moved (the others' columns are zero),
    ``guess`` the pair's states near there (the batch then solves every angle at once from them)."""
    t, f, pret, fix = (np.asarray(args[0], float), np.asarray(args[1], float), float(args[2]), float(args[3]))
    if not jacobian:
        res = evaluator.evaluate(t[None], f[None], pret, fix, guesses=None if guess is None else np.asarray(guess)[None])
        return res.graft_force[0], res.att[0], bool(res.ok[0]), res.states[0], None
    moves = [k for k in range(6) if directions[k]]
    ts, fs, ps, offs = [t], [f], [pret], [0.0]
    for k in moves:
        for sign in (1.0, -1.0):
            dt = sign * H[k] * planes[0][:, k] if k < 2 else np.zeros(3)
            df = sign * H[k] * planes[1][:, k - 2] if 2 <= k < 4 else np.zeros(3)
            ts.append(t + dt), fs.append(f + df), ps.append(pret + (sign * H[k] if k == 4 else 0.0))
            offs.append(sign * H[k] if k == 5 else 0.0)
    guesses = None if guess is None else np.tile(np.asarray(guess, float), (len(ts), 1))
    res = evaluator.evaluate(np.array(ts), np.array(fs), np.array(ps), fix, np.array(offs), guesses)  # one batch call
    rows = [np.concatenate([res.graft_force[i], res.att[i], res.states[i]]) for i in range(len(ts))]
    ok = bool(np.all(res.ok))
    jac = np.zeros((len(rows[0]), 6))
    for i, k in enumerate(moves):
        jac[:, k] = (rows[1 + 2 * i] - rows[2 + 2 * i]) / (2.0 * H[k])
    return res.graft_force[0], res.att[0], ok, res.states[0], jac
