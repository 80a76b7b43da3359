"""One IPOPT problem over the insertion coordinates (u_t, v_t, u_f, v_f) in mm, with the exact
region constraints, built from the CasADi graft expressions of :class:`PlanModel`."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .apertures import constraints as aperture_constraints
from .model import PlanModel
from .objective import expressions
from .regions import Ellipse, Region

MM = 1e-3
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                 "ipopt.max_iter": 150, "ipopt.acceptable_tol": 1e-8, "show_eval_warnings": False,
                 "ipopt.bound_relax_factor": 0.0}  # optima inside the exact regions: no snapping back needed
#: reconstructed and compliant modes: second derivatives through the rootfinders cost more than the
#: iterations L-BFGS adds (measured on the demo: same optima, 3.5 times faster)
RECONSTRUCTED_OPTIONS = {"ipopt.hessian_approximation": "limited-memory"}
#: compliant mode: IPOPT runs in rounds of at most COMPLIANT_ITER iterations, each round's Newton guesses
#: refreshed from the batch at its start point (a rootfinder far from its guess costs many iterations)
COMPLIANT_ROUNDS, COMPLIANT_ITER = 5, 25
#: compliant mode's tolerances: the graft's pretension and fixation angle trade off along a nearly flat valley
#: (a higher pretension fixed nearer extension gives almost the same force curve), along which L-BFGS crawls
#: for a hundred iterations to meet 1e-10 with J unchanged in its first eight digits
COMPLIANT_TOLERANCES = {"ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-6}


def ellipse_level(e: Ellipse, uv):
    q = ca.mtimes(ca.DM(e.frame), uv - ca.DM(e.centre))
    return (q[0] / e.semi_axes[0]) ** 2 + (q[1] / e.semi_axes[1]) ** 2 - 1.0


def region_constraints(region: Region, uv, piece=None) -> list:
    """g(uv) <= 0 expressions that say uv lies in the region (exact; polygon exclusions via the piece)."""
    g = []
    base = region.base
    if isinstance(base, Ellipse):
        g.append(ellipse_level(base, uv))
    else:  # a convex outline's half-planes; a non-convex one's through the piece's convex part
        n, c = (base if base.convex else piece.base).halfplanes
        g += [ca.dot(ca.DM(n[i]), uv) - c[i] for i in range(len(c))]
    g += [ca.dot(ca.DM(clip.normal), uv) - clip.offset for clip in region.clips]
    for ex in region.exclusions:
        if isinstance(ex, Ellipse):
            g.append(-ellipse_level(ex, uv))
    if piece is not None:
        for n_i, c_i, exact in zip(piece.normals, piece.offsets, piece.exact):
            if exact:
                g.append(ca.dot(ca.DM(n_i), uv) - c_i)
    return g


def _points(plane, uv, offsets):
    """Bone-frame points (3 x K) of uv plus each offset (2 x K)."""
    k = offsets.shape[1]
    one = np.ones((1, k))
    return ca.mtimes(ca.DM(plane.origin[:, None]), one) + ca.mtimes(
        ca.DM(np.column_stack([plane.e_u, plane.e_v])), ca.mtimes(uv, one) + ca.DM(offsets))


def _graft_variables(prob, decide):
    """(pretension [N], fixation [rad], extra variables, their lower and upper bounds): symbolic where
    the case makes them decision variables (scaled to units of 100 N and 10 deg), else numbers."""
    g, pret, fix, ys, lb, ub = prob.graft, prob.graft.pretension, prob.fixation, [], [], []
    if prob.mode == "compliant" and decide and g.pretension_bounds is not None:
        y = ca.MX.sym("pretension_100N")
        pret = 100.0 * y
        ys.append(y), lb.append(g.pretension_bounds[0] / 100.0), ub.append(g.pretension_bounds[1] / 100.0)
    if prob.mode == "compliant" and decide and g.fixation_bounds is not None:
        y = ca.MX.sym("fixation_10deg")
        fix = np.radians(10.0) * y
        ys.append(y), lb.append(np.degrees(g.fixation_bounds[0]) / 10.0), ub.append(np.degrees(g.fixation_bounds[1]) / 10.0)
    return pret, fix, ys, lb, ub


class PlanNLP:
    """min J (mean over K offset pairs: the nominal plan K = 1, the robust plan a disc) s.t. regions.
    Compliant mode: the graft's pretension and fixation angle are variables too when the case gives
    their bounds (``decide``); each pair's Newton starts from the batch's states at the start point."""

    METHOD = "ipopt (casadi.nlpsol, exact derivatives)"  # what a plan's JSON calls these local searches

    @classmethod
    def method_for(cls, prob) -> str:
        """What a plan's JSON calls the local searches of ``prob``."""
        return cls.METHOD

    def __init__(self, model: PlanModel, piece_t=None, piece_f=None, offsets=None, options=None, decide=True,
                 margin=0.0):
        prob = model.problem
        self.model, self.compliant = model, prob.mode == "compliant"
        x = ca.MX.sym("x", 4)
        uv_t, uv_f = x[0:2] * MM, x[2:4] * MM
        offsets = [(np.zeros(2), np.zeros(2))] if offsets is None else offsets
        self.d_t = np.array([o[0] for o in offsets]).T
        self.d_f = np.array([o[1] for o in offsets]).T
        k = self.d_t.shape[1]
        t = _points(prob.tibial_region.plane, uv_t, self.d_t)
        f = _points(prob.femoral_region.plane, uv_f, self.d_f)
        pret, fix, ys, lb, ub = _graft_variables(prob, decide)
        self.n_y, p, self.warm, self.held = len(ys), ca.MX.sym("guess", 0), [], []
        if self.compliant:
            from ..graft.compliant_functions import state_sizes

            head, per = state_sizes(len(prob.knee.contacts))
            self.n_states = head + per * len(model.flexion)
            force, att, p = self._compliant_graft(t, f, pret, fix, k, x, ys)
            length = ca.MX.zeros(len(model.flexion), k)
        else:
            (force, length), att = model.force_expressions(t, f), None
        p_fix = model.fix_pose
        d_fix = f - ca.mtimes(ca.DM(p_fix.p[:, None]), np.ones((1, k))) - ca.mtimes(ca.DM(p_fix.R), t)
        lfix = ca.sqrt(ca.sum1(d_fix ** 2))
        obj, g, z = expressions(ca, prob.objective, force, length, lfix, model.weights, model.reference, k,
                                prob.mode == "native", att, model.att_reference)
        g += model.limits.expressions(ca, t[:, 0], f[:, 0], length[:, 0], lfix[0])  # at the plan (the disc's centre)
        g += self.held  # compliant mode's linearised search: the graft's states held (else none)
        for region, uv, piece, which in ((prob.tibial_region, uv_t, piece_t, "tibial"),
                                         (prob.femoral_region, uv_f, piece_f, "femoral")):
            if prob.tunnel_apertures:  # the whole tunnel (plus any margin) in the region, clear of exclusions
                g += aperture_constraints(ca, region, uv, prob.aperture(which) + margin, piece)
            else:
                g += region_constraints(region, uv, piece)
        self.n_z = 0 if z is None else k
        x_all = ca.vertcat(x, *ys, *([] if z is None else [z]))
        self.lbx = np.concatenate([np.full(4, -np.inf), lb, np.full(self.n_z, -np.inf)])
        self.ubx = np.concatenate([np.full(4, np.inf), ub, np.full(self.n_z, np.inf)])
        opts = {**IPOPT_OPTIONS, **(RECONSTRUCTED_OPTIONS if prob.mode != "native" else {}),
                **({"ipopt.max_iter": COMPLIANT_ITER, **COMPLIANT_TOLERANCES} if self.compliant else {}), **(options or {})}
        self.solver = ca.nlpsol("plan", "ipopt", {"x": x_all, "f": obj, "g": ca.vertcat(*g), "p": p}, opts)
        self.last_graft = {}

    def _compliant_graft(self, t, f, pret, fix, k, x, ys):
        """(graft force, ATT (n x K), parameter): the graft Functions of the K pairs, each pair's Newton from its guess
        (the parameter: K guesses of the states, from the batch at the start point)."""
        p = ca.MX.sym("guess", self.n_states * k)
        guesses = [p[i * self.n_states:(i + 1) * self.n_states] for i in range(k)]
        force, att, self.warm = self.model.compliant.expressions(t, f, pret, fix, guesses)  # the warm-started Functions
        return force, att, p

    def _guesses(self, x0_mm, graft0):
        """The batch's states at the start point (one row per offset pair), or None if a pair fails there."""
        prob = self.model.problem
        t = prob.tibial_region.plane.to_bone((np.asarray(x0_mm[:2]) * MM)[None] + self.d_t.T)
        f = prob.femoral_region.plane.to_bone((np.asarray(x0_mm[2:4]) * MM)[None] + self.d_f.T)
        res = self.model.compliant.evaluate(t, f, graft0.get("pretension"), graft0.get("fixation"))
        return res.states.ravel() if res.ok.all() else None

    def _x0(self, x0_mm, graft0) -> np.ndarray:
        """The start of every variable: the insertions [mm], the graft's decided pretension and fixation (scaled) from
        graft0 or the case, the minimax bounds 1."""
        prob, y0 = self.model.problem, []
        if self.n_y:
            g = prob.graft
            if g.pretension_bounds is not None:
                y0.append(graft0.get("pretension", g.pretension) / 100.0)
            if g.fixation_bounds is not None:
                y0.append(np.degrees(graft0.get("fixation", prob.fixation)) / 10.0)
        return np.array(list(x0_mm) + y0 + [1.0] * self.n_z, dtype=float)

    def solve(self, x0_mm, graft0=None):
        """(x [mm] (4,), IPOPT return status, success, iterations); the graft's decided pretension [N]
        and fixation [rad] (compliant mode) in ``last_graft``."""
        graft0 = dict(graft0 or {})
        x0 = self._x0(x0_mm, graft0)
        nit = 0
        for r in range(COMPLIANT_ROUNDS if self.compliant else 1):
            params = []
            if self.compliant:
                self.last_graft = self._decided(x0[4:4 + self.n_y])
                if r and self.warm and all(w.warm is not None for w in self.warm):
                    # a later round: each pair's Newton from its last converged states, its memory kept
                    params = np.concatenate([w.warm for w in self.warm])
                else:  # each pair's Newton from the batch's states at this round's start
                    params = self._guesses(x0[:4], self.last_graft if self.n_y else graft0)
                    if params is None:
                        return x0[:4], "start pair fails in the compliant knee", False, nit
                    for w in self.warm:
                        w.reset()
            sol = self.solver(x0=x0, lbg=-np.inf, ubg=0.0, lbx=self.lbx, ubx=self.ubx, p=params)
            stats = self.solver.stats()
            if stats["return_status"] == "User_Requested_Stop":  # IPOPT swallowed a Ctrl-C
                raise KeyboardInterrupt
            x0, nit = np.array(sol["x"]).ravel(), nit + int(stats.get("iter_count", 0))
            if stats["return_status"] != "Maximum_Iterations_Exceeded":
                break
        self.last_graft = self._decided(x0[4:4 + self.n_y])
        return x0[:4], stats["return_status"], bool(stats["success"]), nit

    def _decided(self, y) -> dict:
        g, out, i = self.model.problem.graft, {}, 0
        if self.n_y and g.pretension_bounds is not None:
            out["pretension"], i = float(np.clip(100.0 * y[i], *g.pretension_bounds)), i + 1
        if self.n_y and g.fixation_bounds is not None:
            out["fixation"] = float(np.clip(np.radians(10.0 * y[i]), *g.fixation_bounds))
        return out
