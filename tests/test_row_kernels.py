"""CasADi functions compiled to C loops over rows (planner.model.row_kernels): the virtual machine's numbers at every
row (the vector lanes, the scalar remainder, the rows shared among threads), the scalar build where the vector one
fails, None wherever nothing can be compiled; and the ellipsoid paths' kernels against the numpy iteration."""

import os

import numpy as np
import pytest

from planner.model import compiled as comp
from planner.model import ellipsoid_kernels as ek
from planner.model import ellipsoid_wrap as ew
from planner.model import row_kernels as rk

ca = pytest.importorskip("casadi")
needs_compiler = pytest.mark.skipif(comp.compiler() is None, reason="no C compiler on the path")
#: the knee's kernels, built once per process (ACLPLAN_NO_COMPILE=1 runs the numpy paths they are checked against)
needs_kernels = pytest.mark.skipif(comp.compiler() is None or bool(os.environ.get(comp.NO_COMPILE_ENV)),
                                   reason="no C compiler on the path, or ACLPLAN_NO_COMPILE set")


def _function(name="rows_f"):
    """Two inputs of different sizes, two outputs, every operation the kernels' helpers and vector maths cover."""
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    u = ca.atan2(x[0], y[0]) + ca.acos(ca.fmin(ca.fabs(x[1]), 1.0)) * ca.sin(y[1]) - ca.cos(x[2]) ** 2
    v = ca.if_else(x[0] > y[1], ca.sqrt(ca.fmax(x[2] * x[2], 1e-30)), ca.sign(y[0]) * ca.exp(x[1]) + ca.log(1 + y[1] ** 2))
    return ca.Function(name, [x, y], [u, ca.vertcat(v, u * v, x[0] - y[1])], {"cse": True})


def _rows(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (n, 3)), rng.uniform(-2, 2, (n, 2))


def _vm(f, x, y):
    out = f.map(len(x))(x.T, y.T)
    return [np.asarray(o).T for o in out]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    return tmp_path


@needs_compiler
@pytest.mark.parametrize("n", [1, 3, 7, 50, 25_001])
def test_a_row_kernel_gives_the_virtual_machines_numbers_at_every_row(cache, monkeypatch, n):
    """n = 1, 3, 7: the scalar remainder alone or with a vector; 25,001 rows: shared among two threads."""
    monkeypatch.setattr(rk, "THREADS", 2)
    f = _function()
    kernel = rk.row_kernel(f)
    assert kernel is not None
    x, y = _rows(n)
    got = kernel(x, y)
    assert [g.shape for g in got] == [(n, 1), (n, 3)]
    for g, want in zip(got, _vm(f, x, y)):
        np.testing.assert_allclose(g, want, rtol=1e-13, atol=1e-13)
    assert [g.shape for g in kernel(x[:0], y[:0])] == [(0, 1), (0, 3)]


