"""Search the allowed regions for the graft insertions whose force best matches a reference.

Pipeline: a cheap screening pass over a regular grid of both regions (batch evaluators of
:mod:`planner.graft` / :mod:`planner.reconstructed`), a deterministic multistart that starts
IPOPT (``casadi.nlpsol``, exact derivatives through the CasADi kinetostatic Functions) from
the best screened pair of every pair of convex pieces of the two regions, the placement-
error figures over a disc of drilling error, and optionally a robust plan minimising the
expected deviation over that disc.

Objective (default): J = sum w (F_graft - F_ref)^2 / sum w F_ref^2 over the flexion grid;
``minimax``: J = max w |F_graft - F_ref| / max w |F_ref|; optional isometry penalty
mu * sum w ((L - L_fix) / L_fix)^2 / sum w; optional constraint F_graft >= 0 at every angle.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from anatomy import KneeGeometry

from ..graft import functions as cm
from ..graft.exact import REPLACED, NativeBatch, davies_forces, native_insertions, solve_graft
from ..model.kinematics import KneeMotion
from ..model.mechanism import DrawerLoad
from ..graft.reconstructed import ReconstructedBatch
from .regions import Ellipse, Region

MM = 1e-3


class PlanError(ValueError):
    pass


@dataclass(frozen=True)
class ObjectiveSpec:
    kind: str = "least_squares"  # or "minimax"
    weights: tuple | None = None  # per grid angle; default uniform
    isometry_weight: float = 0.0
    tension_only: bool = False


@dataclass(frozen=True)
class PlanProblem:
    knee: KneeGeometry
    tibial_region: Region
    femoral_region: Region
    mode: str = "native"
    flexion: tuple = tuple(np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0)))
    fixation: float = math.radians(30.0)
    load: DrawerLoad = DrawerLoad()
    reference: tuple | None = None  # N per grid angle; None: the intact ACL of the same model
    reference_label: str = "intact ACL (same model and load)"
    objective: ObjectiveSpec = ObjectiveSpec()
    placement_radius: float = 2e-3
    placement_samples: int = 24  # points per bone in the error disc
    robust: bool = True
    robust_samples: int = 24  # points per bone in the robust objective's disc (same disc as the placement error)
    seed: int = 0
    screening_points: int = 48  # grid points per region
    max_starts: int = 64


def vogel_disc(n: int, radius: float) -> np.ndarray:
    """n points spread evenly over a disc (sunflower pattern), the centre first."""
    k = np.arange(n)
    r = radius * np.sqrt(k / max(n - 1, 1))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def deviation_values(force, dl, lfix, weights, reference, spec: ObjectiveSpec) -> np.ndarray:
    """The objective J of each pair (rows of force (N, n), length change dl (N, n), fixation
    length lfix (N,)); inf where infeasible.  A pure function of arrays, so work units sent to
    other processes or machines compute exactly what the planner computes."""
    w, ref = weights, reference
    if spec.kind == "minimax":
        j = np.max(w * np.abs(force - ref), axis=1) / np.max(w * np.abs(ref))
    else:
        j = np.sum(w * (force - ref) ** 2, axis=1) / np.sum(w * ref ** 2)
    if spec.isometry_weight:
        j = j + spec.isometry_weight * np.sum(w * (dl / lfix[:, None]) ** 2, axis=1) / np.sum(w)
    bad = ~np.all(np.isfinite(force), axis=1)
    if spec.tension_only:
        bad |= np.any(force < 0, axis=1)
    return np.where(bad, np.inf, j)


class PlanModel:
    """Everything about a problem that does not depend on the graft: poses, reference, batch evaluator."""

    def __init__(self, problem: PlanProblem):
        self.problem = problem
        knee = problem.knee
        if REPLACED not in knee.element_names:
            raise PlanError(f"knee '{knee.name}' has no ACL element to replace")
        if problem.load.direction_tibia != (1.0, 0.0, 0.0) or problem.load.moment_axis_femur != (0.0, 0.0, 1.0):
            raise PlanError("planning supports the drawer force along tibial X and Mz about femoral Z only")
        self.flexion = np.asarray(problem.flexion, dtype=float)
        self.intact = KneeMotion(knee)
        self.intact.check_reachable(np.append(self.flexion, problem.fixation))
        self.poses = self.intact.poses(self.flexion)
        self.fix_pose = self.intact.pose(problem.fixation)
        forces, _ = davies_forces(knee, self.poses, problem.load)
        self.intact_force = forces[:, knee.element_names.index(REPLACED)]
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
        else:
            raise PlanError(f"mode must be native or reconstructed (got {problem.mode!r})")
        self._native_fn = None
        self.geometry = cm.geometry_vector(knee)
        self.load_vec = cm.load_vector(problem.load)

    @property
    def functions(self) -> cm.KinetostaticFunctions:
        """The CasADi Functions of this knee's topology and grid (built on first use, cached)."""
        return cm.functions_for(self.problem.knee, len(self.flexion), self.problem.mode)

    # -- batch evaluation ------------------------------------------------------------------
    def forces(self, t, f):
        """(graft force (N, n), graft length change (N, n) [m], fixation length (N,))."""
        if self.problem.mode == "native":
            force, length, lfix = self.batch.evaluate(t, f)
            return force, length - lfix[:, None], lfix
        force, _, lfix = self.batch.solve(t, f)
        return force, np.zeros_like(force), lfix

    def objective(self, force, dl, lfix) -> np.ndarray:
        """J for each pair; inf where the pair is infeasible (no closure, or slack when tension-only)."""
        return deviation_values(force, dl, lfix, self.weights, self.reference, self.problem.objective)

    def deviation(self, t, f) -> np.ndarray:
        return self.objective(*self.forces(t, f))

    # -- CasADi expressions ----------------------------------------------------------------
    def force_expressions(self, t, f):
        """Graft force and length (n x K MX) of K symbolic insertion pairs (columns of t, f: 3 x K),
        with exact derivatives; one mapped Function call for all K."""
        k = t.shape[1]
        n = len(self.flexion)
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


