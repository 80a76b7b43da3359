"""The planes of the paths over ellipsoids carried through the batch's Newton (planner.model.planes): the carried
kernel's length, excess and plane derivative against numpy's settled planes (central differences of its iteration,
the lengths by its own planar length), the terms after the carried steps against the numpy terms, the Newton that
never calls an unsettled evaluation converged, and the batch with and without the carried planes."""

import contextlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.model import batch_newton as bn
from planner.model import ellipsoid_kernels as ek
from planner.model import ellipsoid_wrap as ew
from planner.model.backend import NUMPY
from planner.model.planes import CARRIED_SETTLED, LOOSE, Planes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_row_kernels import _lenhart_states, needs_kernels  # noqa: E402


def _by_hand(el, s):
    """(a, y, semi) (cells of every strand at every state, strand-major) of states s = (-(theta - theta_ref), beta,
    gamma, p) (M, 6): R = Rz(s0) Rx(s1) Ry(s2) written out here, y = A (R'(f - p) - c)."""
    def rz(x):
        return np.array([[math.cos(x), -math.sin(x), 0], [math.sin(x), math.cos(x), 0], [0, 0, 1]])

    def rx(x):
        return np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])

    def ry(x):
        return np.array([[math.cos(x), 0, math.sin(x)], [0, 1, 0], [-math.sin(x), 0, math.cos(x)]])

    nw = len(el.slack)
    ys = np.empty((nw, len(s), 3))
    for m, st in enumerate(s):
        r = rz(st[0]) @ rx(st[1]) @ ry(st[2])
        for w in range(nw):
            ys[w, m] = el.axes[w] @ (r.T @ (el.femur[w] - st[3:]) - el.centre[w])
    a = np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)
    return np.repeat(a, len(s), axis=0), ys.reshape(-1, 3), np.repeat(el.semi, len(s), axis=0)


@contextlib.contextmanager
def fine_differences():
    """Numpy's plane iteration on central differences 1e-5 rad apart instead of 1e-3: its planes then within ~1e-9 rad
    of the exact ones (truncation 1e4 x smaller, rounding ~5e-13 in the slope) where the default's lie up to ~1e-4
    rad off on the paths whose length is flat in the plane (the offset h^2 L_psipsipsi / (6 L_psipsi))."""
    kept = ew.FD_STEP
    ew.FD_STEP = 1e-5
    try:
        yield
    finally:
        ew.FD_STEP = kept


@pytest.fixture(scope="module")
def cells():
    """300 random lenhart2015 states, their crossing cells (strand-major), the numpy settled planes and lengths."""
    from planner.model import compliant_kkt as kkt

    _, _, fixed, theta, q = _lenhart_states(300, seed=5)
    el = fixed.ellipsoids
    rot = kkt.Rotations.of(theta, q, fixed.theta_ref)
    s = np.column_stack([rot.angles, q[:, 2:5]])
    a, y, semi = _by_hand(el, s)
    cut = ew.crosses(NUMPY, a, y, semi).astype(bool)
    with fine_differences():
        psi = ew.settled_planes(a, y, semi)
    return dict(el=el, s=s, rot=rot, p=q[:, 2:5], a=a, y=y, semi=semi, cut=cut, psi=psi, theta=theta, q=q, fixed=fixed,
                w=np.repeat(np.arange(len(el.slack)), len(s)), m=np.tile(np.arange(len(s)), len(el.slack)))


def _carried(c, psi, s=None):
    """The carried kernel's outputs at the crossing cells from planes psi (of the crossing cells)."""
    el, cut = c["el"], c["cut"]
    s = c["s"] if s is None else s
    consts = [v[c["w"][cut]] for v in el.kernel_constants]
    return ek.carried_kernel()(s[c["m"][cut]], *consts, psi[:, None])


