"""The drawer's states by one batched Newton over every flexion angle (:mod:`planner.model.compliant_kkt`),
before IPOPT.

The drawer's states are minima of the compliant knee's potential with unilateral contacts; on the bundled knees
every contact stays closed under the drawer.  With the contacts taken closed, a state is a root of the KKT
equations, which the batched Newton solves for all angles at once, from the rigid passive pose (unloaded) and
from the previous load's state (loaded).  A root is the drawer's state when it is what IPOPT's state would be
checked to be: converged (every scaled residual below the Newton tolerance), every contact force positive (a
contact with a negative force would open: the closed-contact root is then not the unilateral minimum) and stable
(the Lagrangian's Hessian positive definite on the contacts' tangent space).  Where it is not, :func:`drawer`
solves that angle with IPOPT (:meth:`CompliantKnee.solve`), as before; an elastic-foundation knee always does.

The reaction Mz holding the flexion is -dL/dtheta of the Lagrangian L = Pi - lambda . gap at the state (the
envelope theorem: q stationary), by central differences of the fibre lengths, the gaps and the load point in
theta (THETA_STEP); the tests check it against the IPOPT path's automatic derivative.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from anatomy import AclplanError

from . import compliant_kkt as kkt
from . import fibres as law
from .compliant import CompliantKnee, State

#: the central-difference step of Mz in theta [rad]
THETA_STEP = 1e-6
#: a contact force must exceed this for a closed-contact root to be the unilateral state [N]
CLOSED_FORCE = 1e-9
#: an open contact's gap must be at least this [m] (compliant.GAP_TOL: IPOPT's states may penetrate no deeper)
GAP_TOL_OPEN = -1e-9
STATUS = "Solve_Succeeded (batched Newton, contacts closed)"
_KEYS = ("r", "hessian", "gap_jacobian", "gap", "fibre_forces", "strain", "R", "load_point")


def applicable(ck: CompliantKnee) -> bool:
    """Whether the batched Newton models this knee: rigid contacts of the kinds compliant_kkt writes out."""
    return ck.rigid and all(c.kind in ("sphere_on_plane", "sphere_on_sphere") for c in ck.knee.contacts)


def fixed_terms(ck: CompliantKnee, point) -> kkt.Fixed:
    return replace(ck.batch_terms, load_point=np.asarray(point, float))


def _mz(fixed, theta, q, lam, load, direction, comp_dir, forces):
    """-dL/dtheta [N m] of M states by central differences (see the module docstring)."""
    h = THETA_STEP
    bare = replace(fixed, femur=np.zeros((0, 3)), tibia=np.zeros((0, 3)), slack=np.zeros(0), k=np.zeros(0), wrapped=None,
                   ellipsoids=None, order=None)  # the contacts and the load point alone: their gaps and its position
    terms = []
    for s in (1.0, -1.0):
        out = kkt.kkt(bare, theta + s * h, q, lam, load, direction, comp_dir)
        lengths = kkt.fibre_lengths(fixed, theta + s * h, q)
        terms.append((lengths, out["gap"], out["load_point"]))
    (lp, gp, xp), (lm, gm, xm) = terms
    dl = (np.einsum("mf,mf->m", forces, lp - lm) - load * np.einsum("mi,mi->m", direction, xp - xm)
          - np.einsum("mc,mc->m", lam, gp - gm)) / (2.0 * h)
    return -dl


def _round(ck, fixed, closed, theta, z0, load, direction, comp_dir):
    """(States or None, contact forces) of M states with the contacts ``closed`` (nc bool) closed, the others open."""
    nc = len(fixed.contacts)
    sub = replace(fixed, contacts=tuple(c for c, keep in zip(fixed.contacts, closed) if keep))
    ns = len(sub.contacts)

    def fun(z, idx):
        out = kkt.kkt(sub, theta[idx], z[:, :5], z[:, 5:], load[idx], direction[idx], comp_dir[idx], slack_bounds=True)
        return out["r"], out["J"], {k: out[k] for k in _KEYS}  # (the strains reported are the full evaluation's)

    result, lam = [None] * len(theta), np.zeros((len(theta), nc))
    try:
        with np.errstate(all="ignore"):
            z, conv, out = kkt.newton(fun, z0, kkt.residual_scale(5 + ns, ns))
    except (AclplanError, np.linalg.LinAlgError):
        return result, np.full((len(theta), nc), np.nan)
    q, lam[:, closed] = z[:, :5], z[:, 5:]
    good = conv & np.all(z[:, 5:] > CLOSED_FORCE, axis=1) & np.all(np.isfinite(z), axis=1)
    if not np.any(good):
        return result, np.where(conv[:, None], lam, np.nan)
    full = kkt.kkt(fixed, theta[good], q[good], lam[good], load[good], direction[good], comp_dir[good])
    gaps, strains = np.full((len(theta), nc), np.nan), np.full(out["strain"].shape, np.nan)
    gaps[good], strains[good] = full["gap"], full["strain"]  # every path's exact length (the Newton's: slack bounds)
    good &= np.all(np.where(closed, True, gaps >= GAP_TOL_OPEN), axis=1)  # an open contact must not penetrate
    eig = np.full(len(z), -np.inf)
    if np.any(good):
        eig[good] = kkt.reduced_min_eigenvalues(out["hessian"][good], out["gap_jacobian"][good])
    good &= eig > 0.0
    idx = np.flatnonzero(good)
    if not len(idx):
        return result, np.where(conv[:, None], lam, np.nan)
    opened = [c.name for c, keep in zip(fixed.contacts, closed) if not keep]
    status = STATUS if not opened else f"Solve_Succeeded (batched Newton, {', '.join(opened)} open)"
    forces = out["fibre_forces"][idx]
    mz = _mz(fixed, theta[idx], q[idx], lam[idx], load[idx], direction[idx], comp_dir[idx], forces)
    k = np.array([f.stiffness for f in ck.fibres])
    l0 = np.array([f.slack_length for f in ck.fibres])
    for n, i in enumerate(idx):
        eps, xp = strains[i], out["load_point"][i]
        energy = float(np.sum(law.energy(eps, k, l0)) - load[i] * direction[i] @ xp - fixed.compression * comp_dir[i] @ q[i, 2:5])
        result[i] = State(float(theta[i]), q[i].copy(), out["R"][i], True, status, float(np.max(np.abs(out["r"][i, :5]))),
                          float(eig[i]), True, forces[n], eps, lam[i].copy(), gaps[i], xp, float(mz[n]), energy)
    return result, np.where(conv[:, None], lam, np.nan)


def states(ck: CompliantKnee, fixed: kkt.Fixed, theta, z0, load, direction, comp_dir) -> list:
    """The accepted State of each of M states (theta (M,), guesses z0 (M, 5 + nc), loads (M,), load directions
    (M, 3), compression directions (M, 3)), or None where the batched Newton does not give one.  First every
    contact closed; where a converged root has a negative contact force, once more with those contacts open."""
    theta, load = np.asarray(theta, float), np.asarray(load, float)
    nc = len(fixed.contacts)
    result, lam = _round(ck, fixed, np.ones(nc, bool), theta, z0, load, direction, comp_dir)
    retry = [i for i in range(len(theta)) if result[i] is None and np.all(np.isfinite(lam[i])) and np.any(lam[i] < 0.0)]
    for pattern in {tuple(lam[i] > 0.0) for i in retry}:
        rows = np.array([i for i in retry if tuple(lam[i] > 0.0) == pattern])
        closed = np.array(pattern)
        z = np.hstack([z0[rows, :5], lam[rows][:, closed]])
        got, _ = _round(ck, fixed, closed, theta[rows], z, load[rows], direction[rows], comp_dir[rows])
        for i, st in zip(rows, got):
            result[i] = st
    return result
