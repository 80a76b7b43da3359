"""Tables, CSV, JSON, PNG and the output folder, written all-or-nothing.

An output folder is replaced whole: the files are written to a staging folder beside it and
swapped in by renames, so a reused folder holds no stale files and an interrupted run leaves
the old folder as it was.  A folder that was not written by aclplan (no ``.aclplan-output``
marker) is never replaced.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import threading
from pathlib import Path

import numpy as np

from anatomy import AclplanError

MARKER = ".aclplan-output"
#: set by the command line's SIGINT handler: a Ctrl-C that a solver swallowed still stops the run
INTERRUPTED = threading.Event()


class OutputError(AclplanError):
    """An output folder that cannot be written."""


def format_table(header: list[str], rows: list[list], widths=None) -> str:
    cells = [[str(h) for h in header]] + [[c if isinstance(c, str) else f"{c:.2f}" for c in r] for r in rows]
    widths = widths or [max(len(row[i]) for row in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def csv_text(header: list[str], rows: list[list]) -> str:
    out = [",".join(header)]
    for r in rows:
        out.append(",".join(c if isinstance(c, str) else repr(float(c)) for c in r))
    return "\n".join(out) + "\n"


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def json_text(doc: dict) -> str:
    """JSON with NaN/inf refused: every number written is a real number."""
    return json.dumps(doc, indent=2, allow_nan=False, default=_json_default) + "\n"


def pyplot():
    """matplotlib.pyplot on the non-interactive backend (imported only when a figure is drawn)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    pyplot().close(fig)
    return buf.getvalue()


def check_out_dir(out_dir, option: str = "--out") -> Path:
    """Fail early, before any work, when the output folder cannot be made, written or replaced."""
    if out_dir is None or str(out_dir).strip() == "":
        raise OutputError(f"{option}: empty folder name")
    out_dir = Path(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise OutputError(f"{option} {out_dir}: exists and is not a folder")
        if any(out_dir.iterdir()) and not (out_dir / MARKER).exists():
            raise OutputError(f"{option} {out_dir}: folder is not empty and was not written by aclplan "
                              "(choose a new or empty folder)")
    parent = out_dir.absolute().parent
    ancestor = parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{option} {out_dir}: {ancestor} is not a folder")
    try:  # the only sure test of writability: make (and remove) a folder there
        probe = tempfile.mkdtemp(prefix=".aclplan-probe-", dir=ancestor)
        os.rmdir(probe)
    except OSError as exc:
        raise OutputError(f"{option} {out_dir}: cannot write in {ancestor} ({exc.strerror or exc})") from None
    return out_dir


def check_out_file(path, option: str = "--out") -> Path:
    """An output file (e.g. a knee/1 file): its folder must exist and take a new file -- tested by making
    (and removing) one there, before any work."""
    if path is None or not str(path).strip():
        raise OutputError(f"{option}: give the file to write (e.g. {option} knee.toml)")
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{option} {p}: is a folder; give a file name")
    parent = p.absolute().parent
    if not parent.is_dir():
        raise OutputError(f"{option} {p}: the folder {parent} does not exist")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{option} {p}: cannot write in {parent} ({exc.strerror or exc})") from None
    return p


def write_file(path, text: str, option: str = "--out") -> None:
    """Write one file atomically (a temporary file beside it, then a rename); a failure is an OutputError."""
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.absolute().parent)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def write_outputs(out_dir, files: dict[str, bytes | str], option: str = "--out") -> list[Path]:
    """Write every file or none, replacing the folder whole (see the module docstring)."""
    out_dir = check_out_dir(out_dir, option)
    parent = out_dir.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.aclplan-", dir=parent))
    except OSError as exc:
        raise OutputError(f"{option} {out_dir}: cannot create the folder ({exc.strerror or exc})") from None
    backup = parent / (stage.name + "-old")
    try:
        if INTERRUPTED.is_set():
            raise KeyboardInterrupt
        for name, content in files.items():
            (stage / name).write_bytes(content.encode() if isinstance(content, str) else content)
        (stage / MARKER).write_text("written by aclplan; the whole folder is replaced on the next run\n")
        if out_dir.exists():
            os.rename(out_dir, backup)
        os.rename(stage, out_dir)
    except OSError as exc:
        raise OutputError(f"{option} {out_dir}: cannot write ({exc.strerror or exc})") from None
    finally:
        if backup.exists() and not out_dir.exists():
            os.rename(backup, out_dir)  # interrupted between the renames: put the old folder back
        shutil.rmtree(stage, ignore_errors=True)
        shutil.rmtree(backup, ignore_errors=True)
    return [out_dir / name for name in files]


def announce(written) -> None:
    """Tell on stderr which files were written (nothing when none)."""
    if written:
        import sys

        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
