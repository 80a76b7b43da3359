"""Compliant mode's local search: a trust-region Gauss-Newton on the graft's response, each step an IPOPT problem.

IPOPT through the compliant graft's rootfinder (:class:`~planner.planning.nlp.PlanNLP`) pays one Newton on hundreds
of unknowns per trial point and per gradient, for one to two hundred L-BFGS iterations along the nearly flat valleys
of J (measured on ``lenhart2015``: 16-18 min for a plan over 0-50 deg).  Here the expensive part, the graft's force
and ATT curves (the outputs of :func:`planner.graft.compliant_functions.build`), is linearised at the iterate w --
values and Jacobians in one call, exactly by the implicit function theorem through the graft Function's rootfinder,
or from the numpy batch by central differences (:mod:`batch_curves`; on knees with strands over ellipsoids, where the
Function is slow: CURVES) -- and IPOPT solves the
same problem as :class:`PlanNLP` with those curves replaced by their linearisation: J, the region and tunnel
constraints, the clinical limits and the graft's bounds exactly as there (they are cheap geometry), within a box
trust region around w.  The step is taken when the true J (the graft Function at the new point) falls by at least
ETA of what the linearisation predicted; the box grows or shrinks with that ratio.  J is a sum of squares of the
curves' deviations (or their maximum), so the linearised problem carries the Gauss-Newton model of J's curvature
(the valley's direction included) that L-BFGS has to learn from gradients.

Every iterate keeps every constraint (each step's problem holds them exactly).  At a point where the linearised
problem's best step is zero the true problem's first-order conditions hold (the linearisation has the true
gradient); the search stops there (predicted decrease below TOL of J) -- a converged optimum -- or fails, named: the
start pair fails in the knee, the trust region collapses (the linearisation no longer predicts the graft), or
MAX_STEPS pass.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..model.drawer import GRAFT_HOLD_DISTANCE
from . import batch_curves
from .nlp import MM, PlanNLP

#: where the linearisation's curves and Jacobians come from: "batch" (the numpy batch, central differences:
#: :mod:`planner.planning.batch_curves`), "function" (the graft Function, exact by the implicit function theorem
#: through its rootfinder) or "auto": the batch where the knee has strands over ellipsoids (there the Function costs
#: ~13 s to build and ~0.3 s a call: a lenhart2015 plan 1 min 25 s against ~35 s by the batch), the Function
#: elsewhere (a small batch's Newton pays its march angle by angle: the sancisi2017_compliant plan 5.7 s against 12.7 s)
CURVES = "auto"


def curves_source(knee) -> str:
    """"batch" or "function": CURVES, "auto" decided by the knee's wrap objects."""
    if CURVES != "auto":
        return CURVES
    from ..model.compliant import fibre_elements

    kinds = {e.kind for e in fibre_elements(knee.fibres, knee.wraps)}
    return "batch" if "ellipsoid_tibia" in kinds else "function"

#: the linearised problems' IPOPT options: exact Hessians (their expressions are cheap), tight tolerances
SUBPROBLEM_OPTIONS = {"ipopt.hessian_approximation": "exact", "ipopt.max_iter": 300, "ipopt.tol": 1e-12,
                      "ipopt.acceptable_tol": 1e-10}
#: the trust region's half-width [mm of insertion; the pretension's 100 N and the fixation's 10 deg units scaled by
#: Y_SCALE]: at the start, its largest, and where it has collapsed
DELTA0, DELTA_MAX, DELTA_MIN = 2.0, 8.0, 1e-6
#: a mm of trust region is this many units of the scaled pretension (100 N) and fixation angle (10 deg): 10 N, 2.5 deg
Y_SCALE = (0.1, 0.25)
#: a step is taken where the true J falls by at least ETA of the predicted decrease
ETA = 1e-3
#: converged where the predicted decrease is below TOL * J (+ ABS_TOL)
TOL, ABS_TOL = 1e-9, 1e-16
MAX_STEPS = 60
#: a constraint of a linearised problem IPOPT did not finish counts as kept up to this
G_TOL = 1e-10
#: the linearised conditions of a held state keep these margins (so that the true ones hold after a step): every
#: contact force at least LAMBDA_MARGIN [N], every unloaded tibia DISTANCE_MARGIN [m] inside the hold distance
LAMBDA_MARGIN, DISTANCE_MARGIN = 0.1, 0.1e-3
CONVERGED = "Solve_Succeeded (trust-region Gauss-Newton, IPOPT steps)"


