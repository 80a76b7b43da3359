"""CasADi functions of numbers compiled to C by the system's compiler, the shared objects cached on disk.

CasADi's SX virtual machine evaluates a large expression (the derivatives of a path over an ellipsoid) about ten
times slower than the same expression compiled; gcc compiles one in about two seconds, once: the shared object is
kept in the cache directory (``$ACLPLAN_CACHE``, default ``~/.cache/aclplan``), named by a hash of the generated
source, the compiler, its flags, CasADi's version and the machine's architecture, so a changed expression never meets
a stale object.  Where no compiler is
found, the directory cannot be written or the compiler fails, the function stays on the virtual machine (the same
numbers, slower); ``ACLPLAN_NO_COMPILE=1`` asks for that explicitly.  Only numeric calls use the compiled object."""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CACHE_ENV = "ACLPLAN_CACHE"
NO_COMPILE_ENV = "ACLPLAN_NO_COMPILE"
FLAGS = ("-O2", "-fPIC", "-shared")
COMPILE_TIMEOUT_S = 60  # about 2 s here; a compiler that takes far longer is not worth waiting for


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "aclplan")


def compiler() -> str | None:
    """The C compiler on the path (``$CC``, else gcc, else cc), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def source(f) -> str:
    """The C source CasADi generates for f (no header, no main)."""
    import casadi as ca

    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    return cg.dump()


def compiled(f):
    """f itself compiled (a CasADi external function of the same name and signature), or f where it cannot be."""
    import casadi as ca

    cc = compiler()
    if os.environ.get(NO_COMPILE_ENV) or cc is None:
        return f
    code = source(f)
    key = hashlib.sha256("\n".join([code, cc, " ".join(FLAGS), ca.__version__, platform.machine(), platform.system()])
                         .encode()).hexdigest()[:20]
    try:
        target = cache_dir() / f"{f.name()}-{key}.so"  # Path.home() raises RuntimeError without a home
        if not target.exists():
            build(cc, code, target)
        return ca.external(f.name(), str(target))
    except (OSError, RuntimeError, subprocess.SubprocessError):
        return f


_NOTED = []


def note_first_build(where: Path, stream=None) -> bool:
    """Say once per process, on a terminal, that the kernels are being compiled (the first plan on a new installation
    waits ~30 s for them; nothing on a pipe or a file, where the output is a tool's)."""
    stream = sys.stderr if stream is None else stream
    if _NOTED or not getattr(stream, "isatty", lambda: False)():
        return False
    print(f"aclplan: compiling the model's C kernels on first use (once, ~30 s; cached in {where})", file=stream, flush=True)
    _NOTED.append(True)
    return True


def build(cc: str, code: str, target: Path, flags=FLAGS, libs=("-lm",)) -> None:
    """Compile code into target atomically (a temporary object renamed into place: concurrent processes may race)."""
    note_first_build(target.parent)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        c_file, so_file = Path(tmp) / "f.c", Path(tmp) / "f.so"
        c_file.write_text(code)
        subprocess.run([cc, *flags, str(c_file), "-o", str(so_file), *libs], check=True, capture_output=True,
                       timeout=COMPILE_TIMEOUT_S)
        os.replace(so_file, target)
