"""Tables, CSV, JSON and plots of results; output files are written all-or-nothing."""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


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


def figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def pyplot():
    """matplotlib.pyplot on the non-interactive backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def check_out_dir(out_dir: str | Path) -> Path:
    """Fail early, before any work, when the output folder cannot be made or written."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OSError(f"--out {out_dir}: exists and is not a folder")
    ancestor = out_dir
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OSError(f"--out {out_dir}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OSError(f"--out {out_dir}: {ancestor} is not writable")
    return out_dir


def write_outputs(out_dir: str | Path, files: dict[str, bytes | str]) -> list[Path]:
    """Write every file or none: stage in a temporary folder, then move into place."""
    out_dir = check_out_dir(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"--out {out_dir}: cannot create the folder ({exc.strerror})") from None
    stage = Path(tempfile.mkdtemp(prefix=".aclplan-", dir=out_dir))
    try:
        for name, content in files.items():
            data = content.encode() if isinstance(content, str) else content
            (stage / name).write_bytes(data)
        written = []
        for name in files:
            os.replace(stage / name, out_dir / name)
            written.append(out_dir / name)
        return written
    finally:
        shutil.rmtree(stage, ignore_errors=True)


# -- simulation ------------------------------------------------------------------------------

def simulation_rows(sim) -> tuple[list[str], list[list]]:
    header = ["flexion_deg"] + [f"{n}_N" for n in sim.element_names] + ["Mz_Nm"]
    rows = [[sim.flexion_deg[i], *sim.forces[i], sim.moment[i]] for i in range(len(sim.flexion))]
    return header, rows


def simulation_table(sim) -> str:
    header, rows = simulation_rows(sim)
    header = header + ["non-physical"]
    rows = [r + [", ".join(sim.nonphysical(i)) or "-"] for i, r in enumerate(rows)]
    d = sim.davies
    lines = [
        f"knee {sim.knee}: anterior drawer Fx = {sim.load.force:g} N, Mz locks flexion",
        f"reachable flexion {sim.reachable_text}",
        f"Davies: A_N {d['rows']}x{d['cols']}, rank {d['rank']}, primary {', '.join(d['primary'])}; "
        f"{d['bodies']} bodies, {d['couplings']} couplings",
        "forces signed: ligaments + in tension, contacts + in compression",
        "",
        format_table(header, rows),
        "",
        f"largest equilibrium residual on any body: {np.max(sim.equilibrium_residual):.2e}",
    ]
    n_flagged = sum(1 for f in sim.flags if f)
    if n_flagged:
        lines.append(f"{n_flagged} of {len(sim.flags)} poses put an element in a state the rigid model "
                     "cannot carry physically (listed under non-physical)")
    return "\n".join(lines)


def simulation_plot(sim) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, n in enumerate(sim.element_names):
        ax.plot(sim.flexion_deg, sim.forces[:, i], marker=".", label=n)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("flexion [deg]")
    ax.set_ylabel("force [N] (ligament + tension, contact + compression)")
    ax.set_title(f"{sim.knee}: anterior drawer {sim.load.force:g} N")
    ax.legend()
    ax.grid(alpha=0.3)
    return figure_png(fig)


def simulation_files(sim) -> dict[str, bytes | str]:
    header, rows = simulation_rows(sim)
    return {"simulation.csv": csv_text(header, rows), "simulation.json": json_text(sim.to_dict()),
            "forces.png": simulation_plot(sim)}
