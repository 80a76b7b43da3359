"""Small compiled helpers of the batch's numpy glue, where per-call costs of numpy (fancy indexing, reductions by
segments, LAPACK called matrix by matrix) outweigh the work: sums of the crossing cells' terms into their states,
the Newton's small dense systems, the carried planes' starts and leavings.  Each is a few lines of C built and cached
as :mod:`planner.model.row_kernels` builds its kernels (scalar flags); where nothing compiles, numpy does the same."""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import subprocess

import numpy as np

from . import compiled as comp
from .row_kernels import SCALAR_FLAGS, SCALAR_LIBS, address, shared_library


_SCATTER = """void scatter_add(long k, long n, long ns, const long* restrict idx, const double* restrict src,
                 double* restrict dst) {
  for (long i = 0; i < k; i++) {
    const double* s = src + i * n;
    double* d = dst + i * ns;
    for (long r = 0; r < n; r++) d[idx[r]] += s[r];
  }
}
"""
#: m small dense systems A x = b at once (n <= 16): Gaussian elimination with partial pivoting (the row of the
#: largest |entry| in the column, as LAPACK's getrf), each system's x NaN where a pivot is zero or not finite
_SOLVE = """#include <math.h>
void solve_small(long m, long n, const double* restrict a_all, const double* restrict b_all, double* restrict x_all) {
  for (long s = 0; s < m; s++) {
    double a[256], b[16];
    double* x = x_all + s * n;
    for (long i = 0; i < n * n; i++) a[i] = a_all[s * n * n + i];
    for (long i = 0; i < n; i++) b[i] = b_all[s * n + i];
    long c = 0;
    for (; c < n; c++) {
      long p = c;
      for (long i = c + 1; i < n; i++) if (fabs(a[i * n + c]) > fabs(a[p * n + c])) p = i;
      double piv = a[p * n + c];
      if (piv == 0.0 || !isfinite(piv)) break;
      if (p != c) {
        for (long j = 0; j < n; j++) { double t = a[c * n + j]; a[c * n + j] = a[p * n + j]; a[p * n + j] = t; }
        double t = b[c]; b[c] = b[p]; b[p] = t;
      }
      for (long i = c + 1; i < n; i++) {
        double f = a[i * n + c] / piv;
        for (long j = c + 1; j < n; j++) a[i * n + j] -= f * a[c * n + j];
        b[i] -= f * b[c];
      }
    }
    if (c < n) {  /* a zero or non-finite pivot: singular */
      for (long i = 0; i < n; i++) x[i] = NAN;
      continue;
    }
    for (long i = n - 1; i >= 0; i--) {
      double v = b[i];
      for (long j = i + 1; j < n; j++) v -= a[i * n + j] * x[j];
      x[i] = v / a[i * n + i];
    }
  }
}
"""