class LinearisedNLP(PlanNLP):
    """:class:`PlanNLP` (same variables, constraints, ``solve`` signature) with the graft's curves linearised at each
    iterate; compliant mode only."""

    METHOD = ("trust-region Gauss-Newton, each step ipopt (casadi.nlpsol) on the graft's force and ATT curves "
              "linearised with exact derivatives")
    METHOD_BATCH = ("trust-region Gauss-Newton, each step ipopt (casadi.nlpsol) on the graft's force and ATT curves "
                    "linearised from the numpy batch (central differences)")

    @classmethod
    def method_for(cls, prob) -> str:
        return cls.METHOD_BATCH if curves_source(prob.knee) == "batch" else cls.METHOD

    def __init__(self, model, piece_t=None, piece_f=None, offsets=None, options=None, decide=True, margin=0.0):
        if model.problem.mode != "compliant":
            raise ValueError("the linearised local search is compliant mode's")
        super().__init__(model, piece_t, piece_f, offsets, dict(SUBPROBLEM_OPTIONS, **(options or {})), decide, margin)

    def _compliant_graft(self, t, f, pret, fix, k, x, ys):
        """The linearised curves F0 + JF (w - w0) of the K pairs and their held conditions C0 + JC (w - w0) <= 0
        (parameters: w0, F0, JF, A0, JA, C0, JC; w the insertions' x and the decided graft variables)."""
        prob = self.model.problem
        planes = [np.column_stack([r.plane.e_u, r.plane.e_v]) for r in (prob.tibial_region, prob.femoral_region)]
        self.planes, n = planes, len(self.model.flexion)
        self.curves = curves_source(prob.knee)
        if self.curves == "function":
            self.values, self.jacobians, n = self.model.compliant.graft_functions(planes)
        w = ca.vertcat(x, *ys)
        m = w.numel()
        self.m, self.k = m, k
        self._decides = (isinstance(pret, ca.MX), isinstance(fix, ca.MX))
        self._layout(n)
        r = self.n_rows
        w0, f0, a0, c0 = ca.MX.sym("w0", m), ca.MX.sym("F0", n, k), ca.MX.sym("A0", n, k), ca.MX.sym("C0", r, k)
        jf, ja, jc = ca.MX.sym("JF", n, m * k), ca.MX.sym("JA", n, m * k), ca.MX.sym("JC", r, m * k)
        dw = w - w0
        force, att, held = (ca.horzcat(*[v0[:, j] + ca.mtimes(jv[:, j * m:(j + 1) * m], dw) for j in range(k)])
                            for v0, jv in ((f0, jf), (a0, ja), (c0, jc)))
        self.held = [ca.vec(held)]  # the linearised states' conditions, <= 0 (added to the constraints)
        return force, att, ca.vertcat(w0, ca.vec(f0), ca.vec(jf), ca.vec(a0), ca.vec(ja), ca.vec(c0), ca.vec(jc))

    def _inputs(self, w, j) -> tuple:
        """The graft Function's inputs (tibial and femoral insertion [m], pretension [N], fixation [rad], stiffness) of
        pair j at w, and d(the Function's six directions)/dw (6, m)."""
        prob = self.model.problem
        pt, pf = prob.tibial_region.plane, prob.femoral_region.plane
        chain = np.zeros((6, self.m))  # the Function's directions: u_t, v_t, u_f, v_f [m], pretension, fixation
        chain[0:4, 0:4] = MM * np.eye(4)
        pret, fix, col = prob.graft.pretension, prob.fixation, 4
        if self._decides[0]:
            pret, chain[4, col], col = 100.0 * w[col], 100.0, col + 1
        if self._decides[1]:
            fix, chain[5, col] = np.radians(10.0 * w[col]), np.radians(10.0)
        t = pt.to_bone(w[0:2] * MM + self.d_t[:, j])
        f = pf.to_bone(w[2:4] * MM + self.d_f[:, j])
        return (t, f, pret, fix, prob.graft.stiffness), chain

    def _layout(self, n):
        """Where each state's contact forces and unloaded tibial position lie in the states (see
        :func:`planner.graft.compliant_functions.state_sizes`), and the passive positions the latter must stay near."""
        from ..graft.compliant_functions import state_sizes

        nc = len(self.model.problem.knee.contacts)
        head, per = state_sizes(nc)
        self.lam_idx = np.concatenate([np.arange(5, 5 + nc)] + [head + per * j + np.r_[5:5 + nc, 10 + nc:per]
                                                               for j in range(n)])
        self.rest_idx = [np.arange(2, 5)] + [head + per * j + np.arange(2, 5) for j in range(n)]
        grid_ref, self.intact_reference = self.model.compliant.rest_reference()
        self.passive = [None] + list(grid_ref)  # the fixation state's: its own passive pose, or the intact rest there
        self.xp_idx = np.arange(8 + nc, 11 + nc)  # the passive position at the (decided) fixation angle
        self.n_rows = len(self.lam_idx) + len(self.rest_idx)

    def _fixation_reference(self, states, fix, dfix_dw, jac):
        """(position, and with ``jac`` its derivative in w) the fixation state is held near: its own passive pose in the
        states (dstates/dw ``jac``), or the intact knee's rest at the fixation angle ``fix`` [rad] (``dfix_dw`` (m,))."""
        if not self.intact_reference:
            return states[self.xp_idx], None if jac is None else jac[self.xp_idx]
        p, dp = self.model.compliant.fixation_reference(fix)
        return p, None if jac is None else np.outer(dp, dfix_dw)

    def _rest_offsets(self, states, fix, dfix_dw, jac=None):
        """Each unloaded state's tibial position less its rest reference's (the grid's: the passive motion or the intact
        knee's rest; the fixation state's: :meth:`_fixation_reference`), and with ``jac`` (dstates/dw) its derivative."""
        for idx, passive in zip(self.rest_idx, self.passive):
            if passive is None:
                passive, dp = self._fixation_reference(states, fix, dfix_dw, jac)
            else:
                dp = 0.0
            d = states[idx] - passive
            yield (d, None) if jac is None else (d, jac[idx] - dp)

    def _loose(self, states, fix=None) -> bool:
        """Whether an unloaded state of one pair's states lies beyond the graft's hold distance from its reference (at
        the fixation angle ``fix`` [rad], default the problem's)."""
        fix = self.model.problem.fixation if fix is None else fix
        return any(np.linalg.norm(d) > GRAFT_HOLD_DISTANCE for d, _ in self._rest_offsets(states, fix, None))

    def _held(self, states, jac, fix, dfix_dw):
        """(c (rows,), dc/dw (rows, m)) of one pair's states: every contact force at least LAMBDA_MARGIN, every
        unloaded tibia within the graft's hold distance (less DISTANCE_MARGIN) of its rest reference; c <= 0 where held."""
        c = [(LAMBDA_MARGIN - states[self.lam_idx]) / 100.0]  # rows in units of 100 N and of mm: scaled alike
        dc = [-jac[self.lam_idx] / 100.0]
        for d, dd in self._rest_offsets(states, fix, dfix_dw, jac):
            norm = max(float(np.linalg.norm(d)), 1e-12)
            c.append([1e3 * (norm - (GRAFT_HOLD_DISTANCE - DISTANCE_MARGIN))])
            dc.append(1e3 * (d / norm) @ dd)
        return np.concatenate(c), np.vstack(dc)

    def _at(self, w, states, jacobian: bool):
        """The pairs' curves at w, each pair's Newton from its states: (force (n, K), att (n, K), states (K, S), JF
        (n, m K), JA (n, m K), the held conditions (rows, K), their Jacobian (rows, m K), dstates/dw (K, S, m)), the last
        five None without ``jacobian``; None if a pair's Newton fails or leaves the passive motion."""
        n = len(self.model.flexion)
        forces, atts, new, jfs, jas, dss, held = [], [], [], [], [], [], []
        for j in range(self.k):
            args, chain = self._inputs(w, j)
            if self.curves == "function":
                out = self.jacobians(*args, states[j], np.zeros(6)) if jacobian else self.values(*args, states[j])
            else:
                # a trial point (no Jacobian) that fails from its guesses only rejects its step: not marched again
                out = batch_curves.curves(self.model.compliant, self.planes, args, np.any(chain != 0.0, axis=1), jacobian,
                                          states[j], march_failures=jacobian)
            s_j = np.array(out[3]).ravel()
            if float(out[2]) < 0.5 or self._loose(s_j, args[3]):
                return None
            forces.append(np.array(out[0]).ravel()), atts.append(np.array(out[1]).ravel()), new.append(s_j)
            if jacobian:
                d = np.array(out[4]) @ chain
                jfs.append(d[:n]), jas.append(d[n:2 * n]), dss.append(d[2 * n:])
                held.append(self._held(s_j, dss[-1], args[3], chain[5]))
        force, att, new = np.column_stack(forces), np.column_stack(atts), np.vstack(new)
        if not jacobian:
            return force, att, new, None, None, None, None, None
        return (force, att, new, np.hstack(jfs), np.hstack(jas), np.column_stack([h[0] for h in held]),
                np.hstack([h[1] for h in held]), np.stack(dss))

    def _true_j(self, force, att) -> float:
        """The mean J over the K pairs of the curves (n, K) (the graft's length does not enter in compliant mode)."""
        k = force.shape[1]
        j = self.model.objective(force.T, np.zeros((k, force.shape[0])), np.ones(k), att.T)
        return float(np.mean(j))

    def _trust(self, w, delta):
        scale = np.concatenate([np.ones(4), [y for y, decided in zip(Y_SCALE, self._decides) if decided]])
        lo, hi = self.lbx.copy(), self.ubx.copy()
        lo[:self.m] = np.maximum(lo[:self.m], w - delta * scale)
        hi[:self.m] = np.minimum(hi[:self.m], w + delta * scale)
        return lo, hi, scale

    def solve(self, x0_mm, graft0=None):
        """(x [mm] (4,), status, success, steps taken); the decided pretension [N] and fixation [rad] in ``last_graft``."""
        graft0 = dict(graft0 or {})
        x = self._x0(x0_mm, graft0)
        w = x[:self.m].copy()
        self.last_graft = self._decided(w[4:])
        guesses = self._guesses(w[:4], self.last_graft if self.n_y else graft0)
        if guesses is None:
            return w[:4], "start pair fails in the compliant knee", False, 0
        at = self._at(w, guesses.reshape(self.k, -1), True)
        if at is None:
            return w[:4], "start pair fails in the compliant knee (the graft's Newton from the batch's states)", False, 0
        j_w, delta, steps = self._true_j(at[0], at[1]), DELTA0, 0
        status, ok = f"did not converge in {MAX_STEPS} steps (trust-region Gauss-Newton)", False
        for _ in range(MAX_STEPS):
            lo, hi, scale = self._trust(w, delta)
            x[:self.m] = w
            sol = self.solver(x0=x, lbg=-np.inf, ubg=0.0, lbx=lo, ubx=hi, p=self._pack(w, at))
            stats = self.solver.stats()
            if stats["return_status"] == "User_Requested_Stop":
                raise KeyboardInterrupt
            x_new = np.array(sol["x"]).ravel()
            if not stats["success"] and not self._usable(x_new, sol, j_w):
                # no step found within this trust region (IPOPT stuck at a kink of a clinical limit, say): a smaller one
                delta *= 0.25
                if delta < DELTA_MIN:
                    status = f"a linearised step failed ({stats['return_status']})"
                    break
                continue
            predicted = j_w - float(sol["f"])
            if predicted <= TOL * abs(j_w) + ABS_TOL:
                status, ok = CONVERGED, True
                break
            step = float(np.max(np.abs(x_new[:self.m] - w) / scale))
            # each pair's Newton from its states moved along their linearisation (off by the step's square)
            trial = self._at(x_new[:self.m], at[2] + at[7] @ (x_new[:self.m] - w), False)
            j_new = self._true_j(trial[0], trial[1]) if trial is not None else np.inf
            rho = (j_w - j_new) / predicted
            if rho > ETA:
                full = self._at(x_new[:self.m], trial[2], True)
                if full is None:  # no Jacobian there: a rejected step
                    rho = -np.inf
                else:
                    w, at, j_w, x, steps = x_new[:self.m].copy(), full, j_new, x_new, steps + 1
            delta = 0.25 * step if rho < 0.25 else (min(2.0 * delta, DELTA_MAX) if rho > 0.75 and step > 0.9 * delta
                                                     else delta)
            if delta < DELTA_MIN:
                status = "the trust region collapsed (the linearised graft no longer predicts the true one)"
                break
        self.last_graft = self._decided(w[4:])
        return w[:4], status, ok, steps

    def _usable(self, x, sol, j_w) -> bool:
        """Whether an unfinished linearised problem's last point is still a step to try: every constraint kept (to
        G_TOL) and a lower linearised J than the iterate's."""
        g = np.array(sol["g"]).ravel()
        return bool(np.all(np.isfinite(x)) and (g.size == 0 or float(np.max(g)) <= G_TOL) and float(sol["f"]) < j_w)

    def _pack(self, w, at):
        force, att, _, jf, ja, c, jc, _ = at
        # a condition the iterate itself breaks is held at its present level (the step may not worsen it): the
        # linearised problem is then feasible at w
        return np.concatenate([w] + [a.ravel(order="F") for a in (force, jf, att, ja, np.minimum(c, 0.0), jc)])