@needs_compiler
@pytest.mark.parametrize("threads, n", [(1, 5), (1, 9_000), (2, 9_000), (3, 9_001)])
def test_a_grid_kernels_summed_outputs_are_the_sums_over_its_groups(cache, monkeypatch, threads, n):
    """A grid kernel (rows x groups) with outputs summed over the groups in the kernel: the per-cell outputs as without,
    the summed ones the sums of the virtual machine's over the groups, in one call and with the rows shared among
    threads (the groups are not: threads summing into the same rows would race)."""
    monkeypatch.setattr(rk, "THREADS", threads)
    f = _function("rows_sum")
    plain, summed = rk.row_kernel(f, per_row=1), rk.row_kernel(f, per_row=1, summed=(1,))
    summed.rows_per_thread = plain.rows_per_thread = 1000
    x, _ = _rows(n)
    groups = np.random.default_rng(3).uniform(-2, 2, (7, 2))
    each, total = plain.grid([x], [groups]), summed.grid([x], [groups])
    assert total[0].shape == (1, 7, n) and total[1].shape == (3, 1, n)
    np.testing.assert_array_equal(total[0], each[0])
    want = np.stack([_vm(f, x, np.broadcast_to(g, (n, 2)))[1].T for g in groups], axis=1)  # (3, 7, n)
    np.testing.assert_allclose(total[1][:, 0], want.sum(axis=1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(total[1][:, 0], each[1].sum(axis=1), rtol=1e-13, atol=1e-13)


@needs_compiler
@pytest.mark.parametrize("threads, n", [(1, 6), (1, 5_000), (3, 5_000)])
def test_a_cells_kernel_reads_each_cells_group_in_place(cache, monkeypatch, threads, n):
    """A cells kernel (each group its own run of rows: a strand's cells, its constants read in place): at n cells of 9
    groups of uneven sizes, some empty, each cell's outputs are the virtual machine's at its row and its group's
    input, in one call and with the groups shared among threads in runs of about equal rows; called with rows alone,
    every row is its own group."""
    monkeypatch.setattr(rk, "THREADS", threads)
    f = _function("rows_cells")
    kernel = rk.row_kernel(f, cells=(0,))
    kernel.rows_per_thread = 1000
    x, _ = _rows(n)
    groups = np.random.default_rng(5).uniform(-2, 2, (9, 2))
    sizes = np.random.default_rng(6).multinomial(n, [0.3, 0.0, 0.1, 0.25, 0.05, 0.0, 0.15, 0.1, 0.05])
    of = np.repeat(np.arange(9), sizes)  # each cell's group, group by group
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    got = kernel.at_cells([x.T], rk.Constants([groups]), bounds)
    assert [g.shape for g in got] == [(1, 1, n), (3, 1, n)]
    for g, want in zip(got, _vm(f, x, groups[of])):
        np.testing.assert_allclose(g[:, 0].T, want, rtol=1e-13, atol=1e-13)
    for g, want in zip(kernel(x[:7], groups[of[:7]]), _vm(f, x[:7], groups[of[:7]])):
        np.testing.assert_allclose(g, want, rtol=1e-13, atol=1e-13)
    for bad in (bounds[:-1], bounds[::-1], bounds + 1):  # a group too few, decreasing, not from 0: no read outside
        with pytest.raises(ValueError, match="bounds"):
            kernel.at_cells([x.T], rk.Constants([groups]), bad)
    with pytest.raises(TypeError, match="cells kernel"):  # its C loop's arguments are not a grid's
        kernel.columns([x.T], rk.Constants([groups]))
    with pytest.raises(TypeError, match="grid kernel"):
        rk.row_kernel(f, per_row=1).at_cells([x.T], rk.Constants([groups]), bounds)


@needs_compiler
def test_where_the_vector_build_fails_the_scalar_loop_gives_the_same_numbers(cache, monkeypatch):
    monkeypatch.setattr(rk, "VECTOR_FLAGS", rk.VECTOR_FLAGS + ("-fno-such-flag-anywhere",))
    f = _function("rows_scalar")
    kernel = rk.row_kernel(f)
    assert kernel is not None and not kernel.vector
    x, y = _rows(40, seed=1)
    for g, want in zip(kernel(x, y), _vm(f, x, y)):
        np.testing.assert_allclose(g, want, rtol=1e-14, atol=1e-14)


@needs_compiler
def test_the_kernel_is_cached_and_keyed_by_its_source(cache):
    rk.row_kernel(_function("rows_cached"))
    (so,) = cache.glob("rows_cached_rows-*.so")
    stamp = so.stat().st_mtime_ns
    rk.row_kernel(_function("rows_cached"))
    assert so.stat().st_mtime_ns == stamp and len(list(cache.glob("rows_cached_rows-*.so"))) == 1
    x = ca.SX.sym("x", 3)
    rk.row_kernel(ca.Function("rows_cached", [x], [ca.sin(x[0]) * x[1]]))
    assert len(list(cache.glob("rows_cached_rows-*.so"))) == 2


def test_without_a_compiler_or_straight_line_code_there_is_no_kernel(cache, monkeypatch):
    f = _function("rows_none")
    monkeypatch.setenv(comp.NO_COMPILE_ENV, "1")
    assert rk.row_kernel(f) is None
    monkeypatch.delenv(comp.NO_COMPILE_ENV)
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    assert rk.row_kernel(f) is None
    monkeypatch.delenv("CC")
    monkeypatch.setattr(comp, "compiler", lambda: None)
    assert rk.row_kernel(f) is None
    x = ca.MX.sym("x", 3)  # an MX function's code works in a work vector: not a row loop
    assert rk.loop_source(ca.Function("mx", [x], [ca.sin(x) * ca.dot(x, x)]), "mx_rows", True) is None
    assert not list(cache.glob("*.so"))


def _lenhart_like_rows(n, seed=4):
    """Crossing paths over lenhart2015's two ellipsoids from random ends around them, as in the knee."""
    rng = np.random.default_rng(seed)
    semi = np.where(rng.random(n)[:, None] < 0.5, [0.030, 0.018, 0.012], [0.025, 0.0054, 0.0053])
    a = semi * np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(0.9, 1.6, n), rng.uniform(-0.5, 0.5, n)])
    b = semi * np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-2.5, -1.1, n), rng.uniform(-0.9, 0.9, n)])
    cut = ew.crosses(ew.NUMPY, a, b, semi)
    return a[cut], b[cut], semi[cut]


