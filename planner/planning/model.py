"""Everything about a planning problem that does not depend on the graft: the intact poses,
the reference force, and the batch evaluators (numpy) and expressions (CasADi) of the graft."""

from __future__ import annotations

import math

import numpy as np

from ..graft import functions as cm
from ..graft.exact import REPLACED, GraftError, davies_forces, solve_graft
from ..graft.native import NativeBatch
from ..graft.reconstructed import ReconstructedBatch
from ..graft.widen import WideResolver
from ..model.kinematics import KinematicsError, KneeMotion
from .compliant_eval import CompliantEvaluator, check_graft_spec
from .limits import Limits
from .objective import deviation_values
from .problem import MAX_ANGLES, PlanError, PlanProblem

MODES = ("native", "reconstructed", "compliant")


def _check(problem: PlanProblem, flexion: np.ndarray, intact: KneeMotion):
    knee = problem.knee
    if REPLACED not in knee.element_names:
        raise PlanError(f"knee '{knee.name}' has no ACL element to replace")
    if problem.mode not in MODES:
        raise PlanError(f"mode must be one of {', '.join(MODES)} (got {problem.mode!r})")
    if problem.mode == "compliant" and not knee.fibres:
        raise PlanError(f"mode compliant: knee '{knee.name}' has no [[fibre]] tables (the compliant model needs its "
                        "elastic fibres; a knee built from scan landmarks gets a template's with --template)")
    if len(flexion) > MAX_ANGLES:
        raise PlanError(f"flexion_deg: {len(flexion)} angles is too many for planning (at most {MAX_ANGLES})")
    lo, hi = intact.reachable_range
    if not lo - 1e-12 <= problem.fixation <= hi + 1e-12:
        raise PlanError(f"fixation_deg = {math.degrees(problem.fixation):g} is outside the reachable range of "
                        f"knee '{knee.name}': {intact.branch.range_text()}")
    try:
        intact.check_reachable(flexion)
    except KinematicsError as exc:
        raise PlanError(f"flexion_deg: {exc}") from None


