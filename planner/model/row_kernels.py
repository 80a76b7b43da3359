"""CasADi functions of numbers compiled to C loops over rows, vectorised across the rows.

CasADi's ``Function.map`` evaluates one expression at many rows, but its numbers pass through CasADi's own matrices
(about 0.7 us per row here for three 3-vectors in, more than the expression itself) and its C code is scalar.  For
the hot expressions of the element model (the paths over ellipsoids) :func:`row_kernel` takes the C CasADi generates
for one row (straight-line code in local variables), wraps it in a loop over rows that reads and writes numpy arrays
column by column, and lets the compiler vectorise the loop (``-O3 -march=native``; the sines, cosines and inverse
functions from glibc's vector maths library where it has them, within 4 ulp).  The flags keep IEEE arithmetic: no
reassociation, no fast-math.  Where the vector build fails (another C library, another architecture) the same loop
is built scalar; where nothing builds, no compiler is found or ``ACLPLAN_NO_COMPILE=1``, :func:`row_kernel` gives None
and the caller keeps its numpy path.  The shared objects are cached as :mod:`planner.model.compiled`'s are, keyed by
the source, the compiler, its flags and the processor's feature flags (``-march=native`` code runs where it was
built)."""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import re
import subprocess
from pathlib import Path

import numpy as np

from . import compiled as comp

VECTOR_FLAGS = ("-O3", "-fno-math-errno", "-fno-trapping-math", "-march=native", "-fopenmp-simd",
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


def loop_source(f, name: str, vector: bool) -> str | None:
    """C for ``void name(long n, const double* in0, ..., double* out0, ...)``: f at n rows, every input and output
    column-major (entry k of row r at ``[k * n + r]``); None where f's generated code is not straight-line code in
    local variables with only the helpers known here."""
    body = _BODY.search(comp.source(f))
    if body is None:
        return None
    body = _RES.sub(r"out\1[\2 * n + r] =", _ARG.sub(r"in\1[\2 * n + r]", body.group(1)))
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
    return ("#include <math.h>\ntypedef double casadi_real;\n" + decl + "\n".join(HELPERS[h] for h in sorted(used))
            + f"\nvoid {name}(long n, {params}) {{\n{pragma}  for (long r = 0; r < n; r++) {{\n{body}  }}\n}}\n")


def _cpu_flags() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    found = re.search(r"^(flags|Features)\s*:(.*)$", text, re.M)
    return found.group(2).strip() if found else platform.processor()


class RowKernel:
    """f at many rows: ``kernel(x0, x1, ...)`` with x_i of shape (n, nnz_i) gives f's outputs as (n, nnz_j) arrays."""

    def __init__(self, f, lib, name: str, vector: bool):
        self.n_in, self.n_out = f.n_in(), f.n_out()
        self.sizes_in = [f.nnz_in(i) for i in range(self.n_in)]
        self.sizes_out = [f.nnz_out(j) for j in range(self.n_out)]
        self.vector = vector
        self._fn = getattr(lib, name)
        self._fn.restype = None
        self._fn.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * (self.n_in + self.n_out)
        self._lib = lib  # kept alive with the function

    def __call__(self, *inputs):
        n = len(inputs[0])
        inputs = [np.asarray(x, float).reshape(n, k) for x, k in zip(inputs, self.sizes_in)]
        chunks = min(THREADS, n // ROWS_PER_THREAD) if THREADS > 1 else 1
        if chunks <= 1:
            return self._rows(inputs)
        from concurrent.futures import ThreadPoolExecutor

        cuts = np.linspace(0, n, chunks + 1).astype(int)
        with ThreadPoolExecutor(chunks) as pool:  # ctypes lets go of the GIL during the call
            parts = list(pool.map(lambda i: self._rows([x[cuts[i]:cuts[i + 1]] for x in inputs]), range(chunks)))
        return tuple(np.concatenate([p[j] for p in parts]) for j in range(self.n_out))

    def _rows(self, inputs):
        n = len(inputs[0])
        cols = [np.ascontiguousarray(x.T) for x in inputs]
        outs = [np.empty((k, n)) for k in self.sizes_out]
        if n:
            self._fn(n, *(c.ctypes.data for c in cols), *(o.ctypes.data for o in outs))
        return tuple(o.T for o in outs)


def row_kernel(f) -> RowKernel | None:
    """f (a CasADi SX Function of dense inputs) compiled to a loop over rows, vectorised where the build allows;
    None where it cannot be compiled (the caller keeps its numpy path)."""
    import casadi as ca

    cc = comp.compiler()
    if os.environ.get(comp.NO_COMPILE_ENV) or cc is None:
        return None
    name = re.sub(r"\W", "_", f.name()) + "_rows"
    for vector, flags, libs in ((True, VECTOR_FLAGS, VECTOR_LIBS), (False, SCALAR_FLAGS, SCALAR_LIBS)):
        code = loop_source(f, name, vector)
        if code is None:
            return None
        key = hashlib.sha256("\n".join([code, cc, " ".join(flags + libs), ca.__version__, platform.machine(),
                                        platform.system(), _cpu_flags()]).encode()).hexdigest()[:20]
        try:
            target = comp.cache_dir() / f"{name}-{key}.so"
            if not target.exists():
                comp.build(cc, code, target, flags, libs)
            return RowKernel(f, ctypes.CDLL(str(target)), name, vector)
        except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError):
            continue
    return None