@dataclass
class LocalOptimum:
    tibial_uv: np.ndarray  # [m], plane coordinates
    femoral_uv: np.ndarray
    deviation: float
    status: str
    success: bool
    iterations: int
    start_deviation: float


@dataclass
class PlanResult:
    """Reuses scipy.optimize.OptimizeResult names where they fit (success, status, message, nit)."""

    problem: PlanProblem
    model: PlanModel
    tibial_insertion: np.ndarray  # tibia frame [m]
    femoral_insertion: np.ndarray  # femur frame [m]
    deviation: float
    success: bool
    status: str
    message: str
    nit: int
    optima: list[LocalOptimum]
    screening: dict
    placement_error: dict
    robust: dict | None
    graft: object  # GraftResult of the plan (exact path)
    native: object  # GraftResult of the native insertions
    timings: dict = field(default_factory=dict)


def _region_constraints(region: Region, uv, piece=None):
    """g(uv) <= 0 expressions that say uv lies in the region (exact; polygon exclusions via the piece)."""
    g = []
    base = region.base
    if isinstance(base, Ellipse):
        g.append(_ellipse_level(base, uv))
    else:
        n, c = base.halfplanes
        g += [ca.dot(ca.DM(n[i]), uv) - c[i] for i in range(len(c))]
    for ex in region.exclusions:
        if isinstance(ex, Ellipse):
            g.append(-_ellipse_level(ex, uv))
    if piece is not None:
        for n_i, c_i, exact in zip(piece.normals, piece.offsets, piece.exact):
            if exact:
                g.append(ca.dot(ca.DM(n_i), uv) - c_i)
    return g


def _ellipse_level(e: Ellipse, uv):
    q = ca.mtimes(ca.DM(e.frame), uv - ca.DM(e.centre))
    return (q[0] / e.semi_axes[0]) ** 2 + (q[1] / e.semi_axes[1]) ** 2 - 1.0


