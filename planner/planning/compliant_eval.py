"""The compliant mode of the planner: the graft as a spring fixed with a pretension at the fixation
angle, in the compliant knee (:mod:`planner.graft.compliant_batch` for batches,
:mod:`planner.graft.compliant_functions` for IPOPT, :mod:`planner.graft.compliant_graft` for the
exact path of the plan).  The reference is the intact compliant knee under the same drawer: its
ACL force (the resultant of its bundles) and its anterior tibial translation (ATT)."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np

from anatomy import AclplanError

from ..graft.compliant_batch import REFERENCE_STEP, CompliantBatch, CompliantBatchResult
from ..graft.compliant_functions import build
from ..graft.compliant_graft import compliant_graft
from .problem import PlanError, PlanProblem

#: start the Newton of each IPOPT evaluation from states already converged (:mod:`planner.graft.compliant_warm`)
WARM_START = True
#: pairs whose batch answers are remembered (the last MEMO_ROWS), keyed by their insertions to QUANTUM [m]
MEMO_ROWS, QUANTUM = 20_000, 1e-13


def _row_key(t, f, pretension, fixation):
    """A pair's memo key: its insertions rounded to QUANTUM (a start point's millimetre round trip changes the last
    bits only), its pretension and fixation angle."""
    return (tuple(np.round(np.concatenate([t, f]) / QUANTUM).astype(np.int64)), float(pretension), fixation)


#: a remembered row's slack length and ok (indices of CompliantBatchResult's fields)
_SLACK, _OK = [f.name for f in fields(CompliantBatchResult)].index("slack_length"), \
    [f.name for f in fields(CompliantBatchResult)].index("ok")


def _columns(res):
    """The fields of a batch result, in their order (not copied)."""
    return tuple(getattr(res, fl.name) for fl in fields(res))


def check_graft_spec(problem: PlanProblem, reachable) -> None:
    """One-line errors naming the field of a graft specification that cannot be used."""
    g, lo, hi = problem.graft, reachable[0], reachable[1]
    if not g.stiffness > 0:
        raise PlanError(f"graft stiffness must be positive (got {g.stiffness * 1e-3:g} N/mm)")
    if not g.pretension >= 0:
        raise PlanError(f"graft pretension must not be negative (got {g.pretension:g} N)")
    for name, bounds, value, unit, scale in (("pretension_bounds_N", g.pretension_bounds, g.pretension, "N", 1.0),
                                             ("fixation_bounds_deg", g.fixation_bounds, problem.fixation, "deg",
                                              180.0 / math.pi)):
        if bounds is None:
            continue
        b0, b1 = bounds
        if not b0 <= b1:
            raise PlanError(f"graft {name}: the bounds [{b0 * scale:g}, {b1 * scale:g}] {unit} are empty")
        if not b0 <= value <= b1:
            raise PlanError(f"graft {name}: the start value {value * scale:g} {unit} lies outside "
                            f"[{b0 * scale:g}, {b1 * scale:g}] {unit}")
    if g.pretension_bounds is not None and g.pretension_bounds[0] < 0:
        raise PlanError("graft pretension_bounds_N: a pretension must not be negative")
    if g.fixation_bounds is not None and not (lo - 1e-12 <= g.fixation_bounds[0] and g.fixation_bounds[1] <= hi + 1e-12):
        raise PlanError(f"graft fixation_bounds_deg: the knee reaches {math.degrees(lo):.2f}-{math.degrees(hi):.2f} deg only")


class CompliantEvaluator:
    """Batches, CasADi expressions and the exact path of grafts in one problem's compliant knee."""

    def __init__(self, problem: PlanProblem, motion):
        knee = problem.knee
        self.knee = replace(knee, compliance=replace(knee.compliance, load_point_tibia=tuple(problem.load.point_tibia)))
        self.problem, self.motion = problem, motion
        self.flexion = np.asarray(problem.flexion, float)
        self._batches, self._grid_intact, self._warm, self._rows, self._linear = {}, None, [], {}, {}
        #: IPOPT's graft Functions start each Newton from states already converged (compliant_warm)
        self.warm_start = WARM_START
        batch = self.batch(problem.fixation)
        self.intact_force, self.intact_att = batch.intact_force, batch.intact_att

    def batch(self, fixation) -> CompliantBatch:
        key = round(float(fixation), 12)
        if key not in self._batches:
            try:
                self._batches[key] = CompliantBatch(self.knee, self.flexion, fixation, self.problem.load.force, self.motion,
                                                    self._grid_intact)
                if self._grid_intact is None:
                    self._grid_intact = self._batches[key].grid_intact
            except AclplanError as exc:
                raise PlanError(f"mode compliant: {exc}") from None
        return self._batches[key]

    def evaluate(self, t, f, pretension=None, fixation=None, offsets=0.0, guesses=None, march_failures=True):
        """The batch's result for the pairs t, f (at the fixation angle plus each pair's ``offsets`` [rad], small:
        a derivative's steps).  With ``guesses`` (the pairs' states from a nearby solution) every angle is solved at
        once from them, by the batch already built nearest that fixation angle (a fixation the optimiser moves needs no
        batch of its own, whose intact drawer there gives guesses only); a pair that fails so is answered by the
        fixation's own batch without guesses.  Every pair the batch has answered is remembered (the last MEMO_ROWS of
        them): a call whose pairs were all answered before (a start point taken from the screening, an optimum checked
        again) is assembled from those answers (copies) instead of batched again.  With ``march_failures`` False a pair
        that fails from its guesses is left failed, not marched, and not remembered (a trial point's answer: its
        failure only rejects the step)."""
        g = self.problem.graft
        fixation = float(self.problem.fixation if fixation is None else fixation)
        t, f = np.atleast_2d(np.asarray(t, float)), np.atleast_2d(np.asarray(f, float))
        pretension = np.broadcast_to(np.asarray(g.pretension if pretension is None else pretension, float), (len(t),))
        offsets = np.broadcast_to(np.asarray(offsets, float), (len(t),))
        keys = [_row_key(t[i], f[i], pretension[i], fixation + offsets[i]) for i in range(len(t))]
        if all(k in self._rows for k in keys):
            rows = [self._rows[k] for k in keys]
            return CompliantBatchResult(*(np.array([r[j] for r in rows]) for j in range(len(rows[0]))))
        march = march_failures or guesses is None
        res = self._solve(t, f, pretension, fixation, offsets, guesses, march)
        cols = _columns(res)
        for i, k in enumerate(keys):
            if march or res.ok[i]:
                self._rows[k] = tuple(np.copy(x[i]) for x in cols)
        while len(self._rows) > MEMO_ROWS:
            self._rows.pop(next(iter(self._rows)))
        return res

    def _solve(self, t, f, pretension, fixation, offsets, guesses, march=True):
        stiffness = self.problem.graft.stiffness
        if guesses is None or not self._batches:
            return self.batch(fixation).solve(t, f, stiffness, pretension, offsets)
        near = self._nearest(fixation)
        res = self._batches[near].solve(t, f, stiffness, pretension, offsets + (fixation - near), guesses, again=False)
        if march and not res.ok.all():  # those pairs as without guesses, by the fixation's own batch (once)
            bad = np.flatnonzero(~res.ok)
            redo = _columns(self.batch(fixation).solve(t[bad], f[bad], stiffness, pretension[bad], offsets[bad]))
            for mine, theirs in zip(_columns(res), redo):
                mine[bad] = theirs
        return res

    def rest_reference(self):
        """(the grid's rest reference positions (n, 3), whether they are the intact knee's rest): the unloaded states'
        reference of the held test (:class:`CompliantBatch`'s)."""
        b = self.batch(self.problem.fixation)
        return b.passive_p[:len(self.flexion)], b.intact_reference

    def fixation_reference(self, fixation, step=REFERENCE_STEP):
        """(position (3,), d position / d fixation (3,)) of the intact knee's rest at the fixation angle [rad] (the
        reference of the fixation state where the knee's rest_reference is "intact"); the derivative by central
        differences of the intact rest."""
        b = self._batches[self._nearest(fixation)]
        p = b._intact_rest(np.array([fixation, fixation + step, fixation - step]))
        return p[0], (p[1] - p[2]) / (2.0 * step)

    def _nearest(self, fixation) -> float:
        """The key of the batch already built nearest the fixation angle [rad]."""
        return min(self._batches, key=lambda k: abs(k - fixation))

    def tangents(self, t, f, pretension, fixation, states, moves, steps):
        """d(force; ATT; states)/d(moves) of one pair solved at ``fixation`` [rad] with these ``states``, by the implicit
        function theorem (:func:`planner.graft.batch_tangents.tangents`) in the batch built nearest that angle."""
        from ..graft.batch_tangents import tangents

        near = self._nearest(fixation)
        return tangents(self._batches[near], np.asarray(t, float), np.asarray(f, float), self.problem.graft.stiffness,
                        float(pretension), float(fixation) - near, states, moves, steps)

    def exact(self, t, f, pretension=None, fixation=None):
        """(CompliantGraftResult, "") or (None, why it failed) for one pair (its slack length's root search starting
        from the batch's where the batch has answered the pair)."""
        g = self.problem.graft
        pretension = g.pretension if pretension is None else pretension
        fixation = self.problem.fixation if fixation is None else fixation
        row = self._rows.get(_row_key(np.asarray(t, float), np.asarray(f, float), float(pretension), float(fixation)))
        guess = row[_SLACK] if row is not None and row[_OK] and row[_SLACK] > 0 else None
        try:
            res = compliant_graft(self.knee, t, f, self.flexion, g.stiffness, pretension, fixation, self.problem.load.force,
                                  intact=(self.intact_force, self.intact_att), slack_guess=guess)
        except AclplanError as exc:
            return None, str(exc)
        if not res.ok.all():
            j = int(np.flatnonzero(~res.ok)[0])
            return None, f"the reconstructed compliant knee fails at {math.degrees(self.flexion[j]):g} deg ({res.status[j]})"
        return res, ""

    def graft_functions(self, planes):
        """(values, values with Jacobians, n) of the graft Function (:func:`planner.graft.compliant_functions.build`) in
        (tibial, femoral insertion, pretension, fixation, stiffness, guess): the first -> (force (n), ATT (n), ok, states),
        the second also d(force; ATT; states)/d(u_t, v_t, u_f, v_f [m], pretension, fixation), the insertions moving in
        their regions' planes ``planes`` (3 x 2 each: e_u, e_v) -- six directions, one forward sweep; built once per
        pair of planes (its last input: six zeros)."""
        key = np.concatenate([np.ravel(e) for e in planes]).tobytes()
        if key not in self._linear:
            import casadi as ca

            fn, n = build(self.knee, self.flexion, self.problem.load.force)
            ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(6)]
            v = ca.MX.sym("directions", 6)
            moved = [ins[0] + ca.mtimes(ca.DM(planes[0]), v[0:2]), ins[1] + ca.mtimes(ca.DM(planes[1]), v[2:4]),
                     ins[2] + v[4], ins[3] + v[5]]
            out = fn(*moved, ins[4], ins[5])
            force, att = ca.vec(out[0]), ca.vec(out[1])
            jac = ca.jacobian(ca.vertcat(force, att, out[3]), v)
            values = fn(*ins)
            self._linear[key] = (ca.Function("graft_values", ins, [ca.vec(values[0]), ca.vec(values[1]), values[2], values[3]]),
                                 ca.Function("graft_jacobians", ins + [v], [force, att, out[2], out[3], jac]), n)
        return self._linear[key]

    def expressions(self, t, f, pretension, fixation, guesses):
        """(graft force, ATT (n x K MX), the warm-started graft Functions (none without warm starts)) of K symbolic
        pairs (columns of t, f), exact derivatives; ``guesses`` (K x states) start each pair's Newton (from a batch at
        the start point)."""
        import casadi as ca

        fn, n = build(self.knee, self.flexion, self.problem.load.force)
        if not self.warm_start:
            outs = [fn(t[:, k], f[:, k], pretension, fixation, self.problem.graft.stiffness, guesses[k])
                    for k in range(t.shape[1])]
            return ca.horzcat(*[o[0].T for o in outs]), ca.horzcat(*[o[1].T for o in outs]), []
        from ..graft.compliant_warm import WarmGraft

        warm = [WarmGraft(f"compliant_graft_warm_{len(self._warm) + k}", fn, n) for k in range(t.shape[1])]
        self._warm += warm  # the callbacks must outlive every Function that calls them
        outs = [w(t[:, k], f[:, k], pretension, fixation, self.problem.graft.stiffness, guesses[k]) for k, w in enumerate(warm)]
        return ca.horzcat(*[o[0].T for o in outs]), ca.horzcat(*[o[1].T for o in outs]), warm
