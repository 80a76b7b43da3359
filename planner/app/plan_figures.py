"""Pictures of a plan (PNG) and every output file of ``aclplan plan --out``, from the PlanResult and its document."""

from __future__ import annotations

import math

import numpy as np

from . import report


def _curves(ax, degs, result, attr, scale=1.0):
    for c, style, color, label in ((result.graft, "o-", "C0", "graft at the plan"),
                                   (result.native, "--", "C2", "graft at the native insertions")):
        if getattr(c, attr) is not None:
            ax.plot(degs, getattr(c, attr) * scale, style, color=color, label=label)
    for i, c in enumerate(result.candidates):
        if getattr(c, attr) is not None:
            ax.plot(degs, getattr(c, attr) * scale, ":", color=f"C{3 + i % 6}", label=f"candidate {c.name}")


def force_plot(result, doc) -> bytes:
    """Graft force vs the reference over flexion (and, in compliant mode, ATT intact vs graft)."""
    plt = report.pyplot()
    with plt.rc_context({"font.size": 9}):
        return _force_figure(plt, result, doc)


def _force_figure(plt, result, doc) -> bytes:
    compliant = result.intact_att is not None
    fig, axes = plt.subplots(2 if compliant else 1, 1, figsize=(7.5, 9.0 if compliant else 4.8), squeeze=False)
    ax, degs = axes[0, 0], doc["flexion_deg"]
    ax.plot(degs, doc["reference_force_N"], "k-", lw=2, label=f"reference: {result.reference_label}")
    _curves(ax, degs, result, "force")
    ax.set_xlabel("flexion [deg]")
    ax.set_ylabel("force [N] (tension +)")
    ax.set_title(f"{result.knee}, {result.mode} mode: graft force vs reference, J = {doc['deviation']:.3g}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)  # never over the data
    if compliant:
        ax = axes[1, 0]
        ax.plot(degs, result.intact_att * 1e3, "k-", lw=2, label="intact knee")
        _curves(ax, degs, result, "att", 1e3)
        ax.set_xlabel("flexion [deg]")
        ax.set_ylabel(f"anterior tibial translation [mm] under {result.load_force:g} N")
        ax.set_title("laxity: intact vs graft", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.subplots_adjust(bottom=0.16 if compliant else 0.3, hspace=0.55)
    return report.figure_png(fig)


def _best_partner(scr, which):
    dev = np.where(np.isfinite(scr.deviation), scr.deviation, np.nan)
    grid, idx = (scr.tibial_uv, scr.pair_t) if which == 0 else (scr.femoral_uv, scr.pair_f)
    best = np.full(len(grid), np.nan)
    for k in range(len(grid)):
        vals = dev[idx == k]
        if np.any(np.isfinite(vals)):
            best[k] = np.nanmin(vals)
    return grid, best


def _panel(fig, ax, result, which, label):
    pic = result.regions[which]
    grid, best = _best_partner(result.screening, which)
    sc = ax.scatter(grid[:, 0] * 1e3, grid[:, 1] * 1e3, c=np.log10(best), s=18, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="log10 J (best partner)")
    ax.plot(*(pic.outline_uv * 1e3).T, color="k", lw=1.2, label="allowed region")
    for k, ex in enumerate(pic.exclusions_uv):
        ax.plot(*(ex * 1e3).T, color="r", lw=1.2, ls="--", label="excluded area" if k == 0 else None)
    plan = (result.tibial_uv, result.femoral_uv)[which] * 1e3
    ax.plot(*(result.native_uv[which] * 1e3), "rx", ms=10, mew=2, label="native insertion")
    ax.plot(*plan, "w*", ms=16, mec="k", label="plan")
    r = result.placement_error.radius * 1e3
    phi = np.linspace(0, 2 * math.pi, 100)
    ax.plot(plan[0] + r * np.cos(phi), plan[1] + r * np.sin(phi), ":", color="0.3", lw=1, label=f"{r:g} mm drilling error")
    if result.robust is not None:
        ax.plot(*((result.robust.tibial_uv, result.robust.femoral_uv)[which] * 1e3), "c^", ms=9, mec="k", label="robust plan")
    ax.set_aspect("equal")
    ax.set_xlabel("u [mm] (along the native footprint's long axis)")
    ax.set_ylabel("v [mm]")
    ax.set_title(label)


def region_plot(result, doc) -> bytes:
    plt = report.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.2))
    _panel(fig, axes[0], result, 0, "tibial region (plateau plane)")
    _panel(fig, axes[1], result, 1, "femoral region (notch wall)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8)
    excluded = any(p.exclusions_uv for p in result.regions)
    fig.suptitle("allowed regions (black)" + (", excluded areas (red dashed)" if excluded else "")
                 + ", screened deviation")
    fig.subplots_adjust(bottom=0.2, wspace=0.35)
    return report.figure_png(fig)


def plan_files(result, doc) -> dict:
    """Every output file of ``aclplan plan --out``, rendered before anything is written."""
    from .plan_doc import csv_files
    from .plan_markups import plan_markups

    from .anatomy_figures import anatomical_plot, isometry_plot

    if doc.get("clinical"):  # landmarks: pictures in the surgeon's terms
        pngs = {"forces.png": force_plot(result, doc), "regions.png": anatomical_plot(result),
                "isometry.png": isometry_plot(result)}
    else:
        pngs = {"forces.png": force_plot(result, doc), "regions.png": region_plot(result, doc)}
    from .report_page import page

    return {"plan.json": report.json_text(doc), **csv_files(doc), **pngs, "report.html": page(result, doc, pngs),
            "plan.mrk.json": plan_markups(result)}