def _without_kernels(monkeypatch):
    monkeypatch.setattr(ew, "_lengths_kernel", lambda: None)


@needs_kernels
def test_the_ellipsoid_length_kernel_gives_the_numpy_iterations_lengths(monkeypatch):
    """Lengths to 1e-15 m at 4,000 crossing paths (the kernel takes its unrolled steps past the numpy iteration's
    stop); and with a single unrolled step most rows are not settled by the kernel and take the numpy iteration: the
    same numbers."""
    a, b, semi = _lenhart_like_rows(6000)
    assert len(a) > 2000
    assert ew._lengths_kernel() is not None
    fast = ew.path_lengths(a, b, semi)
    with monkeypatch.context() as m:
        _without_kernels(m)
        plain = ew.path_lengths(a, b, semi)
    assert np.all(np.isfinite(plain)) and np.all(plain > np.linalg.norm(a - b, axis=1) + 1e-9)
    np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-15)
    monkeypatch.setattr(ew, "LENGTH_KERNEL_STEPS", 1)
    ek.lengths_kernel.cache_clear()
    try:
        _, _, excess = ew._lengths_kernel()(a, b, semi)
        assert np.mean(excess[:, 0] > ew.LENGTHS_SETTLED) > 0.5  # most rows left to numpy
        np.testing.assert_allclose(ew.path_lengths(a, b, semi), plain, rtol=0, atol=1e-15)
    finally:
        ek.lengths_kernel.cache_clear()


def _lenhart_states(n, seed=7):
    import warnings

    from anatomy import load_knee
    from planner.model import compliant_kkt as kkt
    from planner.model.compliant import CompliantKnee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee("lenhart2015")
    ck = CompliantKnee(knee)
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0, 100, n))
    q = np.column_stack([np.radians(rng.uniform(-5, 5, n)), np.radians(rng.uniform(-15, 15, n)),
                         rng.uniform(-6e-3, 6e-3, (n, 3))])
    return knee, ck, kkt.Fixed.of(knee, ck.fibres), theta, q


