"""CasADi functions of numbers compiled to C loops over rows, vectorised across the rows.

CasADi's ``Function.map`` evaluates one expression at many rows, but its numbers pass through CasADi's own matrices
(about 0.7 us per row here for three 3-vectors in, more than the expression itself) and its C code is scalar.  For
the hot expressions of the element model (the paths over ellipsoids) :func:`row_kernel` takes the C CasADi generates
for one row (straight-line code in local variables), wraps it in a loop over rows that reads and writes numpy arrays
column by column, and lets the compiler vectorise the loop (``-O3 -march=native``; the sines, cosines and inverse
functions from glibc's vector maths library where it has them, within 4 ulp).  The flags keep IEEE arithmetic (no
reassociation, no fast-math, NaN and infinities as they are) but for one: ``-freciprocal-math``, a division x / y may
be a product x (1 / y), 1 / y shared by the divisions by y (automatic derivatives divide by the same few numbers
hundreds of times: the carried ellipsoid kernel's 442 divisions; ~10 % of its time, its numbers within ~1e-15
relative).  Where the vector build fails (another C library, another architecture) the same loop
is built scalar; where nothing builds, no compiler is found or ``ACLPLAN_NO_COMPILE=1``, :func:`row_kernel` gives None
and the caller keeps its numpy path.  The shared objects are cached as :mod:`planner.model.compiled`'s are, keyed by
the source, the compiler, its flags and the processor's feature flags (``-march=native`` code runs where it was
built)."""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import platform
import re
import subprocess
import threading
from pathlib import Path

import numpy as np

from . import compiled as comp

VECTOR_FLAGS = ("-O3", "-fno-math-errno", "-fno-trapping-math", "-freciprocal-math", "-march=native", "-fopenmp-simd",
                "-fno-builtin-sin", "-fno-builtin-cos", "-fPIC", "-shared")
VECTOR_LIBS = ("-lmvec", "-lm")
SCALAR_FLAGS = ("-O2", "-fPIC", "-shared")
SCALAR_LIBS = ("-lm",)
#: glibc's vector maths library has these (x86-64, glibc >= 2.35); declared ``simd`` so that the loop calls them
VECTOR_MATHS = ("sin", "cos", "acos", "atan2", "exp", "log")
HELPERS = {
    "casadi_sq": "static inline double casadi_sq(double x) { return x * x; }",
    "casadi_fmax": "static inline double casadi_fmax(double x, double y) { return x > y ? x : y; }",
    "casadi_fmin": "static inline double casadi_fmin(double x, double y) { return x < y ? x : y; }",
    "casadi_fabs": "static inline double casadi_fabs(double x) { return x > 0 ? x : -x; }",
    "casadi_sign": "static inline double casadi_sign(double x) { return x < 0 ? -1 : x > 0 ? 1 : x; }",
}
#: rows are shared among up to THREADS threads (``$ACLPLAN_THREADS``, default the processor count, at most 4) in
#: chunks of at least ROWS_PER_THREAD
THREADS = int(os.environ.get("ACLPLAN_THREADS") or min(os.cpu_count() or 1, 4))
ROWS_PER_THREAD = 10000
_BODY = re.compile(r"static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                   r"casadi_real\* w, int mem\) \{\n(.*?)  return 0;\n\}", re.S)
_ARG = re.compile(r"arg\[(\d+)\]\s*\?\s*arg\[\1\]\[(\d+)\]\s*:\s*0")
_RES = re.compile(r"if\s*\(res\[(\d+)\]\s*!=\s*0\)\s*res\[\1\]\[(\d+)\]\s*=")


