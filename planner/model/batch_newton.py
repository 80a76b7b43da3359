"""The batched Newton of :mod:`planner.model.compliant_kkt`'s equations: many independent small systems damped together,
their residuals scaled to forces, and the stability test of their states (the smallest eigenvalue of the Lagrangian's
Hessian on the contacts' tangent space)."""

from __future__ import annotations

import numpy as np


#: residual scales: moments [N m] over LENGTH (the compliant model's 50 mm) weigh like forces [N];
#: a gap [m] times GAP_STIFFNESS [N/m] is a force
GAP_STIFFNESS = 1e5
#: a batched state has converged when every scaled residual is below this [N] (a force error of about
#: 1e-7 N / 1e5 N/m = 1e-12 m of displacement)
NEWTON_TOL = 1e-7
NEWTON_MAX_ITER = 40
LINE_SEARCH_STEPS = 12


def residual_scale(nz: int, nc: int) -> np.ndarray:
    """Weights that make every residual of z = (q, lambda, extra...) a force [N]."""
    from .compliant import LENGTH_SCALE

    s = np.ones(nz)
    s[:2] = 1.0 / LENGTH_SCALE
    s[5:5 + nc] = GAP_STIFFNESS
    return s


def _solve_steps(jac, r):
    """Newton steps (k, nz); NaN rows where the Jacobian is singular (compiled where it builds:
    :func:`planner.model.helpers.solve_small`, else numpy's LAPACK)."""
    from .helpers import solve_small

    with np.errstate(all="ignore"):
        steps = solve_small(jac, -r)
    if steps is not None:
        return steps
    try:
        return np.linalg.solve(jac, -r[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full(r.shape, np.nan)
        for i in range(len(r)):
            try:
                out[i] = np.linalg.solve(jac[i], -r[i])
            except np.linalg.LinAlgError:
                pass
        return out


def _merit(r, scale):
    m = np.sum((r * scale) ** 2, axis=1)
    return np.where(np.isfinite(m), m, np.inf)


class _Kept:
    """Each state's extras from its last accepted evaluation: the evaluations' extras kept by reference (rows ``take``
    of one for the states ``idx``) and gathered once at the end, a state's rows copied once instead of at each of its
    ~4 evaluations; the "unsettled" marks, which the Newton reads as it goes, at once (NaN: never stored)."""

    def __init__(self, size: int):
        self.size, self.records, self.unsettled = size, [], None

    def keep(self, idx, extras, take):
        self.records.append((idx, extras, take))
        if "unsettled" in extras:
            if self.unsettled is None:
                self.unsettled = np.full(self.size, np.nan)
            self.unsettled[idx] = extras["unsettled"][take]

    def gathered(self) -> dict:
        last = np.full(self.size, -1)
        for k, (idx, _, _) in enumerate(self.records):
            last[idx] = k
        out = {}
        for k, (idx, extras, take) in enumerate(self.records):
            mine = last[idx] == k
            rows = np.arange(len(idx))[mine] if isinstance(take, slice) else np.asarray(take)[mine]
            for key, val in extras.items():
                if key not in out:
                    out[key] = np.full((self.size,) + val.shape[1:], np.nan)
                out[key][idx[mine]] = val[rows]
        return out


#: backtracking with at most FEW_STATES states left tries the next TRIALS_AT_ONCE step lengths in one call (the step
#: taken is the same, the first acceptable one: a small call costs its fixed overhead, not its rows)
FEW_STATES = 32
TRIALS_AT_ONCE = 4


def _backtrack(fun, z, active, dz, r, jac, m0, scale, store, taken=None):
    """Take each state's Newton step dz, halved until its scaled residual drops (Armijo; the smallest step taken
    anyway: the next iteration may recover): z, r, jac and the extras updated in place.  The full steps in one call,
    then the halvings, several at once where few states are left.  The states ``taken`` take their step (zero: an
    evaluation again) whatever their residual."""
    pending, k = np.arange(len(active)), 0
    while len(pending) and k < LINE_SEARCH_STEPS:
        ks = np.arange(k, min(k + (TRIALS_AT_ONCE if k and len(pending) <= FEW_STATES else 1), LINE_SEARCH_STEPS))
        rows, alpha = np.repeat(pending, len(ks)), np.tile(0.5 ** ks, len(pending))
        trial = z[active[rows]] + alpha[:, None] * dz[rows]
        rt, jt, ext = fun(trial, active[rows])
        ok = (_merit(rt, scale) <= (1.0 - 1e-4 * alpha) * m0[rows]) | np.tile(ks == LINE_SEARCH_STEPS - 1, len(pending))
        if taken is not None:
            ok |= taken[rows]
        ok = ok.reshape(len(pending), len(ks))
        has = ok.any(axis=1)
        pick, took = np.flatnonzero(has) * len(ks) + np.argmax(ok[has], axis=1), pending[has]
        z[active[took]], r[took], jac[took] = trial[pick], rt[pick], jt[pick]
        store.keep(active[took], ext, pick)
        pending, k = pending[~has], k + len(ks)


def newton(fun, z0, scale, max_iter=NEWTON_MAX_ITER, tol=NEWTON_TOL):
    """Damped Newton on many independent systems: fun(z (k, nz), idx (k,)) -> (r (k, nz), J (k, nz, nz),
    extras: dict of (k, ...) arrays) for the states idx.  Backtracking on the scaled residual norm.
    Returns (z, converged (M,), the extras at the returned z).  An evaluation whose extras mark a state
    "unsettled" (an inexact evaluation: :mod:`planner.model.planes`) never makes it converged: where its residual
    is small enough, the state is evaluated again where it is (its planes a step further)."""
    z = np.array(z0, dtype=float)
    done = np.zeros(len(z), bool)
    active = np.arange(len(z))
    r, jac, extras = fun(z, active)
    store = _Kept(len(z))
    store.keep(active, extras, slice(None))
    for _ in range(max_iter):
        small = np.all(np.abs(r * scale) < tol, axis=1)
        again = small & (store.unsettled[active] > 0) if store.unsettled is not None else np.zeros(len(active), bool)
        done[active[small & ~again]] = True
        go = ~small | again
        active, r, jac, again = active[go], r[go], jac[go], again[go]
        if not len(active):
            break
        dz = np.zeros(r.shape)  # the unsettled states' step: none, evaluated again where they are
        dz[~again] = _solve_steps(jac[~again], r[~again])
        alive = np.all(np.isfinite(dz), axis=1)
        active, r, jac, dz, again = active[alive], r[alive], jac[alive], dz[alive], again[alive]
        _backtrack(fun, z, active, dz, r, jac, _merit(r, scale), scale, store, again)
    return z, done, store.gathered()


def reduced_min_eigenvalues(hessian, gap_jacobian) -> np.ndarray:
    """The smallest eigenvalue of the Lagrangian's Hessian on the tangent space of the (closed)
    contacts, coordinates scaled as :func:`planner.model.compliant._reduced_min_eigenvalue` scales them (compiled where
    it builds: :func:`planner.model.helpers.reduced_min_eigenvalues`; numpy's QR and eigvalsh here)."""
    from .compliant import LENGTH_SCALE
    from .helpers import reduced_min_eigenvalues as compiled

    s = np.array([1.0, 1.0, LENGTH_SCALE, LENGTH_SCALE, LENGTH_SCALE])
    fast = compiled(hessian, gap_jacobian, s)
    if fast is not None:
        return fast
    h = hessian * s[None, :, None] * s[None, None, :]
    nc = gap_jacobian.shape[1]
    if nc == 0:
        return np.linalg.eigvalsh(h)[:, 0]
    q, _ = np.linalg.qr(np.swapaxes(gap_jacobian * s[None, None, :], 1, 2), mode="complete")  # (M, 5, 5)
    z = q[:, :, nc:]  # (M, 5, 5 - nc): the tangent space (QR: ~1.6x faster than the SVD on these small matrices)
    return np.linalg.eigvalsh(np.swapaxes(z, 1, 2) @ h @ z)[:, 0]
