"""CasADi functions compiled to C (planner.model.compiled): the same numbers as the virtual machine, a cache that
is keyed by the source, and the virtual machine wherever compiling is not possible."""

import numpy as np
import pytest

from planner.model import compiled as comp

ca = pytest.importorskip("casadi")
needs_compiler = pytest.mark.skipif(comp.compiler() is None, reason="no C compiler on the path")


def _function(name="f", power=3.0):
    x = ca.SX.sym("x", 3)
    y = ca.sin(x[0]) * ca.exp(x[1]) + x[2] ** power
    return ca.Function(name, [x], [y, ca.gradient(y, x), ca.hessian(y, x)[0]])


@needs_compiler
def test_the_compiled_ellipsoid_derivatives_equal_the_virtual_machine(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    from planner.model import ellipsoid_wrap as ew

    fast = ew._derivative_function.__wrapped__(True)  # noqa: SLF001 - built again, here with the cache in tmp_path
    monkeypatch.setenv(comp.NO_COMPILE_ENV, "1")
    plain = ew._derivative_function.__wrapped__(True)  # noqa: SLF001
    assert plain.is_a("SXFunction") and not fast.is_a("SXFunction")
    rng = np.random.default_rng(3)
    k = 200
    a = np.column_stack([rng.uniform(0.025, 0.04, k), rng.uniform(-0.01, 0.01, k), rng.uniform(-0.01, 0.01, k)])
    b = np.column_stack([rng.uniform(-0.04, -0.025, k), rng.uniform(-0.01, 0.01, k), rng.uniform(-0.01, 0.01, k)])
    semi = np.tile([0.02, 0.015, 0.018], (k, 1))
    psi = rng.uniform(-0.2, 0.2, (1, k))
    for x, y in zip(fast(a.T, b.T, semi.T, psi), plain(a.T, b.T, semi.T, psi)):
        x, y = np.asarray(x), np.asarray(y)
        assert np.all(np.isfinite(x))
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max())
    assert len(list(tmp_path.glob("ellipsoid_path_hessian-*.so"))) == 1


@needs_compiler
def test_the_cache_is_reused_and_keyed_by_the_source(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    f = comp.compiled(_function())
    (so,) = tmp_path.glob("f-*.so")
    stamp = so.stat().st_mtime_ns
    comp.compiled(_function())
    assert so.stat().st_mtime_ns == stamp and len(list(tmp_path.glob("*.so"))) == 1
    g = comp.compiled(_function(power=4.0))  # another expression, another object
    assert len(list(tmp_path.glob("f-*.so"))) == 2
    x = np.array([0.3, -0.2, 1.1])
    assert float(f(x)[0]) == pytest.approx(np.sin(0.3) * np.exp(-0.2) + 1.1 ** 3, rel=1e-14)
    assert float(g(x)[0]) == pytest.approx(np.sin(0.3) * np.exp(-0.2) + 1.1 ** 4, rel=1e-14)
    np.testing.assert_allclose(np.asarray(f(x)[2]), np.asarray(_function()(x)[2]), rtol=1e-14)


@needs_compiler
def test_a_compiler_that_takes_too_long_leaves_the_virtual_machine(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    monkeypatch.setattr(comp, "COMPILE_TIMEOUT_S", 1e-3)
    f = _function("slow")
    assert comp.compiled(f) is f and not list(tmp_path.glob("*.so"))


def test_without_a_working_compiler_the_function_stays_on_the_virtual_machine(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    f = _function()
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    assert comp.compiled(f) is f and not list(tmp_path.glob("*.so"))
    monkeypatch.setenv(comp.NO_COMPILE_ENV, "1")
    monkeypatch.delenv("CC")
    assert comp.compiled(f) is f
    monkeypatch.delenv(comp.NO_COMPILE_ENV)
    monkeypatch.setattr(comp, "compiler", lambda: None)
    assert comp.compiled(f) is f
    unwritable = tmp_path / "file"
    unwritable.write_text("not a directory")
    monkeypatch.setenv(comp.CACHE_ENV, str(unwritable))
    monkeypatch.setattr(comp, "compiler", lambda: "gcc")
    assert comp.compiled(f) is f