#: the carried planes (planner.model.planes): each crossing cell's start plane, psi + dpsi/ds . (s - s_then), from
#: its state's row (rows[sidx[r]]) of the memo; and what an evaluation leaves there (psi, dpsi/ds given (6, n))
_PLANES = """void plane_starts(long n, long nw, const long* restrict sidx, const long* restrict w, const long* restrict rows,
                  const double* restrict s, const double* restrict s_then, const double* restrict psi,
                  const double* restrict moves, double* restrict out) {
  for (long r = 0; r < n; r++) {
    long i = sidx[r], row = rows[i], cell = row * nw + w[r];
    double v = psi[cell];
    for (long k = 0; k < 6; k++) v += moves[cell * 6 + k] * (s[i * 6 + k] - s_then[row * 6 + k]);
    out[r] = v;
  }
}
void plane_leave(long n, long nw, const long* restrict sidx, const long* restrict w, const long* restrict rows,
                 const double* restrict psi_new, const double* restrict moves_new, double* restrict psi,
                 double* restrict moves) {
  for (long r = 0; r < n; r++) {
    long cell = rows[sidx[r]] * nw + w[r];
    psi[cell] = psi_new[r];
    for (long k = 0; k < 6; k++) moves[cell * 6 + k] = moves_new[k * n + r];
  }
}
"""
#: the smallest eigenvalue of the Lagrangian's Hessian on the contacts' tangent space, state by state: h (5, 5) and
#: g (nc, 5) scaled by sc, Z the last 5 - nc columns of Q from Householder reflections of (g sc)' (an orthonormal
#: basis of its null space, as numpy's complete QR gives one), the eigenvalues of Z' h Z by cyclic Jacobi rotations
#: (until the off-diagonal part is 1e-15 of the whole in norm, which bounds the eigenvalues' error: Weyl)
_EIG = """#include <math.h>
void reduced_min_eig(long m, long nc, const double* restrict h_all, const double* restrict g_all,
                     const double* restrict sc, double* restrict out) {
  for (long t = 0; t < m; t++) {
    double q[5][5], a[5][3], hs[5][5], r[5][5], z[5][5];
    const double* h = h_all + t * 25;
    const double* g = g_all + t * nc * 5;
    for (int i = 0; i < 5; i++) {
      for (int j = 0; j < 5; j++) { q[i][j] = i == j; hs[i][j] = sc[i] * h[i * 5 + j] * sc[j]; }
      for (int j = 0; j < nc; j++) a[i][j] = g[j * 5 + i] * sc[i];
    }
    for (int j = 0; j < nc; j++) {  /* Householder: v = x - alpha e_j on rows j.., Q <- Q (I - 2 v v' / v'v) */
      double nx = 0.0, v[5] = {0, 0, 0, 0, 0}, vv = 0.0;
      for (int i = j; i < 5; i++) nx += a[i][j] * a[i][j];
      nx = sqrt(nx);
      if (nx == 0.0) continue;
      double alpha = a[j][j] > 0 ? -nx : nx;
      for (int i = j; i < 5; i++) v[i] = a[i][j];
      v[j] -= alpha;
      for (int i = j; i < 5; i++) vv += v[i] * v[i];
      if (vv == 0.0) continue;
      for (int c = j; c < nc; c++) {
        double d = 0.0;
        for (int i = j; i < 5; i++) d += v[i] * a[i][c];
        for (int i = j; i < 5; i++) a[i][c] -= 2.0 * d / vv * v[i];
      }
      for (int i = 0; i < 5; i++) {
        double d = 0.0;
        for (int k = j; k < 5; k++) d += q[i][k] * v[k];
        for (int k = j; k < 5; k++) q[i][k] -= 2.0 * d / vv * v[k];
      }
    }
    int n = 5 - (int)nc;
    for (int i = 0; i < 5; i++) for (int j = 0; j < n; j++) {  /* z = hs Q[:, nc:] */
      double d = 0.0;
      for (int k = 0; k < 5; k++) d += hs[i][k] * q[k][nc + j];
      z[i][j] = d;
    }
    double fro = 0.0;
    for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {  /* r = Q[:, nc:]' z, symmetric */
      double d = 0.0;
      for (int k = 0; k < 5; k++) d += q[k][nc + i] * z[k][j];
      r[i][j] = d;
      fro += d * d;
    }
    for (int i = 0; i < n; i++) for (int j = 0; j < i; j++) r[i][j] = r[j][i] = 0.5 * (r[i][j] + r[j][i]);
    for (int sweep = 0; sweep < 30; sweep++) {
      double off = 0.0;
      for (int i = 0; i < n; i++) for (int j = i + 1; j < n; j++) off += r[i][j] * r[i][j];
      if (!(off > 1e-30 * fro)) break;  /* off-diagonal norm at most 1e-15 of the whole: the eigenvalues to that */
      for (int p = 0; p < n; p++) for (int qq = p + 1; qq < n; qq++) {
        if (r[p][qq] == 0.0) continue;
        double th = (r[qq][qq] - r[p][p]) / (2.0 * r[p][qq]);
        double tt = (th >= 0 ? 1.0 : -1.0) / (fabs(th) + sqrt(th * th + 1.0));
        double c = 1.0 / sqrt(tt * tt + 1.0), s = tt * c;
        for (int k = 0; k < n; k++) {  /* columns p, q */
          double kp = r[k][p], kq = r[k][qq];
          r[k][p] = c * kp - s * kq;
          r[k][qq] = s * kp + c * kq;
        }
        for (int k = 0; k < n; k++) {  /* rows p, q */
          double pk = r[p][k], qk = r[qq][k];
          r[p][k] = c * pk - s * qk;
          r[qq][k] = s * pk + c * qk;
        }
      }
    }
    double lo = INFINITY;
    for (int i = 0; i < n; i++) lo = r[i][i] < lo ? r[i][i] : lo;
    out[t] = n > 0 ? lo : NAN;
  }
}
"""
_SIGNATURES = {"scatter_add": (_SCATTER, [ctypes.c_long] * 3 + [ctypes.c_void_p] * 3),
               "solve_small": (_SOLVE, [ctypes.c_long] * 2 + [ctypes.c_void_p] * 3),
               "plane_starts": (_PLANES, [ctypes.c_long] * 2 + [ctypes.c_void_p] * 8),
               "plane_leave": (_PLANES, [ctypes.c_long] * 2 + [ctypes.c_void_p] * 7),
               "reduced_min_eig": (_EIG, [ctypes.c_long] * 2 + [ctypes.c_void_p] * 4)}