@needs_kernels
def test_the_carried_kernel_measures_its_planes_offset_and_moves_the_plane_as_numpy_settles_it(cells):
    """At the crossing cells of 300 random lenhart2015 states, planes 3e-3 rad off numpy's settled ones: the kernel's
    length is numpy's planar length in that plane (1e-15 m), its excess the length's excess over the settled path to
    2 % (a second-order estimate), its next plane within 1e-6 rad of the settled one (one exact Newton step: the
    error squared); at the settled plane the excess is below CARRIED_SETTLED; the plane's derivative in the state
    equals central differences of numpy's settled planes (2e-3 relative) where the plane is well defined."""
    c = cells
    cut, a, y, semi, psi = c["cut"], c["a"], c["y"], c["semi"], c["psi"]
    assert cut.sum() > 500
    rng = np.random.default_rng(0)
    off = psi[cut] + 3e-3 * rng.choice([-1.0, 1.0], cut.sum())
    out = _carried(c, off)
    frame = ew._frame(NUMPY, a[cut] / semi[cut], y[cut] / semi[cut])
    planar = ew.planar_length(NUMPY, a[cut], y[cut], semi[cut], off, frame)
    np.testing.assert_allclose(out[0][:, 0], planar, rtol=0, atol=1e-15)
    settled = ew.path_lengths(a[cut], y[cut], semi[cut])
    over = planar - settled
    big = over > 1e-12  # (where the length is flat in the plane the excess is below rounding)
    assert big.mean() > 0.9
    np.testing.assert_allclose(out[3][big, 0], over[big], rtol=0.02)
    after = np.abs(out[4][:, 0] - psi[cut])
    assert np.median(after) < 1e-5 and np.quantile(after, 0.99) < 1e-4
    at = _carried(c, psi[cut])
    assert np.quantile(at[3][:, 0], 0.99) <= CARRIED_SETTLED
    frame_at = ew._frame(NUMPY, a[cut] / semi[cut], y[cut] / semi[cut])
    near = [ew.planar_length(NUMPY, a[cut], y[cut], semi[cut], psi[cut] + d, frame_at) for d in (-1e-3, 0.0, 1e-3)]
    firm = (near[0] - 2 * near[1] + near[2]) / 1e-6 > 1e-4  # the plane well defined (elsewhere numpy's is noise)
    assert firm.mean() > 0.9
    for k in range(6):
        h = 1e-4 if k < 3 else 1e-5  # rad, m
        moved = [c["s"].copy() for _ in range(2)]
        moved[0][:, k] += h
        moved[1][:, k] -= h
        with fine_differences():
            planes = [ew.settled_planes(*_by_hand(c["el"], st))[cut] for st in moved]
        diff = np.angle(np.exp(1j * (planes[0] - planes[1]))) / (2 * h)  # (a plane near +-pi may come back by 2 pi)
        np.testing.assert_allclose(at[5][firm, k], diff[firm], rtol=2e-3, atol=1e-3, err_msg=k)
    assert np.abs(at[5]).max() > 1.0  # the planes do move with the state


@needs_kernels
def test_ellipsoid_terms_from_carried_planes_reach_the_numpy_terms_and_mark_their_states_until_then(cells):
    """The batch's ellipsoid terms at 300 random states with planes carried (:class:`Planes`): planes carried from far
    off are made afresh (numpy's lengths at once), and the memo forgets the planes of the paths that do not cross; from
    the memo left by that evaluation moved 3e-3 rad off, the states are unsettled and every length is at or above numpy's; two more
    evaluations where they are settle every state, and lengths, gradients and Hessians equal the numpy terms' (1e-15
    m, 1e-11 and 1e-9 relative).  At states moved by 1e-6 the memo's derivative predicts the planes: the first
    evaluation there is settled, and without the derivative it is not."""
    from planner.model import compliant_kkt as kkt
    from planner.model import wrap_terms as wt

    c = cells
    el, rot, p, n = c["el"], c["rot"], c["p"], len(c["p"])

    def terms(r, planes=None, at=p):
        g, h = np.zeros((n, 5)), np.zeros((n, 5, 5))
        return wt.ellipsoid_terms(el, r, at, g, h, planes=planes), g, h

    with fine_differences():
        plain = terms(kkt.Rotations(rot.mats))  # the numpy terms
    memo = Planes(n, len(el.slack))
    memo.psi[:] = 0.0  # a plane carried for every path, 1 rad off the settled ones where they cross
    memo.psi[c["m"][c["cut"]], c["w"][c["cut"]]] = c["psi"][c["cut"]] + 1.0
    view = memo.rows(np.arange(n))
    fresh = terms(rot, view)
    assert view.unsettled.mean() < 0.05  # too far (LOOSE): from the guess, the wrapped kernel's settled planes (but
    # on a few paths whose length is so flat in the plane that 1 rad off is within LOOSE)
    ok = ~view.unsettled
    np.testing.assert_allclose(fresh[0][ok], plain[0][ok], rtol=0, atol=1e-14)  # (the wrapped kernel's planes by
    # central differences 1e-3 rad apart: up to ~4e-15 m long where the length is flat in the plane)
    known = np.isfinite(memo.psi)
    assert np.array_equal(known, c["cut"].reshape(len(el.slack), n).T)  # a plane where a path crosses, none elsewhere
    memo.psi[known] += 3e-3 * np.random.default_rng(1).choice([-1.0, 1.0], known.sum())
    view = memo.rows(np.arange(n))
    first = terms(rot, view)
    assert view.unsettled.mean() > 0.9
    assert np.all(first[0] >= plain[0] - 1e-15)
    left = []
    while not left or (left[-1] and len(left) < 30):
        view = memo.rows(np.arange(n))
        got = terms(rot, view)
        left.append(view.unsettled.sum())
    assert left[1] < 0.05 * n and left[-1] == 0
    np.testing.assert_allclose(got[0], plain[0], rtol=0, atol=1e-15)
    for x, y, tol in zip(got[1:], plain[1:], (1e-11, 1e-9)):
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * np.abs(y).max())
    kept = {k: v.copy() for k, v in memo.kept().items()}
    q = c["q"] + 1e-6 * np.random.default_rng(2).normal(size=c["q"].shape)
    moved = kkt.Rotations.of(c["theta"], q, c["fixed"].theta_ref)
    share = {}
    for with_moves in (True, False):
        again = Planes.seeded(kept["planes_psi"], kept["planes_moves"] * with_moves, kept["planes_s"])
        view = again.rows(np.arange(n))
        terms(moved, view, q[:, 2:5])
        share[with_moves] = view.unsettled.mean()
    assert share[True] < 0.02 and share[False] > 0.3, share


