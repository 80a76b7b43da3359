"""The batch's terms of fibres that wrap over a cylinder fixed in the femur (:mod:`planner.model.compliant_kkt`):
the path's length and its first and second derivatives written out by hand, chained through the tibial
insertion x(q) = p + R t.  The tests check them against CasADi's automatic derivatives of the element
model (:func:`planner.model.elements.cylinder_path`) and against differences."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from . import ellipsoid_kernels as _ek
from . import ellipsoid_wrap as _ew
from . import fibres as law
from . import planes as _planes
from .backend import NUMPY
from .elements import cylinder_path
from .helpers import scatter_add
from .row_kernels import Constants, entries


def rotation_terms(hess, bb, bg, gg):
    """Add to the (beta, gamma) block of hess (..., 5, 5) a point's second derivatives through R: bb, bg, gg = g . (R_k v)
    for the rotation's second derivatives k (shape hess's leading axes)."""
    hess[..., 0, 0] += bb
    hess[..., 1, 1] += gg
    hess[..., 0, 1] += bg
    hess[..., 1, 0] += bg


def angle_block(hess, w, rv):
    """Add the second derivatives of w . x (w (M, 3)) to the (beta, gamma) block of hess."""
    rotation_terms(hess, *(np.einsum("mi,mi->m", w, rv[k]) for k in (3, 4, 5)))


@dataclass(frozen=True)
class _OverObjects:
    """Fibres (nw) that wrap over one kind of object: insertions, law, each object's centre and axes (rows, its
    x, y, z in the frame of the bone it is fixed to)."""

    femur: np.ndarray  # (nw, 3)
    tibia: np.ndarray  # (nw, 3)
    slack: np.ndarray  # (nw,)
    k: np.ndarray  # (nw,)
    centre: np.ndarray  # (nw, 3)
    axes: np.ndarray  # (nw, 3, 3)

    @functools.cached_property
    def kernel_columns(self):
        """The subclass's ``kernel_constants`` as the kernels take them, made once
        (:class:`planner.model.row_kernels.Constants`)."""
        return Constants(self.kernel_constants)


@dataclass(frozen=True)
class Wrapped(_OverObjects):
    """The fibres that wrap over a cylinder fixed in the femur (femur frame; the axes' z is the cylinder's axis)."""

    radius: np.ndarray  # (nw,)

    @functools.cached_property
    def kernel_constants(self) -> list:
        """The chain kernel's per-strand inputs: f, t, A, c, the radius, the slack length and the stiffness."""
        return [self.femur, self.tibia, entries(self.axes), self.centre, self.radius[:, None], self.slack[:, None],
                self.k[:, None]]