@functools.lru_cache(maxsize=None)
def _helper(name: str):
    """The compiled helper ``name`` (of :data:`_SIGNATURES`), or None where nothing compiles."""
    code, argtypes = _SIGNATURES[name]
    cc = comp.compiler()
    if os.environ.get(comp.NO_COMPILE_ENV) or cc is None:
        return None
    try:
        fn = getattr(shared_library(f"helper_{name}", code, cc, SCALAR_FLAGS, SCALAR_LIBS,
                                    [platform.machine(), platform.system()]), name)
    except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
        return None
    fn.restype, fn.argtypes = None, argtypes
    return fn


def scatter_add(dst: np.ndarray, idx: np.ndarray, src: np.ndarray) -> None:
    """dst[:, idx[r]] += src[:, r] for every r in order (dst (k, ns), src (k, n), C-contiguous; an index may repeat):
    the crossing cells' terms summed into their states' in one compiled pass (numpy's reduceat over the cells and a
    fancy addition cost ~20x as much at a batch's thousands of cells); numpy's np.add.at where nothing compiles."""
    fn = _helper("scatter_add")
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    if src.shape != (len(dst), len(idx)):
        raise ValueError(f"scatter_add: src {src.shape} does not match dst's {len(dst)} rows and {len(idx)} indices")
    if fn is None or not (dst.flags.c_contiguous and dst.dtype == np.float64):
        np.add.at(dst, (slice(None), idx), src)
        return
    src = np.ascontiguousarray(src, dtype=np.float64)
    if len(idx) and (idx.min() < 0 or idx.max() >= dst.shape[1]):
        raise IndexError("scatter_add: an index outside dst's columns")
    fn(len(dst), len(idx), dst.shape[1], address(idx), address(src), address(dst))


def solve_small(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """x (m, n) of the m systems a (m, n, n) x = b (m, n), n <= 16, compiled (Gaussian elimination with partial pivoting,
    NaN rows where singular: LAPACK's per-matrix calls through numpy cost ~1.2 us a 7 x 7 system, this ~0.3); None
    where nothing compiles (the caller keeps numpy's)."""
    fn = _helper("solve_small")
    m, n = b.shape
    if fn is None or n > 16 or a.shape != (m, n, n):
        return None
    a, b = np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)
    x = np.empty((m, n))
    if m:
        fn(m, n, address(a), address(b), address(x))
    return x


def _ints(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.int64)


def _cells(s_idx, w, rows, nw, mm, m):
    """The cells' indices as the C helpers read them, checked to lie in their arrays (a wrong index is an IndexError
    here, as numpy's would be, not a read or write outside them)."""
    s_idx, w, rows = _ints(s_idx), _ints(w), _ints(rows)
    if len(s_idx) != len(w) or (len(s_idx) and (s_idx.min() < 0 or s_idx.max() >= min(len(rows), m) or w.min() < 0
                                                 or w.max() >= nw)) or (len(rows) and (rows.min() < 0 or rows.max() >= mm)):
        raise IndexError("a carried plane's cell outside its memo")
    return s_idx, w, rows


