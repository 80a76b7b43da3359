"""The compliant knee: elastic fibres, unilateral contacts, the drawer test as the robot does it.

At each flexion angle theta (held: the reaction is Mz) the tibia's five other coordinates
q = (beta, gamma, px, py, pz) are free.  Equilibrium is the minimum of the potential energy

    Pi(q) = sum_i U_i(eps_i(q)) - F d . x_P(q) - C c . x_O(q)   [+ kc/2 sum min(gap_j, 0)^2]

subject to the contact gaps gap_j(q) >= 0 (rigid unilateral contacts; with an elastic
foundation kc > 0 there is no constraint), solved by IPOPT (CasADi, exact derivatives).
U_i is the Blankevoort energy of fibre i (:mod:`planner.model.fibres`), F the drawer force along
d (the tibia's anterior axis in the unloaded pose, a dead load) at the tibial load point P,
C a small joint compression along c (the tibial long axis in the rigid model's passive pose)
at the tibial origin O.  The gaps come from the element model (:mod:`planner.model.elements`):
gap = -work_sign * h.  Contact forces are the multipliers (>= 0), fibre forces f(eps) >= 0.

Stability: the Hessian of the Lagrangian on the free coordinates, restricted to the tangent
space of the active contacts, must be positive definite; its smallest eigenvalue is reported
(translations scaled by 50 mm so that both kinds of coordinate weigh alike).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from anatomy import AclplanError, KneeGeometry, Ligament

from . import elements as el
from . import fibres as law
from .backend import casadi_ops

#: translations are scaled by this in the reported stiffness eigenvalue [m]
LENGTH_SCALE = 0.05
#: an equilibrium whose stationarity residual exceeds this is not converged [N or N m]; one within it is
#: accepted whatever status IPOPT reports (it may stop on "search direction too small" at an equilibrium)
RESIDUAL_TOL = 1e-6
#: an accepted state's contacts: gap >= -GAP_TOL [m], force x gap <= COMPLEMENTARITY_TOL [N m]
GAP_TOL, COMPLEMENTARITY_TOL = 1e-9, 1e-9
#: entries of the load part of the parameter vector: force, point (3), direction (3), compression,
#: its direction (3), contact stiffness
LOAD_SIZE = 12


class CompliantError(AclplanError):
    """A compliant-model request that cannot be met (no fibres, unknown ligament to remove...)."""


#: wrap objects whose fibres the model treats as straight lines (none: cylinders fixed in the femur and
#: ellipsoids fixed in the tibia are wrapped; the drawer's JSON lists such fibres, none on the bundled knees)
STRAIGHT_WRAPS: tuple = ()


def fibre_elements(fibres, wraps=None):
    """The fibres as length-measuring elements of the element model (length 0: h is the fibre's length):
    straight links, paths over a cylinder fixed in the femur (``cylinder_femur``) or over an ellipsoid fixed
    in the tibia (``ellipsoid_tibia``); those over a kind of wrap object in STRAIGHT_WRAPS as straight lines."""
    out = []
    for f in fibres:
        w = (wraps or {}).get(f.wrap) if f.wrap else None
        if f.wrap and w is None:
            raise CompliantError(f"fibre '{f.name}' wraps over '{f.wrap}', which is not among the knee's wrap objects")
        if w is None or w.kind in STRAIGHT_WRAPS:
            out.append(Ligament(f.name, f.femur, f.tibia, 0.0))
        elif w.kind == "cylinder" and w.side == "femur":
            out.append(el.WrappedLink(f.name, f.femur, f.tibia, 0.0, w.centre, *w.axes, w.dimensions[0]))
        elif w.kind == "ellipsoid" and w.side == "tibia":
            out.append(el.EllipsoidLink(f.name, f.femur, f.tibia, 0.0, w.centre, *w.axes, np.array(w.dimensions, float)))
        else:
            raise CompliantError(f"fibre '{f.name}' wraps over a {w.kind} fixed in the {w.side} ('{w.name}'): only "
                                 "cylinders fixed in the femur and ellipsoids fixed in the tibia are modelled")
    return tuple(out)


def straightened(knee, fibres) -> tuple:
    """Names of the fibres with a wrap object that the model treats as straight lines."""
    return tuple(f.name for f in fibres if f.wrap and knee.wraps[f.wrap].kind in STRAIGHT_WRAPS)


@dataclass(frozen=True)
class Topology:
    fibre_kinds: tuple[str, ...]
    contact_kinds: tuple[str, ...]

    @property
    def n_fibres(self) -> int:
        return len(self.fibre_kinds)


def _potential(ca, topo: Topology, planes: bool = False):
    """Symbolic potential, gaps and helpers: x = q (5), p = parameters (see :func:`parameters`); with ``planes`` the
    planes of the paths over tibial ellipsoids are unknowns too (``planes``: their symbols, ``plane_equations``,
    ``plane_guess``), see :func:`plane_functions`."""
    ops = casadi_ops()
    kinds = topo.fibre_kinds + topo.contact_kinds
    n_geom = el.geometry_size(kinds) + 1
    nf, nc = topo.n_fibres, len(topo.contact_kinds)
    q, theta = ca.SX.sym("q", 5), ca.SX.sym("flexion")
    rest = ca.SX.sym("parameters", n_geom + 2 * nf + LOAD_SIZE)
    geom = rest[:n_geom]
    l0, k = rest[n_geom:n_geom + nf], rest[n_geom + nf:n_geom + 2 * nf]
    load = rest[n_geom + 2 * nf:]
    force, point, d, comp, c, kc = load[0], load[1:4], load[4:7], load[7], load[8:11], load[11]
    groups, theta_ref = el.groups_symbolic(ops, kinds, geom)
    r = el.rotation(ops, theta, q[0], q[1], theta_ref)
    pos = q[2:5]
    extra = {}
    if planes:
        psi = ca.SX.sym("planes", topo.fibre_kinds.count("ellipsoid_tibia"))
        h, equations = el.plane_closure(groups, r, pos, len(kinds), psi, ops)
        extra = {"planes": psi, "plane_equations": equations, "plane_guess": el.plane_guesses(groups, r, pos, ops)}
    else:
        h, _, _ = el.evaluate(groups, r, pos, len(kinds), ops)
    eps = h[:nf] / l0 - 1.0
    signs = np.array([el.KINDS[kd].work_sign for kd in topo.contact_kinds])
    gap = -ca.DM(signs) * h[nf:] if nc else ca.SX(0, 1)
    x_p = pos + ca.mtimes(r, point)
    energy = ca.sum1(law.energy(eps, k, l0, ca.if_else)) - force * ca.dot(d, x_p) - comp * ca.dot(c, pos)
    energy = energy + 0.5 * kc * ca.sumsqr(ca.fmin(gap, 0.0))
    return {"q": q, "theta": theta, "p": ca.vertcat(theta, rest), "energy": energy, "gap": gap, "eps": eps,
            "x_p": x_p, "r": r, **extra}


@lru_cache(maxsize=16)
def functions(topo: Topology, rigid: bool):
    """IPOPT solver and evaluation Functions for a topology (cached; the knee is a parameter)."""
    import casadi as ca

    s = _potential(ca, topo)
    q, p = s["q"], s["p"]
    nlp = {"x": q, "p": p, "f": s["energy"]}
    if rigid and len(topo.contact_kinds):
        nlp["g"] = s["gap"]
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
            "ipopt.max_iter": 200, "show_eval_warnings": False, "ipopt.bound_relax_factor": 0.0}
    solver = ca.nlpsol("compliant_equilibrium", "ipopt", nlp, opts)
    lam = ca.SX.sym("lam", len(topo.contact_kinds))
    lagr = s["energy"] - (ca.dot(lam, s["gap"]) if rigid and len(topo.contact_kinds) else 0)
    grad = ca.gradient(lagr, q)
    evaluate = ca.Function("compliant_state", [q, p, lam],
                           [s["energy"], s["gap"], s["eps"], s["x_p"], s["r"], grad, ca.hessian(lagr, q)[0],
                            ca.jacobian(s["gap"], q), ca.gradient(lagr, s["theta"])],
                           ["q", "p", "lam"], ["energy", "gap", "strain", "load_point", "R", "residual", "hessian",
                                               "gap_jacobian", "dlagrangian_dtheta"])
    return solver, evaluate


@lru_cache(maxsize=16)
def plane_functions(topo: Topology, rigid: bool):
    """(state, guess) Functions of a topology with fibres over tibial ellipsoids, their paths' planes unknowns:
    state (q, p, lam, planes) -> residual (the Lagrangian's gradient at fixed planes), plane_equations, gap, strain,
    load_point, R; guess (q, p) -> the planes Newton starts from.  A state solves residual = 0 and plane_equations = 0
    together; its q is then an equilibrium of :func:`functions` (dL/dpsi = 0 where a path crosses its ellipsoid)."""
    import casadi as ca

    s = _potential(ca, topo, planes=True)
    q, p, psi = s["q"], s["p"], s["planes"]
    lam = ca.SX.sym("lam", len(topo.contact_kinds))
    lagr = s["energy"] - (ca.dot(lam, s["gap"]) if rigid and len(topo.contact_kinds) else 0)
    state = ca.Function("compliant_state_planes", [q, p, lam, psi],
                        [ca.gradient(lagr, q), s["plane_equations"], s["gap"], s["eps"], s["x_p"], s["r"]],
                        ["q", "p", "lam", "planes"], ["residual", "plane_equations", "gap", "strain", "load_point", "R"])
    return state, ca.Function("compliant_plane_guess", [q, p], [s["plane_guess"]], ["q", "p"], ["planes"])


def parameters(knee: KneeGeometry, fibres, theta, force=0.0, point=(0.0, 0.0, 0.0), direction=(1.0, 0.0, 0.0),
               compression=0.0, comp_direction=(0.0, 1.0, 0.0), contact_stiffness=0.0) -> np.ndarray:
    """The parameter vector p of the Functions (SI; directions in the femur frame)."""
    geom = el.geometry_vector(knee, fibre_elements(fibres, knee.wraps) + tuple(knee.contacts))
    l0 = np.array([f.slack_length for f in fibres])
    k = np.array([f.stiffness for f in fibres])
    load = np.concatenate([[force], point, direction, [compression], comp_direction, [contact_stiffness]])
    return np.concatenate([[theta], geom, l0, k, load])


def topology(knee: KneeGeometry, fibres) -> Topology:
    return Topology(tuple(e.kind for e in fibre_elements(fibres, knee.wraps)), tuple(c.kind for c in knee.contacts))


@dataclass(frozen=True)
class State:
    """One equilibrium of the compliant knee at a held flexion (SI, computation frame)."""

    flexion: float
    q: np.ndarray  # (beta, gamma, px, py, pz)
    R: np.ndarray
    converged: bool
    status: str
    residual: float  # max |stationarity| [N or N m]
    min_eigenvalue: float  # of the reduced stiffness (scaled coordinates) [J]
    stable: bool
    fibre_forces: np.ndarray  # (nf,) [N], >= 0
    fibre_strains: np.ndarray
    contact_forces: np.ndarray  # (nc,) [N], >= 0
    gaps: np.ndarray  # (nc,) [m]
    load_point: np.ndarray  # femur frame [m]
    mz: float  # reaction holding flexion [N m]
    energy: float
    failure: str = ""  # what an unconverged state missed (its residual, a contact's gap or complementarity), "" if none

    @property
    def ok(self) -> bool:
        return self.converged and self.stable


def _failure(residual, gap, lam, rigid_contacts) -> str:
    """What keeps an equilibrium from being accepted, each test with its figure and tolerance ("" if it is accepted:
    its stationarity residual below RESIDUAL_TOL and, with rigid contacts, no gap below -GAP_TOL and no contact force
    x gap above COMPLEMENTARITY_TOL)."""
    bits = [] if residual < RESIDUAL_TOL else [f"stationarity residual {residual:.2g} >= {RESIDUAL_TOL:g} N"]
    if rigid_contacts and not np.min(gap) >= -GAP_TOL:
        bits.append(f"a contact penetrates by {-np.min(gap):.2g} m > {GAP_TOL:g} m")
    if rigid_contacts and not np.max(lam * np.abs(gap)) <= COMPLEMENTARITY_TOL:
        bits.append(f"contact force x gap {np.max(lam * np.abs(gap)):.2g} > {COMPLEMENTARITY_TOL:g} N m")
    return "; ".join(bits)


def _reduced_min_eigenvalue(hess, jac, active) -> float:
    scale = np.diag([1.0, 1.0, LENGTH_SCALE, LENGTH_SCALE, LENGTH_SCALE])
    h = scale @ hess @ scale
    a = jac[active] @ scale if np.any(active) else np.zeros((0, 5))
    if a.shape[0]:
        _, sv, vt = np.linalg.svd(a)
        rank = int(np.sum(sv > 1e-9 * max(sv[0], 1e-300)))
        z = vt[rank:].T
    else:
        z = np.eye(5)
    if z.shape[1] == 0:
        return math.inf
    return float(np.min(np.linalg.eigvalsh(z.T @ h @ z)))


class CompliantKnee:
    """The compliant model of one knee: its fibres (optionally without a ligament) and settings."""

    def __init__(self, knee: KneeGeometry, remove: tuple = ()):
        if not knee.fibres:
            raise CompliantError(f"knee '{knee.name}' has no [[fibre]] tables: the compliant model needs its "
                                 "elastic fibres (see the README, 'Compliant knee')")
        groups = {f.ligament for f in knee.fibres} | {f.name for f in knee.fibres}
        for name in remove:
            if name not in groups:
                raise CompliantError(f"--remove {name}: knee '{knee.name}' has no ligament or fibre of that name "
                                     f"(it has {', '.join(sorted({f.ligament for f in knee.fibres}))})")
        self.knee = knee
        self.fibres = tuple(f for f in knee.fibres if f.ligament not in remove and f.name not in remove)
        self.removed = tuple(remove)
        self.straightened = straightened(knee, self.fibres)
        self.elements = fibre_elements(self.fibres, knee.wraps)
        self.rigid = knee.compliance.contact_stiffness == 0.0
        self._functions, self._motion, self._batch_terms = None, None, None

    @property
    def motion(self):
        """The knee's rigid passive motion (traced on first use; the drawer's guesses and its "held at rest" test)."""
        if self._motion is None:
            from .kinematics import KneeMotion

            self._motion = KneeMotion(self.knee)
        return self._motion

    @property
    def batch_terms(self):
        """The fibres and contacts as :mod:`planner.model.compliant_kkt` stacks them (made on first use)."""
        if self._batch_terms is None:
            from .compliant_kkt import Fixed

            self._batch_terms = Fixed.of(self.knee, self.fibres)
        return self._batch_terms

    @property
    def solver(self):
        """IPOPT (built on first use: the batched Newton of the drawer needs no CasADi expressions)."""
        return self._built()[0]

    @solver.setter
    def solver(self, value):
        self._functions = (value, self.evaluate)

    @property
    def evaluate(self):
        return self._built()[1]

    @property
    def n_planes(self) -> int:
        """How many fibres run over tibial ellipsoids (the planes of :func:`plane_functions`)."""
        return sum(e.kind == "ellipsoid_tibia" for e in self.elements)

    @property
    def plane_functions(self):
        return plane_functions(topology(self.knee, self.fibres), self.rigid)

    def _built(self):
        if self._functions is None:
            self._functions = functions(topology(self.knee, self.fibres), self.rigid)
        return self._functions

    def solve(self, theta, q0, **load) -> State:
        """The equilibrium at flexion theta from the guess q0 (load: see :func:`parameters`)."""
        p = parameters(self.knee, self.fibres, theta, contact_stiffness=self.knee.compliance.contact_stiffness, **load)
        nc = len(self.knee.contacts)
        kw = {"lbg": 0.0, "ubg": math.inf} if self.rigid and nc else {}
        sol = self.solver(x0=q0, p=p, **kw)
        stats = self.solver.stats()
        q = np.array(sol["x"]).ravel()
        lam = -np.array(sol["lam_g"]).ravel() if kw else np.zeros(nc)
        lam = np.maximum(lam, 0.0)
        out = self.evaluate(q=q, p=p, lam=lam)
        gap = np.array(out["gap"]).ravel() if nc else np.zeros(0)
        forces = lam if self.rigid else self.knee.compliance.contact_stiffness * np.maximum(-gap, 0.0)
        eps = np.array(out["strain"]).ravel()
        active = (lam > 1e-9) if self.rigid else np.zeros(nc, dtype=bool)
        jac = np.array(out["gap_jacobian"]).reshape(nc, 5) if nc else np.zeros((0, 5))
        mineig = _reduced_min_eigenvalue(np.array(out["hessian"]), jac, active)
        residual = float(np.max(np.abs(np.array(out["residual"]))))
        failure = _failure(residual, gap, lam, self.rigid and nc)
        converged = not failure  # by the equilibrium itself, not by IPOPT's status
        k = np.array([f.stiffness for f in self.fibres])
        return State(theta, q, np.array(out["R"]), converged, stats["return_status"], residual, mineig, mineig > 0.0,
                     law.force(eps, k), eps, forces, gap, np.array(out["load_point"]).ravel(),
                     -float(out["dlagrangian_dtheta"]), float(out["energy"]), failure)