class _NLP:
    """One IPOPT problem over (u_t, v_t, u_f, v_f) in mm, for given pieces (polygon cuts)."""

    def __init__(self, model: PlanModel, piece_t=None, piece_f=None, offsets=None):
        prob = model.problem
        x = ca.MX.sym("x", 4)
        uv_t, uv_f = x[0:2] * MM, x[2:4] * MM
        pt, pf = prob.tibial_region.plane, prob.femoral_region.plane
        w = model.weights
        ref = ca.DM(model.reference[None, :])
        spec = prob.objective
        offsets = [(np.zeros(2), np.zeros(2))] if offsets is None else offsets
        d_t = np.array([o[0] for o in offsets]).T  # 2 x K
        d_f = np.array([o[1] for o in offsets]).T
        k = d_t.shape[1]
        one = np.ones((1, k))
        t = ca.mtimes(ca.DM(pt.origin[:, None]), one) + ca.mtimes(ca.DM(np.column_stack([pt.e_u, pt.e_v])),
                                                                    ca.mtimes(uv_t, one) + ca.DM(d_t))
        f = ca.mtimes(ca.DM(pf.origin[:, None]), one) + ca.mtimes(ca.DM(np.column_stack([pf.e_u, pf.e_v])),
                                                                    ca.mtimes(uv_f, one) + ca.DM(d_f))
        force, length = model.force_expressions(t, f)  # n x K
        w_col = ca.DM(w[:, None])
        ref = ca.mtimes(ca.DM(model.reference[:, None]), one)
        g = []
        z = ca.MX.sym("z", k) if spec.kind == "minimax" else None
        if spec.kind == "minimax":
            scale = float(np.max(w * np.abs(model.reference)))
            dev = ca.mtimes(ca.diag(w_col), force - ref) / scale  # n x K
            zz = ca.mtimes(np.ones((len(w), 1)), z.T)
            g += [ca.vec(dev - zz), ca.vec(-dev - zz)]
            obj = ca.sum1(z) / k
        else:
            obj = ca.sum1(ca.sum2(ca.mtimes(ca.diag(w_col), (force - ref) ** 2))) / (float(np.sum(w * model.reference ** 2)) * k)
        if spec.isometry_weight and prob.mode == "native":
            p_fix = model.fix_pose
            d_fix = f - ca.mtimes(ca.DM(p_fix.p[:, None]), one) - ca.mtimes(ca.DM(p_fix.R), t)
            lfix = ca.sqrt(ca.sum1(d_fix ** 2))  # 1 x K
            rel = (length - ca.mtimes(np.ones((len(w), 1)), lfix)) / ca.mtimes(np.ones((len(w), 1)), lfix)
            obj = obj + spec.isometry_weight * ca.sum1(ca.sum2(ca.mtimes(ca.diag(w_col), rel ** 2))) / (float(np.sum(w)) * k)
        if spec.tension_only:
            g.append(-ca.vec(force))
        g += _region_constraints(prob.tibial_region, uv_t, piece_t)
        g += _region_constraints(prob.femoral_region, uv_f, piece_f)
        x_all = x if z is None else ca.vertcat(x, z)
        g = ca.vertcat(*g)
        self.n_z = 0 if z is None else k
        self.n_g = g.shape[0]
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                "ipopt.max_iter": 150, "ipopt.acceptable_tol": 1e-8}
        self.solver = ca.nlpsol("plan", "ipopt", {"x": x_all, "f": obj, "g": g}, opts)

    def solve(self, x0_mm):
        x0 = list(x0_mm) + [1.0] * self.n_z
        sol = self.solver(x0=x0, lbg=-np.inf, ubg=0.0)
        stats = self.solver.stats()
        x = np.array(sol["x"]).ravel()[:4]
        return x, stats["return_status"], bool(stats["success"]), int(stats.get("iter_count", 0))


def _assign(points, pieces):
    return np.array([[bool(p.contains(x, tol=1e-12)) for p in pieces] for x in points]).reshape(len(points), len(pieces))


def screen(model: PlanModel) -> dict:
    prob = model.problem
    uv_t = prob.tibial_region.grid(prob.screening_points)
    uv_f = prob.femoral_region.grid(prob.screening_points)
    if len(uv_t) == 0 or len(uv_f) == 0:
        raise PlanError("a region is too small to screen (no grid point inside)")
    it, jf = np.meshgrid(np.arange(len(uv_t)), np.arange(len(uv_f)), indexing="ij")
    it, jf = it.ravel(), jf.ravel()
    t = prob.tibial_region.plane.to_bone(uv_t)[it]
    f = prob.femoral_region.plane.to_bone(uv_f)[jf]
    dev = model.deviation(t, f)
    return {"uv_t": uv_t, "uv_f": uv_f, "pair_t": it, "pair_f": jf, "tibial": t, "femoral": f, "deviation": dev}