def loop_source(f, name: str, vector: bool, per_row: int | None = None, summed: tuple = (),
                cells: tuple | None = None) -> str | None:
    """C for ``void name(long nw, long n, long stride, const double* in0, ..., double* out0, ...)``: f on a grid of
    nw groups x n rows.  The first ``per_row`` inputs (default all) vary by row (entry k of row r at ``[k * n + r]``),
    the others by group (entry k of group w at ``[k * nw + w]``, the strands' constants); entry k of output j at row
    r of group w is at ``[k * stride + w * n + r]``, or, for the outputs ``summed``, the sum over the groups is added
    to entry ``[k * n + r]`` (the groups in order; the caller zeroes it).  With ``cells`` (the inputs that vary by
    row): ``void name(long nw, long n, const long* bounds, ...)``, each group w its own rows bounds[w] <= r <
    bounds[w + 1] (a cell: a strand and a state), the other inputs by group, output entry k of row r at
    ``[k * n + r]``: the strands' constants read in place, not gathered.  None where f's generated code is not
    straight-line code in local variables with only the helpers known here."""
    body = _BODY.search(comp.source(f))
    if body is None:
        return None
    per_row = f.n_in() if per_row is None else per_row

    def arg(m):
        i, k = int(m.group(1)), m.group(2)
        return f"in{i}[{k} * n + r]" if (i in cells if cells is not None else i < per_row) else f"in{i}[{k} * nw + w]"

    def res(m):
        j, k = int(m.group(1)), m.group(2)
        if cells is not None:
            return f"out{j}[{k} * n + r] ="
        return f"out{j}[{k} * n + r] +=" if j in summed else f"out{j}[{k} * stride + w * n + r] ="

    body = _RES.sub(res, _ARG.sub(arg, body.group(1)))
    if re.search(r"\b(arg|res|iw|w)\[", body) or re.search(r"casadi_f\d", body):
        return None
    used = set(re.findall(r"\bcasadi_[a-z0-9_]+(?=\()", body))
    if not used <= HELPERS.keys():
        return None
    decl = ""
    if vector:
        attr = '__attribute__((__simd__("notinbranch"), const, nothrow))'
        decl = "".join(f"{attr} double {fn}(double{', double' if fn == 'atan2' else ''});\n" for fn in VECTOR_MATHS)
    params = ", ".join([f"const double* restrict in{i}" for i in range(f.n_in())]
                       + [f"double* restrict out{j}" for j in range(f.n_out())])
    pragma = "#pragma omp simd\n" if vector else ""
    head, rows = ("long stride", "0; r < n") if cells is None else ("const long* restrict bounds", "bounds[w]; r < bounds[w + 1]")
    return ("#include <math.h>\ntypedef double casadi_real;\n#define casadi_inf INFINITY\n" + decl
            + "\n".join(HELPERS[h] for h in sorted(used))
            + f"\nvoid {name}(long nw, long n, {head}, {params}) {{\n  for (long w = 0; w < nw; w++) {{\n"
            f"{pragma}  for (long r = {rows}; r++) {{\n{body}  }}\n  }}\n}}\n")


_POOL = None
_CHUNK_POOL = None
_SERIAL = threading.local()


@contextlib.contextmanager
def serial():
    """Within it, this thread's kernel calls run in this thread (a caller that shares its own work among threads)."""
    before = getattr(_SERIAL, "on", False)
    _SERIAL.on = True
    try:
        yield
    finally:
        _SERIAL.on = before


def chunk_pool():
    """The threads callers share their chunks of work among (made once; not the kernels' own, which those chunks'
    kernel calls do not use: :func:`serial`)."""
    global _CHUNK_POOL
    if _CHUNK_POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _CHUNK_POOL = ThreadPoolExecutor(max(THREADS, 1), thread_name_prefix="aclplan-chunk")
    return _CHUNK_POOL


def _pool():
    """The threads the kernels share rows among (made once)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = ThreadPoolExecutor(max(THREADS, 1), thread_name_prefix="aclplan-kernel")
    return _POOL


def entries(mats) -> np.ndarray:
    """(n, 3, 3) matrices as (n, 9) rows of CasADi's dense entries (column by column), a kernel's matrix inputs."""
    return np.swapaxes(np.asarray(mats, float), 1, 2).reshape(len(mats), 9)


def address(x: np.ndarray) -> int:
    """The address of a C-contiguous array's first entry: by a ctypes view of its buffer (~0.5 us; ``x.ctypes.data``
    makes an object, ~2.5 us, which a batch's thousands of kernel calls with a dozen arrays each feel), or
    ``x.ctypes.data`` where the buffer is read-only."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(x))
    except (TypeError, ValueError, BufferError):
        return x.ctypes.data


def _cpu_flags() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    found = re.search(r"^(flags|Features)\s*:(.*)$", text, re.M)
    return found.group(2).strip() if found else platform.processor()


class Constants:
    """A kernel's per-group inputs made once for its many calls (a batch's strands' constants): column-major
    contiguous (k, nw) arrays from (nw, nnz) ones, as :meth:`RowKernel.grid` takes its groups, and their addresses
    (no reshaping, copying or address lookup a call)."""

    def __init__(self, groups):
        self.nw = len(groups[0])
        arrays = [np.asarray(g, float) for g in groups]
        self.arrays = [np.ascontiguousarray(a.reshape(self.nw, int(np.prod(a.shape[1:]))).T) for a in arrays]
        self.addresses = [address(a) for a in self.arrays]


