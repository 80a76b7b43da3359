"""One IPOPT problem over the insertion coordinates (u_t, v_t, u_f, v_f) in mm, with the exact
region constraints, built from the CasADi graft expressions of :class:`PlanModel`."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .model import PlanModel
from .objective import expressions
from .regions import Ellipse, Region

MM = 1e-3
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                 "ipopt.max_iter": 150, "ipopt.acceptable_tol": 1e-8, "show_eval_warnings": False,
                 "ipopt.bound_relax_factor": 0.0}  # optima inside the exact regions: no snapping back needed
#: reconstructed mode: second derivatives through the rootfinders cost more than the iterations
#: L-BFGS adds (measured on the demo: same optima, 3.5 times faster)
RECONSTRUCTED_OPTIONS = {"ipopt.hessian_approximation": "limited-memory"}


def ellipse_level(e: Ellipse, uv):
    q = ca.mtimes(ca.DM(e.frame), uv - ca.DM(e.centre))
    return (q[0] / e.semi_axes[0]) ** 2 + (q[1] / e.semi_axes[1]) ** 2 - 1.0


def region_constraints(region: Region, uv, piece=None) -> list:
    """g(uv) <= 0 expressions that say uv lies in the region (exact; polygon exclusions via the piece)."""
    g = []
    base = region.base
    if isinstance(base, Ellipse):
        g.append(ellipse_level(base, uv))
    else:
        n, c = base.halfplanes
        g += [ca.dot(ca.DM(n[i]), uv) - c[i] for i in range(len(c))]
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


class PlanNLP:
    """min J (mean over K offset pairs: the nominal plan K = 1, the robust plan a disc) s.t. regions."""

    def __init__(self, model: PlanModel, piece_t=None, piece_f=None, offsets=None, options=None):
        prob = model.problem
        x = ca.MX.sym("x", 4)
        uv_t, uv_f = x[0:2] * MM, x[2:4] * MM
        offsets = [(np.zeros(2), np.zeros(2))] if offsets is None else offsets
        d_t = np.array([o[0] for o in offsets]).T
        d_f = np.array([o[1] for o in offsets]).T
        k = d_t.shape[1]
        t = _points(prob.tibial_region.plane, uv_t, d_t)
        f = _points(prob.femoral_region.plane, uv_f, d_f)
        force, length = model.force_expressions(t, f)
        p_fix = model.fix_pose
        d_fix = f - ca.mtimes(ca.DM(p_fix.p[:, None]), np.ones((1, k))) - ca.mtimes(ca.DM(p_fix.R), t)
        lfix = ca.sqrt(ca.sum1(d_fix ** 2))
        obj, g, z = expressions(ca, prob.objective, force, length, lfix, model.weights, model.reference, k,
                                prob.mode == "native")
        g += region_constraints(prob.tibial_region, uv_t, piece_t)
        g += region_constraints(prob.femoral_region, uv_f, piece_f)
        self.n_z = 0 if z is None else k
        x_all = x if z is None else ca.vertcat(x, z)
        opts = dict(IPOPT_OPTIONS, **(RECONSTRUCTED_OPTIONS if prob.mode == "reconstructed" else {}), **(options or {}))
        self.solver = ca.nlpsol("plan", "ipopt", {"x": x_all, "f": obj, "g": ca.vertcat(*g)}, opts)

    def solve(self, x0_mm):
        """(x [mm] (4,), IPOPT return status, success, iterations)."""
        x0 = list(x0_mm) + [1.0] * self.n_z
        sol = self.solver(x0=x0, lbg=-np.inf, ubg=0.0)
        stats = self.solver.stats()
        if stats["return_status"] == "User_Requested_Stop":  # IPOPT swallowed a Ctrl-C
            raise KeyboardInterrupt
        x = np.array(sol["x"]).ravel()[:4]
        return x, stats["return_status"], bool(stats["success"]), int(stats.get("iter_count", 0))