def test_the_newton_never_calls_an_unsettled_evaluation_converged_and_evaluates_it_again_in_the_same_calls():
    """atan(x) = 0 whose evaluations are marked unsettled the first two times a state's residual is small: the same
    roots as without the marks, each state evaluated twice more at its root (the same z), in the calls that step the
    others (no call of its own but at the end); a state unsettled for ever does not converge."""
    x0 = np.linspace(1.0, 8.0, 30)

    def run(marked):
        seen, calls = {}, []

        def fun(z, idx):
            calls.append(len(idx))
            x = z[:, 0]
            unsettled = np.zeros(len(idx), bool)
            for j, (i, v) in enumerate(zip(idx, x)):
                h = seen.setdefault(int(i), [])
                h.append(float(v))
                small = sum(abs(math.atan(u)) < 1e-12 for u in h)
                unsettled[j] = abs(math.atan(v)) < 1e-12 and marked(int(i), small)
            return np.arctan(x)[:, None], (1.0 / (1.0 + x * x))[:, None, None], {"unsettled": unsettled}

        z, done, _ = bn.newton(fun, x0[:, None], np.ones(1), tol=1e-12)
        return z[:, 0], done, seen, calls

    plain, done, seen_plain, calls_plain = run(lambda i, k: False)
    marked, done_m, seen_m, calls_m = run(lambda i, k: k <= 2)
    assert done.all() and done_m.all()
    np.testing.assert_array_equal(marked, plain)
    for i in range(len(x0)):
        assert seen_m[i][:len(seen_plain[i])] == seen_plain[i]
        assert seen_m[i][len(seen_plain[i]):] == [seen_plain[i][-1]] * 2  # again, where it is
    assert len(calls_m) <= len(calls_plain) + 2
    _, done_never, _, _ = run(lambda i, k: i == 3)
    assert not done_never[3] and done_never[np.arange(len(x0)) != 3].all()


