"""Tables, CSV and plots of a compliant drawer simulation (rendered from the simulation data)."""

from __future__ import annotations

import numpy as np

from .report import csv_text, figure_png, format_table, json_text, pyplot


def _cell(v, ok, scale=1.0):
    return f"{v * scale:.2f}" if ok else "-"


def table(sim) -> str:
    """One row per flexion angle at the largest load; a load-ATT table when several loads were asked."""
    j = len(sim.loads) - 1
    ligs = list(sim.ligament_forces)
    header = ["flexion_deg", "ATT_mm", "rotation_deg", *[f"{l}_N" for l in ligs], *[f"{c}_N" for c in sim.contact_names],
              "Mz_Nm", "status"]
    rows = []
    for i, deg in enumerate(np.degrees(sim.flexion)):
        ok = bool(sim.ok[i, j])
        lift = [c for c, l in zip(sim.contact_names, sim.liftoff[i, j]) if l]
        status = sim.status[i][j] if not ok else ("lift-off: " + ", ".join(lift) if lift else "ok")
        rows.append([f"{deg:.2f}", _cell(sim.att[i, j], ok, 1e3), _cell(np.degrees(sim.rotation[i, j]) * (-1 if sim.mirrored else 1), ok),
                     *[_cell(sim.ligament_forces[l][i, j], ok) for l in ligs],
                     *[_cell(sim.contact_forces[i, j, k], ok) for k in range(len(sim.contact_names))], _cell(sim.mz[i, j], ok), status])
    lines = [f"knee {sim.knee}, compliant model: anterior drawer {sim.loads[j]:g} N along the tibia's anterior axis of "
             f"the unloaded pose, flexion held (Mz), joint compression {sim.compression:g} N"
             + (f"; removed: {', '.join(sim.removed)}" if sim.removed else ""),
             "ATT = load point displacement along the load; ligament force = resultant of its bundles; "
             "fibres >= 0 in tension, contacts >= 0 in compression", "", format_table(header, rows)]
    if len(sim.loads) > 1:
        lines += ["", "anterior tibial translation [mm] by load (a laxity test)",
                  format_table(["flexion_deg"] + [f"{f:g}N" for f in sim.loads],
                               [[f"{d:.2f}"] + [_cell(sim.att[i, k], sim.ok[i, k], 1e3) for k in range(len(sim.loads))]
                                for i, d in enumerate(np.degrees(sim.flexion))])]
    failed = int(np.sum(~sim.ok))
    if failed:
        lines.append(f"\n{failed} of {sim.ok.size} states failed (see status): no numbers are reported for them")
    return "\n".join(lines)


def plot(sim) -> bytes:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    degs = np.degrees(sim.flexion)
    for k, load in enumerate(sim.loads):
        axes[0].plot(degs, sim.att[:, k] * 1e3, "o-", ms=3, label=f"{load:g} N")
    axes[0].set_xlabel("flexion [deg]")
    axes[0].set_ylabel("anterior tibial translation [mm]")
    axes[0].legend(fontsize=8, title="drawer load", loc="best")
    for lig, f in sim.ligament_forces.items():
        axes[1].plot(degs, f[:, -1], ".-", label=lig)
    axes[1].set_xlabel("flexion [deg]")
    axes[1].set_ylabel(f"ligament force at {sim.loads[-1]:g} N [N] (tension +)")
    axes[1].legend(fontsize=8, loc="best")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{sim.knee}: compliant drawer test" + (f" without {', '.join(sim.removed)}" if sim.removed else ""))
    return figure_png(fig)


def files(sim, doc) -> dict:
    header = ["flexion_deg", "load_N", "ok", "att_mm", "rotation_deg", *[f"{l}_N" for l in sim.ligament_forces],
              *[f"{c}_N" for c in sim.contact_names], "Mz_Nm"]
    rows = []
    for i, deg in enumerate(np.degrees(sim.flexion)):
        for k, load in enumerate(sim.loads):
            ok = bool(sim.ok[i, k])
            rows.append([deg, load, "1" if ok else "0", *(
                [sim.att[i, k] * 1e3, np.degrees(sim.rotation[i, k]), *[sim.ligament_forces[l][i, k] for l in sim.ligament_forces],
                 *sim.contact_forces[i, k], sim.mz[i, k]] if ok else ["nan"] * (len(header) - 3))])
    return {"compliant.csv": csv_text(header, rows), "compliant.json": json_text(doc), "compliant.png": plot(sim)}