@needs_kernels
def test_the_chain_kernel_gives_the_batchs_numpy_ellipsoid_terms(monkeypatch):
    """The energy's gradient and Hessian of lenhart2015's 16 strands over its tibial ellipsoids at 3,000 random
    states, by the compiled chain kernel and by the batch's numpy terms (CasADi's derivatives at the settled plane,
    the chain rule through R by hand): lengths to 1e-15 m, gradient to 1e-11 and Hessian to 1e-9 relative.  States with a
    path the kernel has not settled are redone by the late kernel, those it has not settled by numpy: with one
    unrolled step in either, the same numbers."""
    from planner.model import compliant_kkt as kkt
    from planner.model import wrap_terms as wt

    _, _, fixed, theta, q = _lenhart_states(3000)
    el, p = fixed.ellipsoids, q[:, 2:5]
    rot = kkt.Rotations.of(theta, q, fixed.theta_ref)
    assert ek.chain_kernels() is not None and rot.angles is not None

    def terms(r):
        g, h = np.zeros((len(p), 5)), np.zeros((len(p), 5, 5))
        return wt.ellipsoid_terms(el, r, p, g, h), g, h

    fast, plain = terms(rot), terms(kkt.Rotations(rot.mats))  # without angles: the numpy terms
    assert np.all(np.isfinite(plain[1])) and np.abs(plain[1]).max() > 1.0

    def same(got):
        np.testing.assert_allclose(got[0], plain[0], rtol=0, atol=1e-15)
        for x, y, tol in zip(got[1:], plain[1:], (1e-11, 1e-9)):  # the Hessian moves with the plane's last 1e-7 rad
            np.testing.assert_allclose(x, y, rtol=0, atol=tol * np.abs(y).max())

    same(fast)
    monkeypatch.setattr(ew, "TERMS_KERNEL_STEPS", ew.TERMS_KERNEL_STEPS[:1])
    ek.chain_kernels.cache_clear()
    try:
        straight, wrapped, *_ = ek.chain_kernels()
        states = np.column_stack([rot.angles, p])
        consts = [el.femur, np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre),
                  np.swapaxes(el.axes, 1, 2).reshape(-1, 9), el.centre, el.semi, el.slack[:, None], el.k[:, None]]
        w, m = np.nonzero(straight.grid([states], consts)[1][0])
        assert len(w) > 0.2 * el.semi.shape[0] * len(p)  # many strands cross their ellipsoids
        out = wrapped(states[m], *(c[w] for c in consts))
        redo = out[3][:, 0] > ew.TERMS_SETTLED
        assert np.mean(np.isin(np.arange(len(p)), m[redo])) > 0.5  # most paths redone
        late = ek.late_kernel()(states[m[redo]], *(c[w[redo]] for c in consts), out[4][redo])
        settled = late[3][:, 0] <= ew.TERMS_SETTLED
        assert np.mean(settled) > 0.99  # from the first kernel's plane, 4 more steps settle nearly all
        numpy_terms, rows = wt._ellipsoid_terms_numpy, []
        monkeypatch.setattr(wt, "_ellipsoid_terms_numpy", lambda el, r, p, *a, **k: rows.append(len(p)) or
                            numpy_terms(el, r, p, *a, **k))
        same(terms(rot))  # by the late kernel, numpy for the states of the paths it leaves
        assert sum(rows) == len(np.unique(m[redo][~settled]))
        monkeypatch.setattr(ew, "LATE_KERNEL_STEPS", ew.LATE_KERNEL_STEPS[:1])
        ek.late_kernel.cache_clear()
        rows.clear()
        same(terms(rot))  # the late kernel settles few of them either: numpy redoes those states
        assert rows and rows[0] > 0.3 * len(p)
    finally:
        ek.chain_kernels.cache_clear()
        ek.late_kernel.cache_clear()


@needs_kernels
def test_slack_bounds_change_no_term_only_slack_wrapped_lengths():
    """kkt with slack_bounds (the batch's) at 2,000 random lenhart2015 states: the residual, KKT matrix, Hessian and
    forces are those without; a strain differs only where a path over an ellipsoid is slack, there by a bound above
    its exact length and still slack; a good part of the crossing paths are so bounded (the wrapped kernel skips
    them)."""
    from planner.model import compliant_kkt as kkt

    knee, _, fixed, theta, q = _lenhart_states(2000, seed=11)
    m, nc = len(q), len(knee.contacts)
    rng = np.random.default_rng(2)
    args = (theta, q, rng.uniform(0, 150, (m, nc)), rng.uniform(0, 150, m), rng.normal(size=(m, 3)), rng.normal(size=(m, 3)))
    exact, bounded = kkt.kkt(fixed, *args), kkt.kkt(fixed, *args, slack_bounds=True)
    for key in ("r", "J", "hessian", "fibre_forces", "gap", "gap_jacobian"):
        np.testing.assert_allclose(bounded[key], exact[key], rtol=1e-12, atol=1e-13 * np.abs(exact[key]).max(), err_msg=key)
    moved = np.abs(bounded["strain"] - exact["strain"]) > 1e-12  # (a kernel row's SIMD lane moves its numbers by ~1e-16)
    assert np.all(exact["strain"][moved] < 0.0) and np.all(bounded["strain"][moved] < 0.0)
    assert np.all(bounded["strain"][moved] > exact["strain"][moved])
    el = fixed.ellipsoids
    rot = kkt.Rotations.of(theta, q, fixed.theta_ref)
    n_cut = ek.chain_kernels()[0].grid([np.column_stack([rot.angles, q[:, 2:5]])], el.kernel_constants)[1].sum()
    assert moved.sum() > 0.2 * n_cut, (moved.sum(), n_cut)