def _starts(model: PlanModel, scr: dict, rng) -> list[tuple]:
    prob = model.problem
    pt, pf = prob.tibial_region.pieces(), prob.femoral_region.pieces()
    in_t = _assign(scr["uv_t"], pt)
    in_f = _assign(scr["uv_f"], pf)
    dev = scr["deviation"]
    starts = []
    for i, piece_t in enumerate(pt):
        for j, piece_f in enumerate(pf):
            mask = in_t[scr["pair_t"], i] & in_f[scr["pair_f"], j] & np.isfinite(dev)
            if np.any(mask):
                k = int(np.flatnonzero(mask)[np.argmin(dev[mask])])
                starts.append((float(dev[k]), scr["uv_t"][scr["pair_t"][k]], scr["uv_f"][scr["pair_f"][k]], i, j))
            else:  # no screened point in this piece pair: a seeded random point of each piece
                ut = _sample_piece(piece_t, rng)
                uf = _sample_piece(piece_f, rng)
                if ut is not None and uf is not None:
                    d = float(model.deviation(prob.tibial_region.plane.to_bone(ut)[None], prob.femoral_region.plane.to_bone(uf)[None])[0])
                    starts.append((d, ut, uf, i, j))
    starts.sort(key=lambda s: s[0])
    return starts[:prob.max_starts]


def _sample_piece(piece, rng, tries=2000):
    lo, hi = piece.base.bounding_box()
    cand = lo + (hi - lo) * rng.random((tries, 2))
    ok = piece.contains(cand)
    return cand[np.argmax(ok)] if np.any(ok) else None


def placement_error(model: PlanModel, uv_t, uv_f, radius=None, samples=None) -> dict:
    """Deviation over a disc of drilling error around the plan (both bones independently)."""
    prob = model.problem
    radius = prob.placement_radius if radius is None else radius
    n = prob.placement_samples if samples is None else samples
    disc = vogel_disc(n, radius)
    rt, rf = prob.tibial_region, prob.femoral_region
    t = rt.plane.to_bone(uv_t + disc)
    f = rf.plane.to_bone(uv_f + disc)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    dev = model.deviation(t[ii.ravel()], f[jj.ravel()])
    dev_t = model.deviation(t, np.repeat(f[:1], n, axis=0))
    dev_f = model.deviation(np.repeat(t[:1], n, axis=0), f)
    finite = np.isfinite(dev)
    return {
        "radius_mm": radius * 1e3,
        "samples_per_bone": n,
        "mean": float(np.mean(dev[finite])) if np.any(finite) else math.inf,
        "worst": float(np.max(dev)),
        "tibial_only_worst": float(np.max(dev_t)),
        "femoral_only_worst": float(np.max(dev_f)),
        "infeasible_fraction": float(np.mean(~finite)),
        "outside_region_fraction": {"tibial": float(np.mean(~rt.contains(uv_t + disc))),
                                    "femoral": float(np.mean(~rf.contains(uv_f + disc)))},
    }