def plane_starts(s_idx, w, rows, s, s_then, psi, moves) -> np.ndarray:
    """The crossing cells' start planes (n,): cell r of state ``s_idx[r]`` (memo row ``rows[s_idx[r]]``) and strand
    ``w[r]``: psi + moves . (s - s_then) from the memo's psi (mm, nw), moves (mm, nw, 6) and states s_then (mm, 6), the
    evaluation's states s (M, 6); NaN where the memo has no plane."""
    fn = _helper("plane_starts")
    nw = psi.shape[1]
    if fn is None or not all(a.flags.c_contiguous for a in (psi, moves, s_then)):
        cells = rows[s_idx] * nw + w
        moved = np.take(s - np.take(s_then, rows, axis=0), s_idx, axis=0)
        return np.take(psi.reshape(-1), cells) + np.einsum("ck,ck->c", np.take(moves.reshape(-1, 6), cells, axis=0), moved)
    s = np.ascontiguousarray(s, dtype=np.float64)
    s_idx, w, rows = _cells(s_idx, w, rows, nw, len(psi), len(s))
    if moves.shape != psi.shape + (6,) or s_then.shape != (len(psi), 6) or s.shape[1:] != (6,):
        raise ValueError("plane_starts: the memo's or the states' shapes do not match")
    out = np.empty(len(s_idx))
    if len(s_idx):
        fn(len(s_idx), nw, *map(address, (s_idx, w, rows, s, s_then, psi, moves, out)))
    return out


def plane_leave(s_idx, w, rows, psi_new, moves_new, psi, moves) -> None:
    """Write the crossing cells' planes psi_new (n,) and their derivatives moves_new (6, n) into the memo's psi
    (mm, nw) and moves (mm, nw, 6), cell r at memo row ``rows[s_idx[r]]``, strand ``w[r]``."""
    fn = _helper("plane_leave")
    nw = psi.shape[1]
    if fn is None or not (psi.flags.c_contiguous and moves.flags.c_contiguous):
        cells = rows[s_idx] * nw + w
        psi.reshape(-1)[cells] = psi_new
        moves.reshape(-1, 6)[cells] = np.asarray(moves_new).T
        return
    s_idx, w, rows = _cells(s_idx, w, rows, nw, len(psi), len(rows))
    psi_new, moves_new = np.ascontiguousarray(psi_new, dtype=np.float64), np.ascontiguousarray(moves_new, dtype=np.float64)
    if moves.shape != psi.shape + (6,) or psi_new.shape != (len(s_idx),) or moves_new.shape != (6, len(s_idx)):
        raise ValueError("plane_leave: the memo's or the planes' shapes do not match")
    if len(s_idx):
        fn(len(s_idx), nw, *map(address, (s_idx, w, rows, psi_new, moves_new, psi, moves)))


def reduced_min_eigenvalues(hessian, gap_jacobian, scale) -> np.ndarray | None:
    """The smallest eigenvalue (M,) of each scaled Hessian (M, 5, 5) on the null space of its scaled gap Jacobian
    (M, nc, 5), nc <= 3 (:func:`planner.model.batch_newton.reduced_min_eigenvalues`' numbers, ~1.0 against ~4.2 us a
    state through numpy's QR and eigvalsh matrix by matrix); None where nothing compiles or nc > 3."""
    fn = _helper("reduced_min_eig")
    m, nc = gap_jacobian.shape[:2]
    if fn is None or nc > 3 or hessian.shape != (m, 5, 5) or gap_jacobian.shape != (m, nc, 5):
        return None
    h, g = (np.ascontiguousarray(x, dtype=np.float64) for x in (hessian, gap_jacobian))
    sc, out = np.ascontiguousarray(scale, dtype=np.float64), np.empty(m)
    if m:
        fn(m, nc, address(h), address(g), address(sc), address(out))
    return out