def cylinder_path_terms(y, z, radius):
    """Length (M,), gradient (M, 3) and Hessian (M, 3, 3) in y of the shortest path from y to z (M, 3, the
    cylinder's frame) around a cylinder of the given radius (M,), written out by hand (the element model's
    :func:`planner.model.elements.cylinder_path` gives the length; the tests check these against CasADi).

    Wrapped: with s the unrolled horizontal length, t = ds/dy_xy = (a/rho) e_rho + sigma (R/rho) e_psi and
    d2s/dy_xy2 = R^2/(a rho^2) e_rho e_rho' - sigma R/rho^2 (e_rho e_psi' + e_psi e_rho') + a/rho^2 e_psi e_psi',
    v = (s t, dz): grad = v / L, Hessian = (blockdiag(t t' + s d2s, 1) - grad grad') / L.
    Straight: grad = u, Hessian = (I - u u') / L."""
    length, grad = cylinder_path(NUMPY, y, z, radius)
    d = y - z
    straight = np.linalg.norm(d, axis=1)
    rho, rho_z = np.hypot(y[:, 0], y[:, 1]), np.hypot(z[:, 0], z[:, 1])
    a = np.sqrt(np.maximum(rho * rho - radius * radius, 0.0))
    dpsi = np.arctan2(z[:, 0] * y[:, 1] - z[:, 1] * y[:, 0], z[:, 0] * y[:, 0] + z[:, 1] * y[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = (np.abs(dpsi) - np.arccos(np.minimum(radius / rho, 1.0)) - np.arccos(np.minimum(radius / rho_z, 1.0)))
    wrapped = (phi > 0.0) & (rho > radius) & (rho_z > radius)
    u = d / straight[:, None]
    hess = (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / straight[:, None, None]
    if np.any(wrapped):
        w = wrapped
        yw, rw, aw, big_r = y[w], rho[w], a[w], radius[w]
        er = np.column_stack([yw[:, 0] / rw, yw[:, 1] / rw])
        ep = np.column_stack([-er[:, 1], er[:, 0]])
        sigma = np.where(dpsi[w] >= 0.0, 1.0, -1.0)
        t = (aw / rw)[:, None] * er + (sigma * big_r / rw)[:, None] * ep
        lw = length[w]
        s_len = np.sqrt(np.maximum(lw * lw - (yw[:, 2] - z[w, 2]) ** 2, 0.0))
        outer = lambda p, q: p[:, :, None] * q[:, None, :]  # noqa: E731
        d2s = ((big_r ** 2 / (aw * rw * rw))[:, None, None] * outer(er, er)
               - (sigma * big_r / (rw * rw))[:, None, None] * (outer(er, ep) + outer(ep, er))
               + (aw / (rw * rw))[:, None, None] * outer(ep, ep))
        blk = np.zeros((int(w.sum()), 3, 3))
        blk[:, :2, :2] = outer(t, t) + s_len[:, None, None] * d2s
        blk[:, 2, 2] = 1.0
        g = grad[w]
        hess[w] = (blk - outer(g, g)) / lw[:, None, None]
    return length, grad, hess


def _add_fibres(grad, hess, lengths, gq, hq, slack, k):
    """Add the fibres' energy terms (:func:`law_columns`) from the numpy forms' layout: lengths (M, nw), gq (M, nw, 5),
    hq (M, nw, 5, 5)."""
    m, nw = lengths.shape
    _add_terms(grad, hess, *law_columns(lengths.T, np.transpose(gq, (2, 1, 0)),
                                        np.transpose(hq.reshape(m, nw, 25), (2, 1, 0)), slack, k))


def law_columns(length, gq, hq, slack, k):
    """The fibres' energy gradients f dL/dq (5, nw, M) and Hessians (dF/dL) dL/dq dL/dq' + f d2L/dq2 (25, nw, M)
    (Blankevoort's law), in the kernels' layout: length (nw, M), gq (5, nw, M), hq (25, nw, M) (row by row); the
    numpy form of the compiled kernels' own (:func:`planner.model.ellipsoid_kernels.law_terms`)."""
    eps = length / slack[:, None] - 1.0
    f, fs = law.force(eps, k[:, None]), law.stiffness(eps, k[:, None]) / slack[:, None]
    return gq * f, hq * f + (gq[:, None] * (gq * fs)[None]).reshape(hq.shape)


def _add_terms(grad, hess, g, h):
    """Add the fibres' energy terms in the kernels' layout (g (5, nw, M), h (25, nw, M)), summed over the fibres."""
    g, h = (g[:, 0], h[:, 0]) if g.shape[1] == 1 else (g.sum(axis=1), h.sum(axis=1))  # (one: the states' own sums)
    grad += g.T
    hess += h.T.reshape(len(grad), 5, 5)


def taut_cells(length, slack, crossing=None):
    """(states, strands) of the cells of lengths (nw, M) above their strands' slack lengths (or NaN), strand by strand
    (:func:`cell_outputs`), those ``crossing`` (nw, M) left out: the others' energy terms are zero (Blankevoort's force
    and stiffness vanish at strains <= 0)."""
    taut = ~(length <= slack[:, None])
    if crossing is not None:
        taut &= ~crossing
    w, s_idx = np.nonzero(taut)
    return s_idx, w


def cell_terms(kernel, columns, s_cols, s_idx, w, g, h):
    """Add the energy terms of the cells (states ``s_idx``, strands ``w``) by the row ``kernel`` (outputs: the
    gradients (5, n), the Hessians (25, n)) into each state's g (5, 1, M) and h (25, 1, M); ``columns`` the
    strands' :attr:`_OverObjects.kernel_columns`, ``s_cols`` the states' columns (6, M)."""
    if not len(w):
        return
    out = cell_outputs(kernel, columns, s_cols, s_idx, w)
    scatter_add(g[:, 0], s_idx, out[0][:, 0])
    scatter_add(h[:, 0], s_idx, out[1][:, 0])


def cell_outputs(kernel, columns, s_cols, s_idx, w, extras=()) -> list:
    """The cells ``kernel``'s outputs ((k, 1, n) each) at the cells (states ``s_idx``, strands ``w``, strand by strand:
    w never decreasing): their states gathered (``s_cols``, the states' columns (6, M); take: ~8x faster than fancy
    indexing), their strands' constants read in place by the kernel (:meth:`planner.model.row_kernels.RowKernel.at_cells`;
    ``columns``: :attr:`_OverObjects.kernel_columns`), then the cells' own ``extras`` ((k, n) each)."""
    bounds = np.searchsorted(w, np.arange(columns.nw + 1))
    return kernel.at_cells([np.take(s_cols, s_idx, axis=1)] + list(extras), columns, bounds)


def wrapped_terms(wr: Wrapped, rot, p, grad, hess):
    """Add the energy's gradient and Hessian of the fibres over femoral cylinders; return their lengths (M, nw): by
    the compiled kernels (:func:`planner.model.ellipsoid_kernels.cylinder_kernels`: every length, then the taut
    cells' terms) where they build and the states' angles are known, else by numpy (:func:`_wrapped_terms_numpy`)."""
    kernels = _ek.cylinder_kernels() if rot.angles is not None else None
    if kernels is None:
        return _wrapped_terms_numpy(wr, rot, p, grad, hess)
    states = np.column_stack([rot.angles, p])
    length = kernels[0].grid([states], wr.kernel_columns)[0][0]  # (nw, M)
    g, h = np.zeros((5, 1, len(p))), np.zeros((25, 1, len(p)))
    cell_terms(kernels[1], wr.kernel_columns, states.T, *taut_cells(length, wr.slack), g, h)
    _add_terms(grad, hess, g, h)
    return length.T


def _wrapped_terms_numpy(wr: Wrapped, rot, p, grad, hess):
    """The numpy form of :func:`wrapped_terms`: every strand and state at once, x = p + R t, y = A (x - c) in the
    cylinder's frame A."""
    m, nw = len(p), len(wr.slack)
    rt = np.einsum("mkij,wj->mkwi", rot.mats, wr.tibia)  # R t and its derivatives in (beta, gamma): (M, 6, nw, 3)
    y = np.einsum("wij,mwj->mwi", wr.axes, p[:, None, :] + rt[:, 0] - wr.centre[None])
    z = np.broadcast_to(np.einsum("wij,wj->wi", wr.axes, wr.femur - wr.centre)[None], (m, nw, 3))
    length, gy, hy = cylinder_path_terms(y.reshape(-1, 3), z.reshape(-1, 3), np.tile(wr.radius, m))
    length = length.reshape(m, nw)
    gx = np.einsum("mwk,wki->mwi", gy.reshape(m, nw, 3), wr.axes)  # d/dx = A' d/dy
    hx = np.swapaxes(wr.axes, 1, 2)[None] @ hy.reshape(m, nw, 3, 3) @ wr.axes[None]
    eye = np.broadcast_to(np.eye(3)[None, None], (m, nw, 3, 3))
    dx = np.concatenate([rt[:, 1, :, :, None], rt[:, 2, :, :, None], eye], axis=3)  # dx/dq (M, nw, 3, 5)
    gq = np.einsum("mwi,mwik->mwk", gx, dx)
    hq = np.swapaxes(dx, 2, 3) @ hx @ dx
    gr = np.einsum("mwi,mkwi->mkw", gx, rt)  # gx . (R_k t): the second derivatives of x through R
    rotation_terms(hq, gr[:, 3], gr[:, 4], gr[:, 5])
    _add_fibres(grad, hess, length, gq, hq, wr.slack, wr.k)
    return length


def wrapped_lengths(wr: Wrapped, r, p) -> np.ndarray:
    """The path lengths (M, nw) alone (no derivatives); r (M, 3, 3) the states' rotations."""
    m, nw = len(p), len(wr.slack)
    x = p[:, None, :] + np.swapaxes(r @ wr.tibia.T, 1, 2)  # (M, nw, 3)
    y = np.einsum("wij,mwj->mwi", wr.axes, x - wr.centre[None])
    z = np.broadcast_to(np.einsum("wij,wj->wi", wr.axes, wr.femur - wr.centre)[None], (m, nw, 3))
    length, _ = cylinder_path(NUMPY, y.reshape(-1, 3), z.reshape(-1, 3), np.tile(wr.radius, m))
    return length.reshape(m, nw)


@dataclass(frozen=True)
class Ellipsoids(_OverObjects):
    """The fibres that wrap over an ellipsoid fixed in the tibia (tibia frame)."""

    semi: np.ndarray  # (nw, 3)

    @functools.cached_property
    def kernel_constants(self) -> list:
        """The chain kernels' per-strand inputs: f, the tibial end in the ellipsoid's frame, A, c, the semi-axes, the
        slack length and the stiffness."""
        return [self.femur, np.einsum("wij,wj->wi", self.axes, self.tibia - self.centre), entries(self.axes), self.centre,
                self.semi, self.slack[:, None], self.k[:, None]]


def ellipsoid_terms(el: Ellipsoids, rot, p, grad, hess, slack_bounds=False, planes=None):
    """Add the energy's gradient and Hessian of the fibres over tibial ellipsoids; return their lengths (M, nw): by
    the compiled chain kernels (:func:`planner.model.ellipsoid_kernels.chain_kernels`: the straight lines' lengths
    and the crossing test for every strand and state, the straight lines' terms where they are taut and do not cross,
    the wrapped paths where they cross) where they build and the states' angles are known; the paths the wrapped
    kernel has not settled by the late kernel's more steps, the states with a path that has not settled either by
    numpy (:func:`_ellipsoid_terms_numpy`).

    ``slack_bounds``: a crossing path whose tangent polygon (an upper bound of its length:
    :func:`planner.model.ellipsoid_kernels.polygon_bound`) is below its slack length is slack, its terms zero whatever
    its exact length: that bound is its length here (for a caller that needs the terms and the forces, not a slack
    strand's length), and the wrapped kernel skips it.
    ``planes`` (:meth:`planner.model.planes.Planes.rows`, a Newton's): the crossing paths with a carried plane by
    the carried kernel from it, the planes left for the states' next evaluation, its unsettled states marked."""
    kernels = _ek.chain_kernels() if rot.angles is not None else None
    if kernels is None:
        return _ellipsoid_terms_numpy(el, rot, p, grad, hess)
    states = np.column_stack([rot.angles, p])
    length, cut = kernels[0].grid([states], el.kernel_columns)  # (1, nw, M) each
    cut = cut[0] > 0.0
    g, h = np.zeros((5, 1, len(p))), np.zeros((25, 1, len(p)))  # the states' sums of their strands' terms
    cell_terms(kernels[2], el.kernel_columns, states.T, *taut_cells(length[0], el.slack, cut), g, h)  # straight lines
    w, s_idx = np.nonzero(cut)  # the crossing cells, strand by strand
    if slack_bounds and len(w):
        bound = cell_outputs(kernels[3], el.kernel_columns, states.T, s_idx, w)[0][0, 0]
        slack = bound < el.slack[w]
        length[0, w[slack], s_idx[slack]] = bound[slack]
        s_idx, w = s_idx[~slack], w[~slack]
    late = np.zeros(0, int)
    if len(w):
        lc, gc, hc, late = _crossing_cells(el, states.T, s_idx, w, planes)
        length[0, w, s_idx] = lc
        scatter_add(g[:, 0], s_idx, gc)  # each state's cells summed into its terms
        scatter_add(h[:, 0], s_idx, hc)
    elif planes is not None:
        planes.leave(s_idx, w, np.zeros(0), np.zeros((6, 0)), states)
    if len(late):  # every strand of those states by numpy
        sub = SimpleNamespace(mats=rot.mats[late])  # what the numpy terms read of the rotations
        g5, h5 = np.zeros((len(late), 5)), np.zeros((len(late), 5, 5))
        length[0][:, late] = _ellipsoid_terms_numpy(el, sub, p[late], g5, h5).T  # their terms summed into g5, h5
        g[:, 0, late], h[:, 0, late] = g5.T, h5.reshape(len(late), 25).T
    _add_terms(grad, hess, g, h)
    return length[0].T


def _crossing_cells(el, s_cols, s_idx, w, planes):
    """(lengths (n,), energy gradients (5, n), Hessians (25, n), states to redo by numpy) of the n crossing cells
    (states ``s_idx``, strands ``w``; the states' columns ``s_cols``): by the carried kernel where ``planes`` carries
    a plane close enough (:data:`planner.model.planes.LOOSE`), the others by the wrapped kernel from the guess, the late
    kernel where that has not settled; numpy's states where neither has."""
    n = len(w)
    res = [np.empty(n), np.empty((5, n)), np.empty((25, n)), np.empty(n), np.empty(n), np.empty((6, n))]

    def run(kernel, cells, extra=()):
        every = len(cells) == n  # (then no copies: the outputs are the results)
        out = cell_outputs(kernel, el.kernel_columns, s_cols, s_idx if every else s_idx[cells], w if every else w[cells],
                           extra)
        for i, got in enumerate((out[0][0, 0], out[1][:, 0], out[2][:, 0], out[3][0, 0], out[4][0, 0], out[5][:, 0])):
            if every:
                res[i] = got
            else:
                res[i][..., cells] = got
        return out[3][0, 0]

    fresh = np.arange(n)
    kernel = _ek.carried_kernel() if planes is not None else None
    if kernel is not None:
        start = planes.starts(s_idx, w, s_cols.T)
        carried = np.flatnonzero(np.isfinite(start))
        if len(carried):
            excess = run(kernel, carried, [start[None, carried]])
            near = excess <= _planes.LOOSE
            planes.unsettled[s_idx[carried[near & ~(excess <= _planes.CARRIED_SETTLED)]]] = True
            again = ~np.isfinite(start)
            again[carried[~near]] = True
            fresh = np.flatnonzero(again)  # (in the cells' order)
    redo = np.zeros(0, int)
    if len(fresh):
        redo = fresh[~(run(_ek.chain_kernels()[1], fresh) <= _ew.TERMS_SETTLED)]  # not settled: the late kernel's steps
        more = _ek.late_kernel() if len(redo) else None
        if more is not None:
            redo = redo[~(run(more, redo, [res[4][None, redo]]) <= _ew.TERMS_SETTLED)]
    if planes is not None:
        planes.leave(s_idx, w, res[4], res[5], s_cols.T)
    return res[0], res[1], res[2], np.unique(s_idx[redo]) if len(redo) else redo  # states with a path not settled


def _ellipsoid_terms_numpy(el: Ellipsoids, rot, p, grad, hess):
    """The numpy form of :func:`ellipsoid_terms`.  The path's derivatives in the femoral insertion's ellipsoid coordinates y come from
    :func:`planner.model.ellipsoid_wrap.path_terms`; y's own derivatives in q = (beta, gamma, p) by hand:
    y_i = (R a_i) . w - a_i . c with w = f - p (a_i the ellipsoid's axis rows, tibia frame), every strand and
    state at once (arrays (M, nw, ...))."""
    from .ellipsoid_wrap import path_terms

    m, nw = len(p), len(el.slack)
    # R a_i and its first and second derivatives in (beta, gamma): (M, 6, nw, 3 axes, 3)
    ra = np.einsum("mkij,wrj->mkwri", rot.mats, el.axes)
    w = el.femur[None] - p[:, None, :]  # (M, nw, 3)
    rw = np.einsum("mkwri,mwi->mkwr", ra, w)  # (R_k a_i) . w
    y = rw[:, 0] - np.einsum("wri,wi->wr", el.axes, el.centre)[None]
    a = np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)
    # every strand at every state in one evaluation (rows strand-major)
    length, gy, hy = path_terms(np.repeat(a, m, axis=0), y.transpose(1, 0, 2).reshape(-1, 3),
                                np.repeat(el.semi, m, axis=0), hessian=True, unsettled="nan")
    lengths = length.reshape(nw, m).T
    g = gy.reshape(nw, m, 3).transpose(1, 0, 2)  # (M, nw, 3)
    h = hy.reshape(nw, m, 3, 3).transpose(1, 0, 2, 3)
    jac = np.concatenate([rw[:, 1, :, :, None], rw[:, 2, :, :, None], -ra[:, 0]], axis=3)  # dy/dq (M, nw, 3, 5)
    gq = np.einsum("mwi,mwik->mwk", g, jac)
    hq = np.swapaxes(jac, 2, 3) @ h @ jac
    gr = np.einsum("mwr,mkwr->mkw", g, rw)  # g . (R_k a) . w: the second derivatives of y through R
    rotation_terms(hq, gr[:, 3], gr[:, 4], gr[:, 5])
    gb, gg = np.einsum("mwr,mwri->mwi", g, ra[:, 1]), np.einsum("mwr,mwri->mwi", g, ra[:, 2])
    hq[:, :, 0, 2:5] -= gb
    hq[:, :, 2:5, 0] -= gb
    hq[:, :, 1, 2:5] -= gg
    hq[:, :, 2:5, 1] -= gg
    _add_fibres(grad, hess, lengths, gq, hq, el.slack, el.k)
    return lengths


def ellipsoid_lengths(el: Ellipsoids, r, p) -> np.ndarray:
    """The path lengths (M, nw) alone; r (M, 3, 3) the states' rotations.  The femoral insertions in each
    ellipsoid's frame, y = A (R'(f - p) - c), from one matrix product for R'f (every state and strand) and
    the axes' rows column by column."""
    from .ellipsoid_wrap import path_lengths

    m, nw = len(p), len(el.slack)
    rt = np.swapaxes(r, 1, 2)
    xt = (rt.reshape(-1, 3) @ el.femur.T).reshape(m, 3, nw) - (rt @ p[:, :, None])  # R'(f - p): (M, 3, nw)
    xt -= el.centre.T[None]
    y = np.empty((m, nw, 3))
    for i in range(3):
        y[:, :, i] = sum(el.axes[None, :, i, j] * xt[:, j] for j in range(3))
    a = np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)
    rows = path_lengths(np.broadcast_to(a[None], (m, nw, 3)).reshape(-1, 3), y.reshape(-1, 3),
                        np.broadcast_to(el.semi[None], (m, nw, 3)).reshape(-1, 3))
    return rows.reshape(m, nw)


def groups_of(fixed) -> list:
    """The batch's wrapped groups (cylinders, then ellipsoids), those present."""
    return [g for g in (fixed.wrapped, getattr(fixed, "ellipsoids", None)) if g is not None]


def all_terms(fixed, rot, p, grad, hess, slack_bounds=False, planes=None) -> np.ndarray:
    """Every wrapped fibre's energy terms added; their lengths (M, nw) in (cylinders, ellipsoids) order (with
    ``slack_bounds`` and ``planes``, :func:`ellipsoid_terms`')."""
    parts = [np.zeros((len(p), 0))]
    if fixed.wrapped is not None:
        parts.append(wrapped_terms(fixed.wrapped, rot, p, grad, hess))
    if fixed.ellipsoids is not None:
        parts.append(ellipsoid_terms(fixed.ellipsoids, rot, p, grad, hess, slack_bounds, planes))
    return np.hstack(parts)


def all_lengths(fixed, r, p) -> np.ndarray:
    parts = [np.zeros((len(p), 0))]
    if fixed.wrapped is not None:
        parts.append(wrapped_lengths(fixed.wrapped, r, p))
    if fixed.ellipsoids is not None:
        parts.append(ellipsoid_lengths(fixed.ellipsoids, r, p))
    return np.hstack(parts)