def solve_plan(problem: PlanProblem, model: PlanModel | None = None) -> PlanResult:
    times = {}
    t0 = time.perf_counter()
    model = model or PlanModel(problem)
    times["model_s"] = time.perf_counter() - t0
    rng = np.random.default_rng(problem.seed)
    t1 = time.perf_counter()
    scr = screen(model)
    times["screening_s"] = time.perf_counter() - t1
    if not np.any(np.isfinite(scr["deviation"])):
        raise PlanError("no screened insertion pair is feasible (every graft fails to close or goes slack)")
    starts = _starts(model, scr, rng)
    t2 = time.perf_counter()
    nlps = {}
    optima = []
    rt, rf = problem.tibial_region, problem.femoral_region
    pt, pf = rt.pieces(), rf.pieces()
    for d0, ut, uf, i, j in starts:
        key = (i if np.any(pt[i].exact) else -1, j if np.any(pf[j].exact) else -1)
        if key not in nlps:
            nlps[key] = _NLP(model, pt[i] if key[0] >= 0 else None, pf[j] if key[1] >= 0 else None)
        x, status, ok, nit = nlps[key].solve(np.concatenate([ut, uf]) / MM)
        u_t, u_f = x[:2] * MM, x[2:] * MM
        inside = bool(rt.contains(u_t, tol=1e-9) and rf.contains(u_f, tol=1e-9))
        if not inside:  # IPOPT's interior tolerance: snap onto the region
            u_t, u_f = rt.nearest(u_t), rf.nearest(u_f)
        dev = float(model.deviation(rt.plane.to_bone(u_t)[None], rf.plane.to_bone(u_f)[None])[0])
        optima.append(LocalOptimum(u_t, u_f, dev, status, bool(ok and np.isfinite(dev)), nit, d0))
    times["multistart_s"] = time.perf_counter() - t2
    k_scr = int(np.nanargmin(np.where(np.isfinite(scr["deviation"]), scr["deviation"], np.inf)))
    best_scr = float(scr["deviation"][k_scr])
    good = [o for o in optima if o.success]
    best = min(good or optima, key=lambda o: o.deviation) if optima else None
    if best is None or not math.isfinite(best.deviation) or best.deviation > best_scr:
        uv_t, uv_f = scr["uv_t"][scr["pair_t"][k_scr]], scr["uv_f"][scr["pair_f"][k_scr]]
        dev, status, success = best_scr, "screening point kept (no local optimum improved on it)", False
    else:
        uv_t, uv_f, dev = best.tibial_uv, best.femoral_uv, best.deviation
        status, success = best.status, best.success
    t_ins, f_ins = rt.plane.to_bone(uv_t), rf.plane.to_bone(uv_f)
    t3 = time.perf_counter()
    pe = placement_error(model, uv_t, uv_f)
    times["placement_s"] = time.perf_counter() - t3
    robust = None
    if problem.robust:
        t4 = time.perf_counter()
        robust = _robust_plan(model, uv_t, uv_f, pe)
        times["robust_s"] = time.perf_counter() - t4
    graft = solve_graft(problem.knee, t_ins, f_ins, model.flexion, problem.mode, problem.fixation, problem.load,
                        model.intact)
    t_nat, f_nat = native_insertions(problem.knee)
    native = solve_graft(problem.knee, t_nat, f_nat, model.flexion, problem.mode, problem.fixation, problem.load,
                         model.intact)
    times["total_s"] = time.perf_counter() - t0
    message = (f"{len(optima)} local searches from {len(pt)} x {len(pf)} convex pieces; "
               f"best screened {best_scr:.4g}, plan {dev:.4g}")
    return PlanResult(problem, model, t_ins, f_ins, dev, success, status, message,
                      sum(o.iterations for o in optima), optima, scr, pe, robust, graft, native, times)


def _robust_plan(model: PlanModel, uv_t, uv_f, pe_nominal: dict) -> dict:
    """Minimise the mean deviation over the drilling-error disc (sample average, IPOPT)."""
    prob = model.problem
    disc = vogel_disc(prob.robust_samples, prob.placement_radius)
    offsets = [(a, b) for a in disc for b in disc]
    nlp = _NLP(model, offsets=offsets)
    x, status, ok, nit = nlp.solve(np.concatenate([uv_t, uv_f]) / MM)
    u_t, u_f = x[:2] * MM, x[2:] * MM
    rt, rf = prob.tibial_region, prob.femoral_region
    if not (rt.contains(u_t, tol=1e-9) and rf.contains(u_f, tol=1e-9)):
        u_t, u_f = rt.nearest(u_t), rf.nearest(u_f)
    pe_robust = placement_error(model, u_t, u_f)
    if pe_robust["mean"] > pe_nominal["mean"]:  # never offer a 'robust' plan that is less robust
        u_t, u_f, pe_robust, status = uv_t, uv_f, pe_nominal, status + " (nominal plan kept: no gain)"
    t, f = rt.plane.to_bone(u_t), rf.plane.to_bone(u_f)
    return {"tibial_insertion_tibia_mm": (t * 1e3).tolist(), "femoral_insertion_femur_mm": (f * 1e3).tolist(),
            "tibial_uv_mm": (u_t * 1e3).tolist(), "femoral_uv_mm": (u_f * 1e3).tolist(),
            "deviation": float(model.deviation(t[None], f[None])[0]), "placement_error": pe_robust,
            "status": status, "success": ok, "iterations": nit}
