"""Tables, CSV, JSON and the force plot of a rigid-model simulation."""

from __future__ import annotations

import numpy as np

from .report import csv_text, figure_png, format_table, json_text, pyplot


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
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return figure_png(fig)


def simulation_files(sim, doc: dict) -> dict[str, bytes | str]:
    header, rows = simulation_rows(sim)
    return {"simulation.csv": csv_text(header, rows), "simulation.json": json_text(doc),
            "forces.png": simulation_plot(sim)}
