"""CasADi functions compiled to C loops over rows (planner.model.row_kernels): the virtual machine's numbers at every
row (the vector lanes, the scalar remainder, the rows shared among threads), the scalar build where the vector one
fails, None wherever nothing can be compiled; and the ellipsoid paths' kernels against the numpy iteration."""

import numpy as np
import pytest

from planner.model import compiled as comp
from planner.model import ellipsoid_kernels as ek
from planner.model import ellipsoid_wrap as ew
from planner.model import row_kernels as rk

ca = pytest.importorskip("casadi")
needs_compiler = pytest.mark.skipif(comp.compiler() is None, reason="no C compiler on the path")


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
    monkeypatch.setattr(ew, "_terms_kernel", lambda hessian: None)


@needs_compiler
def test_the_ellipsoid_kernels_give_the_numpy_iterations_lengths_and_terms(monkeypatch):
    """Lengths to 1e-15 m, gradients to 1e-11, Hessians to 1e-8 relative (the kernel takes its unrolled steps past
    the numpy iteration's stop), at 4,000 crossing paths; and with a single unrolled step most rows are not settled
    by the kernel and take the numpy iteration: the same numbers."""
    a, b, semi = _lenhart_like_rows(6000)
    assert len(a) > 2000
    fast = ew.path_lengths(a, b, semi), ew.path_terms(a, b, semi, hessian=True, unsettled="nan")
    assert ew._lengths_kernel() is not None and ew._terms_kernel(True) is not None
    with monkeypatch.context() as m:
        _without_kernels(m)
        plain = ew.path_lengths(a, b, semi), ew.path_terms(a, b, semi, hessian=True, unsettled="nan")
    assert np.all(np.isfinite(plain[0]))
    np.testing.assert_allclose(fast[0], plain[0], rtol=0, atol=1e-15)
    for got, want, tol in zip(fast[1], plain[1], (1e-15, 1e-11, 1e-8)):
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.nanmax(np.abs(want)))
    monkeypatch.setattr(ew, "LENGTH_KERNEL_STEPS", 1)
    monkeypatch.setattr(ew, "TERMS_KERNEL_STEPS", ew.TERMS_KERNEL_STEPS[:1])
    ek.lengths_kernel.cache_clear()
    ek.terms_kernel.cache_clear()
    try:
        length, _, excess = ew._lengths_kernel()(a, b, semi)
        assert np.mean(excess[:, 0] > ew.LENGTHS_SETTLED) > 0.5  # most rows left to numpy
        np.testing.assert_allclose(ew.path_lengths(a, b, semi), plain[0], rtol=0, atol=1e-15)
        for got, want, tol in zip(ew.path_terms(a, b, semi, hessian=True, unsettled="nan"), plain[1], (1e-15, 1e-11, 1e-8)):
            np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.nanmax(np.abs(want)))
    finally:
        ek.lengths_kernel.cache_clear()
        ek.terms_kernel.cache_clear()


@needs_compiler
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