class PlanModel:
    """Poses, reference and evaluators of one problem (computation frame, SI)."""

    def __init__(self, problem: PlanProblem):
        self.problem = problem
        knee = problem.knee
        self.flexion = np.asarray(problem.flexion, dtype=float)
        self.intact = KneeMotion(knee)
        _check(problem, self.flexion, self.intact)
        self.poses = self.intact.poses(self.flexion)
        self.fix_pose = self.intact.pose(problem.fixation)
        self.last_failures = {}  # {reason: pairs} of the last compliant batch (other modes fail without reasons)
        if problem.mode == "compliant":
            check_graft_spec(problem, self.intact.reachable_range)
            self.compliant = CompliantEvaluator(problem, self.intact)
            self.intact_force, self.intact_att = self.compliant.intact_force, self.compliant.intact_att
            self.att_reference = self.intact_att
        else:
            forces, _ = davies_forces(knee, self.poses, problem.load)
            self.intact_force = forces[:, knee.element_names.index(REPLACED)]
            self.intact_att = self.att_reference = None
        self.reference = self.intact_force if problem.reference is None else np.asarray(problem.reference, dtype=float)
        w = np.ones_like(self.flexion) if problem.objective.weights is None else np.asarray(problem.objective.weights, dtype=float)
        if w.shape != self.flexion.shape or np.any(w < 0) or not np.any(w > 0):
            raise PlanError("objective weights: one non-negative weight per flexion angle, not all zero")
        self.weights = w
        if not np.all(np.isfinite(self.reference)) or np.sum(w * self.reference ** 2) <= 0.0:
            raise PlanError("the reference force is zero (or not finite) wherever the weights are non-zero: "
                            "the deviation J is undefined (is the load zero?)")
        if problem.mode == "native":
            self.batch = NativeBatch(knee, self.poses, problem.load, self.fix_pose)
        elif problem.mode == "reconstructed":
            self.batch = ReconstructedBatch(knee, self.poses, self.fix_pose, problem.load)
            self.wide = WideResolver(knee, self.poses, self.fix_pose, problem.load)
        self._native_fn = None
        self.geometry = cm.geometry_vector(knee)
        self.load_vec = cm.load_vector(problem.load)
        span = np.degrees([min(self.flexion.min(), problem.fixation), max(self.flexion.max(), problem.fixation)])
        self.search_deg = (span[0] - 5.0, span[1] + 5.0)
        self.limits = Limits(self)

    @property
    def functions(self) -> cm.KinetostaticFunctions:
        """The CasADi Functions of this knee's topology and grid (built on first use, cached)."""
        return cm.functions_for(self.problem.knee, len(self.flexion), self.problem.mode)

    # -- batch evaluation ------------------------------------------------------------------
    def exact(self, t, f):
        """The exact path for one pair (GraftResult), or None when the graft cannot close."""
        p = self.problem
        try:
            return solve_graft(p.knee, t, f, self.flexion, p.mode, p.fixation, p.load, self.intact, self.search_deg)
        except (GraftError, KinematicsError):
            return None

    def forces(self, t, f, pretension=None, fixation=None):
        """(graft force (N, n), graft length change (N, n) [m], fixation length (N,), pairs widened,
        ATT (N, n) [m] or None).

        Reconstructed mode: pairs the batch cannot follow past its traced span are resolved on a
        wider curve and made exact there (:mod:`planner.graft.widen`); a pair that cannot close at
        some angle has NaN force there.  Compliant mode: the graft as a spring fixed with its
        pretension (or the given one, and at the given fixation); a pair whose reconstructed knee
        fails at some angle has NaN force (the reasons are kept in ``last_failures``)."""
        if self.problem.mode == "native":
            force, length, lfix = self.batch.evaluate(t, f)
            return force, length - lfix[:, None], lfix, 0, None
        t, f = np.atleast_2d(t), np.atleast_2d(f)
        if self.problem.mode == "compliant":
            res = self.compliant.evaluate(t, f, pretension, fixation)
            self.last_failures = res.reasons()
            return res.graft_force, np.zeros_like(res.graft_force), res.fixation_length, 0, res.att
        force, z, lfix = self.batch.solve(t, f)
        force, n_wide = self.wide.resolve(t, f, lfix, force, z)
        return force, np.zeros_like(force), lfix, n_wide, None

    def objective(self, force, dl, lfix, att=None) -> np.ndarray:
        """J for each pair; inf where the pair is infeasible (no closure, or slack when tension-only)."""
        return deviation_values(force, dl, lfix, self.weights, self.reference, self.problem.objective, att,
                                self.att_reference)

    def deviation(self, t, f, pretension=None, fixation=None) -> np.ndarray:
        force, dl, lfix, _, att = self.forces(t, f, pretension, fixation)
        return self.objective(force, dl, lfix, att)

    def checked(self, t, f, pretension=None, fixation=None) -> tuple[np.ndarray, dict]:
        """(J, {limit: broken (N,)}) of pairs: the deviation and the clinical limits each pair breaks."""
        t, f = np.atleast_2d(t), np.atleast_2d(f)
        force, dl, lfix, _, att = self.forces(t, f, pretension, fixation)
        return self.objective(force, dl, lfix, att), self.limits.violations(t, f, dl)

    # -- CasADi expressions ----------------------------------------------------------------
    def force_expressions(self, t, f):
        """Graft force and length (n x K MX) of K symbolic insertion pairs (columns of t, f: 3 x K),
        with exact derivatives; one mapped Function call for all K."""
        import casadi as ca

        k, n = t.shape[1], len(self.flexion)
        if self.problem.mode == "native":
            # the intact poses are fixed: the reciprocity closed form (tested equal to the
            # statics Function and to Davies)
            if self._native_fn is None:
                self._native_fn = self.batch.casadi_function()
            force, length = self._native_fn.map(k)(t, f)
        else:
            guess = np.array([p.coordinates for p in self.poses]).T
            force, _, _, length, _, _ = self.functions.kinetostatic.map(k)(
                t, f, self.geometry, self.flexion[None, :], self.problem.fixation, self.load_vec, guess,
                self.fix_pose.coordinates)
        return ca.reshape(force, n, k), ca.reshape(length, n, k)