@needs_kernels
def test_the_batch_with_carried_planes_gives_the_answers_made_afresh(monkeypatch):
    """40 grafts around the native insertions of lenhart2015 (some of which fail) at 0-90 deg by 10: the batch whose
    Newtons carry the planes gives the failures, forces (1e-7 N) and ATTs (1e-10 m) of the batch that makes every
    plane afresh, and the carried kernel takes most of the crossing paths (the wrapped kernel under a third of those it
    takes afresh)."""
    from planner.graft import compliant_batch as cb
    from planner.graft.exact import native_insertions
    from planner.model import row_kernels as rk
    from test_compliant_batch import load_quiet

    knee = load_quiet("lenhart2015")
    batch = cb.CompliantBatch(knee, np.radians(np.arange(0.0, 91.0, 10.0)), math.radians(30.0))
    t0, f0 = native_insertions(knee)
    rng = np.random.default_rng(3)
    t, f = t0 + rng.uniform(-0.015, 0.015, (40, 3)), f0 + rng.uniform(-0.015, 0.015, (40, 3))
    counts = {}
    real = rk.RowKernel.columns

    def counted(self, rows, groups):
        name = self._fn.__name__
        counts[name] = counts.get(name, 0) + rows[0].shape[1]
        return real(self, rows, groups)

    real_cells = rk.RowKernel.at_cells

    def counted_cells(self, by_cell, constants, bounds):
        name = self._fn.__name__
        counts[name] = counts.get(name, 0) + int(bounds[-1])
        return real_cells(self, by_cell, constants, bounds)

    monkeypatch.setattr(rk.RowKernel, "columns", counted)
    monkeypatch.setattr(rk.RowKernel, "at_cells", counted_cells)
    found = {}
    for carry in (False, True):
        monkeypatch.setattr(cb, "CARRY_PLANES", carry)
        counts.clear()
        found[carry] = batch.solve(t, f, 171e3, 90.0), dict(counts)
    (fresh, n_fresh), (carried, n_carried) = found[False], found[True]
    assert 0 < fresh.ok.sum() < 40
    np.testing.assert_array_equal(carried.reason, fresh.reason)
    np.testing.assert_allclose(carried.graft_force, fresh.graft_force, rtol=0, atol=1e-7)
    np.testing.assert_allclose(carried.att, fresh.att, rtol=0, atol=1e-10)
    wrapped = "ellipsoid_chain_terms_rows"
    assert n_carried.get("ellipsoid_chain_terms_carried_rows", 0) > 0.5 * n_fresh[wrapped]
    assert n_carried[wrapped] < n_fresh[wrapped] / 3
    assert LOOSE > CARRIED_SETTLED


@needs_kernels
def test_the_march_carries_each_states_planes_in_from_its_parent_and_a_loaded_state_from_its_unloaded_one(monkeypatch):
    """Every Newton of the march on lenhart2015 starts its unloaded states from the planes its parent angle's unloaded
    states of the same pairs ended with (none from the fixation state), its loaded states from their own unloaded
    states' (the same arrays, bit for bit)."""
    from planner.graft import compliant_batch as cb
    from planner.graft.exact import native_insertions
    from test_compliant_batch import load_quiet

    knee = load_quiet("lenhart2015")
    batch = cb.CompliantBatch(knee, np.radians(np.arange(0.0, 91.0, 15.0)), math.radians(30.0))
    t0, f0 = native_insertions(knee)
    rng = np.random.default_rng(4)
    t, f = t0 + rng.uniform(-3e-3, 3e-3, (6, 3)), f0 + rng.uniform(-3e-3, 3e-3, (6, 3))
    calls, real = [], batch._states

    def recorded(z0, ang, t_, f_, l0, kg, load, direction, planes=None):
        given = None if planes is None else [planes.psi.copy(), planes.moves.copy(), planes.s.copy()]  # (the Newton's)
        z, conv, out = real(z0, ang, t_, f_, l0, kg, load, direction, planes)
        pair = np.argmin(np.linalg.norm(t_[:, None] - t[None], axis=2), axis=1)
        calls.append((ang, pair, np.broadcast_to(load, (len(ang),)), given, out))
        return z, conv, out

    monkeypatch.setattr(batch, "_states", recorded)
    assert batch.solve(t, f, 171e3, 90.0).ok.all()
    parent = {j: p for level in batch._levels() for j, p in level}
    ended = {}  # (angle, pair) -> the planes an unloaded state ended with
    checked = {"fixation": 0, "parent": 0, "unloaded": 0}
    for ang, pair, load, planes, out in calls:
        if planes is None:  # the first level's Newton: from the fixation state, which carries none
            assert all(parent[j] < 0 for j in ang) and not np.any(load)
            checked["fixation"] += len(ang)
            for i, (j, k) in enumerate(zip(ang, pair)):
                ended[(j, k)] = [out[key][i] for key in ("planes_psi", "planes_moves", "planes_s")]
            continue
        for i, (j, k) in enumerate(zip(ang, pair)):
            given = [x[i] for x in planes]
            if load[i] > 0:
                source, kind = ended[(j, k)], "unloaded"
            elif parent[j] < 0:
                assert np.isnan(given[0]).all()
                checked["fixation"] += 1
                continue
            else:
                source, kind = ended[(parent[j], k)], "parent"
            for x, y in zip(given, source):
                np.testing.assert_array_equal(x, y)
            checked[kind] += 1
        for i, (j, k) in enumerate(zip(ang, pair)):
            if load[i] == 0:
                ended[(j, k)] = [out[key][i] for key in ("planes_psi", "planes_moves", "planes_s")]
    assert min(checked.values()) >= 6 and checked["parent"] >= 20, checked
    assert np.isfinite(np.concatenate([v[0] for v in ended.values()])).sum() > 20  # planes there to carry