@needs_kernels
def test_the_bound_kernel_is_the_polygon_at_the_crossing_cells():
    """The bounds kernel at the crossing (strand, state) cells of 2,000 random lenhart2015 states against
    ellipsoid_wrap.polygon_bound in numbers at the femoral end y = A (R'(f - p) - c) made here: to 1e-13 m, finite at
    almost every cell, and no shorter than the exact path; the straight kernel's crossing test against crosses()."""
    from planner.model import compliant_kkt as kkt
    from planner.model import wrap_terms as wt
    from planner.model.backend import NUMPY

    _, _, fixed, theta, q = _lenhart_states(2000, seed=5)
    el, p = fixed.ellipsoids, q[:, 2:5]
    r = kkt.rotation_matrices(theta, q[:, 0], q[:, 1], fixed.theta_ref)
    states = np.column_stack([kkt.Rotations.of(theta, q, fixed.theta_ref).angles, p])
    y = np.einsum("wij,mwj->mwi", el.axes, np.einsum("mji,mwj->mwi", r, el.femur[None] - p[:, None]) - el.centre[None])
    a = np.broadcast_to(np.einsum("wij,wj->wi", el.axes, el.tibia - el.centre)[None], y.shape)
    semi = np.broadcast_to(el.semi[None], y.shape)
    cut = ew.crosses(NUMPY, a, y, semi).astype(bool)  # (M, nw)
    kernels = ek.chain_kernels()
    np.testing.assert_array_equal(kernels[0].grid([states], el.kernel_constants)[1][0].T > 0, cut)
    w, s_idx = np.nonzero(cut.T)  # strand by strand, as the batch's cells
    got = wt.cell_outputs(kernels[3], el.kernel_columns, states.T, s_idx, w)[0][0, 0]
    cells = (a[s_idx, w], y[s_idx, w], semi[s_idx, w])
    want = ek.polygon_bound(NUMPY, *cells)
    assert np.isfinite(want).mean() > 0.999 and len(want) > 1000 and len(np.unique(w)) > 3
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    assert np.all(want >= ew.path_lengths(*cells) - 1e-15)


