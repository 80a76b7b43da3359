"""The compiled helpers of the batch's numpy glue (planner.model.helpers) against numpy and Python loops written here,
compiled and, where nothing compiles, numpy's own forms."""

import os

import numpy as np
import pytest

from planner.model import compiled as comp
from planner.model import helpers as hp

needs_compiler = pytest.mark.skipif(comp.compiler() is None or bool(os.environ.get(comp.NO_COMPILE_ENV)),
                                    reason="no C compiler on the path, or ACLPLAN_NO_COMPILE set")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(comp.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(comp.NO_COMPILE_ENV, raising=False)
    return tmp_path


@pytest.mark.parametrize("compiled", [True, False])
def test_scatter_add_sums_every_cell_into_its_state_in_order(cache, monkeypatch, compiled):
    """The crossing cells' terms summed into their states (helpers.scatter_add, compiled or numpy's np.add.at where
    nothing compiles) against a Python loop: repeated, unsorted and absent indices, into a (k, ns) view of a
    (k, 1, ns) array as the kernels' sums are; an index outside it, or a mismatched shape, an error."""
    if not compiled:
        monkeypatch.setattr(hp, "_helper", lambda name: None)
    elif comp.compiler() is None:
        pytest.skip("no C compiler on the path")
    rng = np.random.default_rng(4)
    ns, n = 9, 40
    idx = rng.integers(0, ns - 2, n)  # the last two states get nothing
    src = rng.normal(size=(25, n))
    dst = rng.normal(size=(25, 1, ns))
    want = dst[:, 0].copy()
    for r in range(n):  # in the cells' order, one at a time
        want[:, idx[r]] += src[:, r]
    hp.scatter_add(dst[:, 0], idx, src)
    np.testing.assert_allclose(dst[:, 0], want, rtol=1e-15, atol=1e-15)
    assert np.all(dst[:, 0, -2:] == want[:, -2:])
    if compiled:
        assert hp._helper("scatter_add") is not None
        with pytest.raises(IndexError, match="outside"):
            hp.scatter_add(dst[:, 0], np.array([ns]), src[:, :1])
    with pytest.raises(ValueError, match="does not match"):
        hp.scatter_add(dst[:, 0], idx, src[:5])


@needs_compiler
def test_solve_small_solves_kkt_systems_as_lapack_does(cache):
    """The batched Newton's steps (helpers.solve_small) against numpy's LAPACK on 500 random KKT systems
    [H -G'; G 0] (a zero diagonal block: pivoting needed) and on general ones of sizes 1 and 16: the same solutions
    to 1e-12 relative; a singular system (a zero row) is a NaN row and leaves the others alone; sizes over 16 are
    left to numpy (None)."""
    rng = np.random.default_rng(7)
    m = 500
    h = rng.normal(size=(m, 5, 5))
    h = h @ np.swapaxes(h, 1, 2) + 0.1 * np.eye(5)
    g = rng.normal(size=(m, 2, 5))
    a = np.zeros((m, 7, 7))
    a[:, :5, :5], a[:, :5, 5:], a[:, 5:, :5] = h, -np.swapaxes(g, 1, 2), g
    b = rng.normal(size=(m, 7))
    a[3, 6] = 0.0  # singular
    x = hp.solve_small(a, b)
    good = np.arange(m) != 3
    ref = np.linalg.solve(a[good], b[good][..., None])[..., 0]
    np.testing.assert_allclose(x[good], ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    assert np.all(np.isnan(x[3]))
    for n in (1, 16):
        a, b = rng.normal(size=(20, n, n)) + 3 * np.eye(n), rng.normal(size=(20, n))
        np.testing.assert_allclose(hp.solve_small(a, b), np.linalg.solve(a, b[..., None])[..., 0], rtol=1e-11, atol=1e-13)
    assert hp.solve_small(np.zeros((2, 17, 17)), np.zeros((2, 17))) is None
    assert hp.solve_small(np.zeros((0, 7, 7)), np.zeros((0, 7))).shape == (0, 7)


@pytest.mark.parametrize("compiled", [True, False])
def test_the_carried_planes_start_and_leave_cell_by_cell(cache, monkeypatch, compiled):
    """A memo of 6 states x 4 strands: every crossing cell's start plane psi + dpsi/ds . (s - s_then) against a Python
    loop (NaN where the memo has none), and what an evaluation leaves written to exactly its cells (the others kept),
    through the rows of the evaluation (an evaluation's state i is the memo's row rows[i])."""
    if not compiled:
        monkeypatch.setattr(hp, "_helper", lambda name: None)
    elif comp.compiler() is None:
        pytest.skip("no C compiler on the path")
    rng = np.random.default_rng(11)
    mm, nw, m = 6, 4, 3
    psi, moves, s_then = rng.normal(size=(mm, nw)), rng.normal(size=(mm, nw, 6)), rng.normal(size=(mm, 6))
    psi[2, 1] = np.nan
    rows = np.array([4, 2, 0])  # the evaluation's states are the memo's rows 4, 2, 0
    s = rng.normal(size=(m, 6))
    s_idx, w = np.array([0, 0, 1, 1, 2]), np.array([1, 3, 0, 1, 2])
    want = [psi[rows[i], j] + moves[rows[i], j] @ (s[i] - s_then[rows[i]]) for i, j in zip(s_idx, w)]
    got = hp.plane_starts(s_idx, w, rows, s, s_then, psi, moves)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    assert np.isnan(got[3]) and np.isnan(want[3])
    new_psi, new_moves = rng.normal(size=len(w)), rng.normal(size=(6, len(w)))
    before_psi, before_moves = psi.copy(), moves.copy()
    hp.plane_leave(s_idx, w, rows, new_psi, new_moves, psi, moves)
    for r, (i, j) in enumerate(zip(s_idx, w)):
        assert psi[rows[i], j] == new_psi[r] and np.array_equal(moves[rows[i], j], new_moves[:, r])
        before_psi[rows[i], j], before_moves[rows[i], j] = psi[rows[i], j], moves[rows[i], j]
    np.testing.assert_array_equal(psi, before_psi)  # every other cell as it was
    np.testing.assert_array_equal(moves, before_moves)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("nc", [0, 1, 2, 3])
def test_the_reduced_hessians_smallest_eigenvalue_is_that_on_the_contacts_null_space(cache, monkeypatch, compiled, nc):
    """batch_newton.reduced_min_eigenvalues (compiled: Householder + Jacobi; numpy: QR + eigvalsh) against scipy's
    null space and eigvalsh state by state, at 60 random indefinite Hessians, the coordinates scaled (translations by
    the compliant model's 50 mm): to 1e-13 of the Hessian's size; also a state whose Hessian is already diagonal on
    the null space (Jacobi's zero rotations)."""
    import scipy.linalg as sl

    from planner.model import batch_newton as bn
    from planner.model.compliant import LENGTH_SCALE

    if not compiled:
        monkeypatch.setattr(hp, "_helper", lambda name: None)
    elif comp.compiler() is None:
        pytest.skip("no C compiler on the path")
    rng = np.random.default_rng(20 + nc)
    m = 60
    h = rng.normal(size=(m, 5, 5)) * np.array([1, 1, 1e3, 1e3, 1e3])[None, :, None] * np.array([1, 1, 1e3, 1e3, 1e3])
    h = 0.5 * (h + np.swapaxes(h, 1, 2))
    g = rng.normal(size=(m, nc, 5))
    h[0], g[0] = np.diag([3.0, 1.0, 4e4, 2e4, 8e4]), np.eye(5)[:nc]  # null space: the last 5 - nc axes
    s = np.array([1.0, 1.0, LENGTH_SCALE, LENGTH_SCALE, LENGTH_SCALE])
    want = []
    for i in range(m):
        z = sl.null_space(g[i] * s) if nc else np.eye(5)
        want.append(np.linalg.eigvalsh(z.T @ (s[:, None] * h[i] * s[None, :]) @ z)[0])
    got = bn.reduced_min_eigenvalues(h, g)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
    assert got[0] == pytest.approx(min([3.0, 1.0, 4e4 * s[2] ** 2, 2e4 * s[3] ** 2, 8e4 * s[4] ** 2][nc:]), rel=1e-14)


def test_a_carried_planes_cell_outside_its_memo_is_an_error_not_a_stray_write(cache):
    if comp.compiler() is None:
        pytest.skip("no C compiler on the path")
    psi, moves, s_then, s = np.zeros((3, 2)), np.zeros((3, 2, 6)), np.zeros((3, 6)), np.zeros((2, 6))
    rows = np.array([0, 2])
    for s_idx, w, r in (([2], [0], rows), ([0], [2], rows), ([1], [0], np.array([0, 3]))):
        with pytest.raises(IndexError, match="outside its memo"):
            hp.plane_starts(np.array(s_idx), np.array(w), r, s, s_then, psi, moves)
        with pytest.raises(IndexError, match="outside its memo"):
            hp.plane_leave(np.array(s_idx), np.array(w), r, np.zeros(1), np.zeros((6, 1)), psi, moves)
    with pytest.raises(ValueError, match="shapes"):
        hp.plane_leave(np.array([0]), np.array([0]), rows, np.zeros(1), np.zeros((1, 6)), psi, moves)
    assert not psi.any() and not moves.any()