class RowKernel:
    """f at many rows: ``kernel(x0, x1, ...)`` with x_i of shape (n, nnz_i) gives f's outputs as (n, nnz_j) arrays.
    With ``per_row`` inputs, :meth:`grid` evaluates f at every (group, row) pair instead."""

    def __init__(self, f, lib, name: str, vector: bool, per_row: int, summed: tuple = (), cells: tuple | None = None):
        self.n_in, self.n_out, self.per_row, self.summed = f.n_in(), f.n_out(), per_row, tuple(summed)
        self.cells = None if cells is None else tuple(cells)  # a cells kernel (:meth:`at_cells`) where given
        self.sizes_in = [f.nnz_in(i) for i in range(self.n_in)]
        self.sizes_out = [f.nnz_out(j) for j in range(self.n_out)]
        self.vector = vector
        self.rows_per_thread = ROWS_PER_THREAD  # a costly kernel shares fewer rows already
        self._fn = getattr(lib, name)
        self._fn.restype = None
        self._fn.argtypes = [ctypes.c_long] * (3 if cells is None else 2) + [ctypes.c_void_p] * (
            self.n_in + self.n_out + (cells is not None))
        self._lib = lib  # kept alive with the function

    def __call__(self, *inputs):
        n = len(inputs[0])
        cols = [np.asarray(x, float).reshape(n, k).T for x, k in zip(inputs, self.sizes_in)]
        if self.cells is not None:  # every row its own group
            by_cell = [c for i, c in enumerate(cols) if i in self.cells]
            own = Constants([x for i, x in enumerate(inputs) if i not in self.cells])
            return tuple(o[:, 0].T for o in self.at_cells(by_cell, own, np.arange(n + 1)))
        return tuple(o[:, 0].T for o in self.columns(cols))

    def at_cells(self, by_cell, constants, bounds):
        """Outputs (k_j, 1, n) of a cells kernel at n cells grouped by strand: ``by_cell`` the inputs that vary by cell
        ((k, n) each, column-major, in f's order), ``constants`` the others (the strands': a :class:`Constants`);
        ``bounds`` (nw + 1,) the first cell of each strand and the end (every cell of strand w in
        bounds[w]:bounds[w + 1]).  The strands are shared among threads in runs of about equal cells."""
        if self.cells is None:
            raise TypeError("a grid kernel is called on a grid (RowKernel.grid, RowKernel.columns), not at cells")
        bounds = np.ascontiguousarray(bounds, dtype=np.int64)
        n, nw = int(bounds[-1]), len(bounds) - 1
        by_cell = [np.ascontiguousarray(x, dtype=float) for x in by_cell]
        arrays = constants.arrays
        if (bounds[0] != 0 or np.any(bounds[1:] < bounds[:-1]) or any(x.shape != (k, n) for x, k in zip(
                by_cell, [self.sizes_in[i] for i in self.cells])) or any(x.shape[1] != nw for x in arrays)):
            raise ValueError("at_cells: the cells' bounds do not match their inputs or their strands' constants")
        outs = [np.empty((k, 1, n)) for k in self.sizes_out]
        if n == 0:
            return outs
        chunks = 1 if getattr(_SERIAL, "on", False) else max(1, min(THREADS, n // self.rows_per_thread, nw))

        def call(lo, hi, fixed):  # strands lo..hi - 1 (their constants' addresses ``fixed``), their cells' rows in place
            cell, const = iter(map(address, by_cell)), iter(fixed)
            self._fn(hi - lo, n, address(bounds) + 8 * lo, *[next(cell) if i in self.cells else next(const)
                                                             for i in range(self.n_in)], *map(address, outs))
        if chunks == 1:
            call(0, nw, constants.addresses)
            return outs
        cuts = np.unique(np.searchsorted(bounds, np.arange(chunks + 1) * n // chunks))  # strands at about equal cells
        cuts[-1] = nw

        def run(lo, hi):  # their constants sliced
            lo, hi = int(lo), int(hi)
            own = [np.ascontiguousarray(x[:, lo:hi]) for x in arrays]
            call(lo, hi, [address(x) for x in own])
        list(_pool().map(run, cuts[:-1], cuts[1:]))
        return outs

    def grid(self, rows, groups):
        """Outputs (k_j, nw, n): f at every group (the inputs after the per-row ones, (nw, nnz) each, or a
        :class:`Constants` of them) and row (the per-row inputs, (n, nnz) each)."""
        n = len(rows[0])
        return self.columns([np.asarray(x, float).reshape(n, -1).T for x in rows],
                            groups if isinstance(groups, Constants) else Constants(groups))

    def columns(self, rows, groups=None):
        """Outputs (k_j, nw, n) ((k_j, 1, n) where summed) from column-major inputs: per-row (k, n) arrays and the
        groups' :class:`Constants` (None for a kernel whose inputs all vary by row).  The groups, or the rows where
        there is one group or the kernel sums over its groups, are shared among threads."""
        if self.cells is not None:  # (its C loop takes the cells' bounds, not a stride)
            raise TypeError("a cells kernel is called at its cells (RowKernel.at_cells), not on a grid")
        n = rows[0].shape[1]
        nw = groups.nw if groups is not None else 1
        outs = [np.zeros((k, 1, n)) if j in self.summed else np.empty((k, nw, n)) for j, k in enumerate(self.sizes_out)]
        if n == 0 or nw == 0:
            return outs
        rows = [np.ascontiguousarray(x) for x in rows]
        fixed, groups = (groups.addresses, groups.arrays) if groups is not None else ([], [])
        chunks = 1 if getattr(_SERIAL, "on", False) else max(1, min(THREADS, (n * nw) // self.rows_per_thread,
                                                                    nw if nw > 1 and not self.summed else n))
        if chunks == 1:  # one call into every output (the small calls' path: no slicing, no copies)
            self._fn(nw, n, nw * n, *map(address, rows), *fixed, *map(address, outs))
            return outs
        by_groups = nw > 1 and not self.summed  # threads summing into the same rows would race: rows then
        total = nw if by_groups else n
        cuts = [i * total // chunks for i in range(chunks + 1)]

        def run(i):
            lo, hi = int(cuts[i]), int(cuts[i + 1])
            if by_groups:  # a slice of the groups: their constants and their block of every output
                gs = [np.ascontiguousarray(g[:, lo:hi]) for g in groups]
                self._fn(hi - lo, n, nw * n, *map(address, rows), *map(address, gs),
                         *(address(o) + o.itemsize * lo * n for o in outs))
            else:  # a slice of the rows (every group)
                rs = [np.ascontiguousarray(x[:, lo:hi]) for x in rows]
                part = [np.zeros((k, 1, hi - lo)) if j in self.summed else np.empty((k, nw, hi - lo))
                        for j, k in enumerate(self.sizes_out)]
                self._fn(nw, hi - lo, nw * (hi - lo), *map(address, rs), *map(address, groups), *map(address, part))
                for o, q in zip(outs, part):
                    o[:, :, lo:hi] = q

        list(_pool().map(run, range(chunks)))  # ctypes lets go of the GIL during the call
        return outs


def shared_library(stem: str, code: str, cc: str, flags: tuple, libs: tuple, key_parts: list):
    """ctypes' handle of ``code`` compiled by ``cc`` with ``flags`` and ``libs``, cached in the kernels' directory as
    ``stem-KEY.so``, KEY a hash of the code, the compiler, the flags and ``key_parts`` (what else the object depends
    on); built on first need.  Raises OSError, RuntimeError or SubprocessError where it cannot be built or loaded."""
    key = hashlib.sha256("\n".join([code, cc, " ".join(flags + libs)] + list(key_parts)).encode()).hexdigest()[:20]
    target = comp.cache_dir() / f"{stem}-{key}.so"
    if not target.exists():
        comp.build(cc, code, target, flags, libs)
    return ctypes.CDLL(str(target))


def row_kernel(f, per_row: int | None = None, summed: tuple = (), cells: tuple | None = None) -> RowKernel | None:
    """f (a CasADi SX Function of dense inputs) compiled to a loop over rows (over groups and rows where only the
    first ``per_row`` inputs vary by row; the outputs ``summed`` summed over the groups, (k, 1, n); with ``cells``,
    the inputs that vary by row, over each group's own rows: :meth:`RowKernel.at_cells`), vectorised where the build
    allows; None where it cannot be compiled (the caller keeps its numpy path)."""
    import casadi as ca

    cc = comp.compiler()
    if os.environ.get(comp.NO_COMPILE_ENV) or cc is None:
        return None
    name = re.sub(r"\W", "_", f.name()) + "_rows"
    for vector, flags, libs in ((True, VECTOR_FLAGS, VECTOR_LIBS), (False, SCALAR_FLAGS, SCALAR_LIBS)):
        code = loop_source(f, name, vector, per_row, summed, cells)
        if code is None:
            return None
        try:
            lib = shared_library(name, code, cc, flags, libs, [ca.__version__, platform.machine(), platform.system(),
                                                               _cpu_flags()])
            return RowKernel(f, lib, name, vector, f.n_in() if per_row is None else per_row, summed, cells)
        except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
            continue
    return None