@needs_kernels
@pytest.mark.parametrize("name", ["lenhart2015", "sancisi2017"])
def test_the_grid_kernels_give_the_numpy_fibre_lengths(monkeypatch, name):
    """Every strand's length at 3,000 random states, through the grid kernels (straight, femoral cylinders, tibial
    ellipsoids) and through numpy (the element model's vectorised form): the same to 1e-15 m, in the knee's order."""
    import warnings

    from anatomy import load_knee
    from planner.model import compliant_kkt as kkt
    from planner.model import length_kernels as lk
    from planner.model.compliant import CompliantKnee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee = load_knee(name)
    ck = CompliantKnee(knee)
    fixed = kkt.Fixed.of(knee, ck.fibres)
    rng = np.random.default_rng(7)
    n = 3000
    theta = np.radians(rng.uniform(0, 100, n))
    q = np.column_stack([np.radians(rng.uniform(-5, 5, n)), np.radians(rng.uniform(-15, 15, n)),
                         rng.uniform(-6e-3, 6e-3, (n, 3))])
    assert lk._kernels() is not None
    fast = kkt.fibre_lengths(fixed, theta, q)
    monkeypatch.setattr(lk, "_kernels", lambda: None)
    _without_kernels(monkeypatch)
    plain = kkt.fibre_lengths(fixed, theta, q)
    assert fast.shape == plain.shape == (n, len(ck.fibres)) and np.all(np.isfinite(plain))
    np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-15)
    r = kkt.rotation_matrices(theta, q[:, 0], q[:, 1], fixed.theta_ref)
    chord = np.array([np.linalg.norm(f.femur - q[:, 2:5] - r @ f.tibia, axis=1) for f in ck.fibres]).T
    wraps = np.array([bool(f.wrap) for f in ck.fibres])
    np.testing.assert_allclose(fast[:, ~wraps], chord[:, ~wraps], rtol=0, atol=1e-15)
    assert np.all(fast[:, wraps] >= chord[:, wraps] - 1e-15)
    if name == "lenhart2015":  # its 24 wrapped strands do wrap at many of these states
        assert wraps.sum() == 24 and np.mean(fast[:, wraps] > chord[:, wraps] + 1e-6) > 0.2


@needs_kernels
def test_the_cylinder_chain_kernel_gives_the_batchs_numpy_cylinder_terms():
    """lenhart2015's 8 posterior-capsule strands over the femoral cylinder at 3,000 random states: the compiled
    kernel (CasADi's derivatives of the element model's closed form) against the batch's derivatives written out by
    hand: lengths to 1e-15 m, gradient and Hessian to 1e-12 relative; many of the strands wrap there."""
    from planner.model import compliant_kkt as kkt
    from planner.model import wrap_terms as wt

    _, _, fixed, theta, q = _lenhart_states(3000, seed=8)
    wr, p = fixed.wrapped, q[:, 2:5]
    rot = kkt.Rotations.of(theta, q, fixed.theta_ref)
    assert ek.cylinder_kernels() is not None

    def terms(r):
        g, h = np.zeros((len(p), 5)), np.zeros((len(p), 5, 5))
        return wt.wrapped_terms(wr, r, p, g, h), g, h

    fast, plain = terms(rot), terms(kkt.Rotations(rot.mats))
    np.testing.assert_allclose(fast[0], plain[0], rtol=0, atol=1e-15)
    for x, y in zip(fast[1:], plain[1:]):
        assert np.abs(y).max() > 1.0
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * np.abs(y).max())
    x = p[:, None, :] + np.einsum("mij,wj->mwi", rot.r, wr.tibia)
    assert np.mean(fast[0] > np.linalg.norm(x - wr.femur[None], axis=2) + 1e-6) > 0.2


def test_the_first_compilation_is_announced_once_on_a_terminal_only(monkeypatch, tmp_path):
    """The first build in a process says, on a terminal, that the kernels are being compiled and where they are
    cached; never twice, never on a pipe (a tool's output)."""
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(comp, "_NOTED", [])
    pipe, tty = io.StringIO(), Terminal()
    assert not comp.note_first_build(tmp_path, pipe) and pipe.getvalue() == ""
    assert comp.note_first_build(tmp_path, tty)
    assert not comp.note_first_build(tmp_path, tty)
    lines = tty.getvalue().splitlines()
    assert len(lines) == 1 and "compiling" in lines[0] and str(tmp_path) in lines[0]


def test_an_arrays_address_is_its_first_entrys_whether_writable_or_not():
    """row_kernels.address: the address numpy gives (x.ctypes.data) for writable, read-only, sliced and empty arrays;
    a kernel reads what a read-only input holds."""
    from planner.model.row_kernels import address

    x = np.arange(12.0).reshape(3, 4)
    ro = np.arange(6.0)
    ro.flags.writeable = False
    for a in (x, x[1:], np.ascontiguousarray(x[:, 1:]), ro, np.broadcast_to(np.ones(3), (3,)).copy(), np.zeros(0)):
        assert address(a) == a.ctypes.data
    import ctypes
    assert ctypes.c_double.from_address(address(ro[2:])).value == 2.0

