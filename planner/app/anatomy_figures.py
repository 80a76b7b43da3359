"""Pictures of a plan in the surgeon's terms (from the PlanResult alone).

Tibia: the plateau seen from above, anterior up, medial and lateral marked, in % of the plateau's
antero-posterior depth (from anterior) and medio-lateral width (from medial) -- the reference the
landmarks define; the plateau drawn as the ellipse through its four landmarks.  Femur: the lateral
wall of the notch as on a lateral radiograph, Blumensaat's line on top, the Bernard-Hertel quadrant
grid (depth along the line from the deep border, height towards the notch floor).  Both with the
allowed region, excluded areas, native footprint, the planned tunnel at its true diameter, the
drilling-error disc, the robust plan and the screened deviation map; and the isometry map (the
graft's length change over flexion across the femoral region for the planned tibial point)."""

from __future__ import annotations

import math

import numpy as np

from . import report

PHI = np.linspace(0.0, 2 * math.pi, 121)


class _View:
    """Bone-frame (file frame) points -> picture coordinates in % of the bone's reference lengths."""

    def __init__(self, result, which):
        self.which, self.pic = which, result.regions[0 if which == "tibial" else 1]
        self.lm = {k: np.asarray(v) for k, v in result.explore.get("landmarks", {}).items()}
        self.left = result.side == "left"

    def uv_to_bone(self, uv):
        p = self.pic
        return p.origin + np.atleast_2d(uv)[:, :1] * p.e_u + np.atleast_2d(uv)[:, 1:2] * p.e_v

    def xy(self, bone):
        bone = np.atleast_2d(bone)
        if self.which == "tibial":
            a, p_, m, l_ = (self.lm[k] for k in ("plateau_anterior_tibia", "plateau_posterior_tibia", "plateau_medial_tibia",
                                                  "plateau_lateral_tibia"))
            ap = (bone - a) @ (p_ - a) / ((p_ - a) @ (p_ - a)) * 100.0
            ml = (bone - m) @ (l_ - m) / ((l_ - m) @ (l_ - m)) * 100.0
            return np.column_stack([100.0 - ml if self.left else ml, -ap])  # anterior up; medial left (right knee)
        drop = np.array([1.0, 1.0, 0.0])
        deep, shallow, floor = (self.lm[k] * drop for k in ("blumensaat_deep_femur", "blumensaat_shallow_femur",
                                                             "notch_floor_femur"))
        line = shallow - deep
        hdir = (floor - deep) - ((floor - deep) @ line) / (line @ line) * line
        b = bone * drop
        return np.column_stack([(b - deep) @ line / (line @ line) * 100.0, -(b - deep) @ hdir / (hdir @ hdir) * 100.0])

    def uv_xy(self, uv):
        return self.xy(self.uv_to_bone(uv))

    def circle(self, uv, radius):
        return self.uv_xy(np.asarray(uv) + radius * np.column_stack([np.cos(PHI), np.sin(PHI)]))


def _overlays(ax, result, view, uv, tunnel_r):
    pic = view.pic
    ax.plot(*view.uv_xy(pic.outline_uv).T, color="k", lw=1.4, label="allowed region")
    for k, ex in enumerate(pic.exclusions_uv):
        ax.fill(*view.uv_xy(ex).T, color="r", alpha=0.15, lw=1.0, ls="--", ec="r", label="excluded area" if k == 0 else None)
    nat = result.native_uv[0 if view.which == "tibial" else 1]
    ax.plot(*view.uv_xy(nat)[0], "rx", ms=9, mew=2, label="native insertion")
    ax.fill(*view.circle(uv, tunnel_r).T, color="C0", alpha=0.35, label=f"planned tunnel, {2e3 * tunnel_r:g} mm")
    ax.plot(*view.circle(uv, result.placement_error.radius).T, ":", color="0.2", lw=1,
            label=f"{result.placement_error.radius * 1e3:g} mm drilling error")
    ax.plot(*view.uv_xy(uv)[0], "w*", ms=13, mec="k", label="plan")
    if result.robust is not None and result.robust.improved:
        r_uv = result.robust.tibial_uv if view.which == "tibial" else result.robust.femoral_uv
        ax.plot(*view.uv_xy(r_uv)[0], "c^", ms=8, mec="k", label="robust plan")


def _deviation_map(fig, ax, result, view):
    from .plan_figures import _best_partner

    grid, best = _best_partner(result.screening, 0 if view.which == "tibial" else 1)
    if np.any(np.isfinite(best)):
        sc = ax.scatter(*view.uv_xy(grid).T, c=np.log10(best), s=10, cmap="viridis", zorder=0)
        fig.colorbar(sc, ax=ax, label="log10 J (best partner, screening)", shrink=0.8)


def _tibia(fig, ax, result):
    view = _View(result, "tibial")
    ax.plot(50 + 50 * np.cos(PHI), -50 + 50 * np.sin(PHI), color="0.5", lw=1, label="plateau (through its landmarks)")
    _deviation_map(fig, ax, result, view)
    _overlays(ax, result, view, result.tibial_uv, 0.5 * result.tunnel.get("diameter", 9e-3))
    left, right = ("lateral", "medial") if result.side == "left" else ("medial", "lateral")
    ax.text(0, 3, left, ha="left", va="bottom", fontsize=9)
    ax.text(100, 3, right, ha="right", va="bottom", fontsize=9)
    ax.text(50, 6, "anterior", ha="center", va="bottom", fontsize=9)
    ax.set(xlim=(-5, 105), ylim=(-105, 12), aspect="equal", xlabel="% of the ML width", ylabel="% of the AP depth (0 = anterior)",
           title=f"tibial plateau from above ({result.side} knee), anterior up")


def _femur(fig, ax, result):
    view = _View(result, "femoral")
    for q in (25, 50, 75, 100):  # Bernard-Hertel quadrant grid
        ax.axvline(q, color="0.8", lw=0.8)
        ax.axhline(-q, color="0.8", lw=0.8)
    ax.plot([0, 100], [0, 0], color="k", lw=2.5, label="Blumensaat's line (roof)")
    _deviation_map(fig, ax, result, view)
    _overlays(ax, result, view, result.femoral_uv, 0.5 * result.tunnel.get("femoral_diameter", result.tunnel.get("diameter", 9e-3)))
    ax.text(0, 3, "deep", ha="left", va="bottom", fontsize=9)
    ax.text(100, 3, "shallow", ha="right", va="bottom", fontsize=9)
    ax.set(xlim=(-25, 125), ylim=(-110, 12), aspect="equal", xlabel="% depth along Blumensaat's line (from the deep border)",
           ylabel="% of the notch height (0 = the line)", title="femoral notch, lateral view: Bernard-Hertel grid")


def anatomical_plot(result) -> bytes:
    plt = report.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.2))
    _tibia(fig, axes[0], result)
    _femur(fig, axes[1], result)
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.subplots_adjust(bottom=0.2, wspace=0.25)
    return report.figure_png(fig)


def isometry_plot(result) -> bytes:
    iso = result.explore["isometry"]
    view = _View(result, "femoral")
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 5.2))
    xy = view.uv_xy(np.asarray(iso["femoral_uv"]))
    sc = ax.scatter(*xy.T, c=np.asarray(iso["length_change_range"]) * 1e3, s=14, cmap="magma_r")
    fig.colorbar(sc, ax=ax, label="length change over flexion, max - min [mm]", shrink=0.85)
    ax.plot(*view.uv_xy(result.femoral_uv)[0], "w*", ms=14, mec="k", label="plan")
    ax.plot([0, 100], [0, 0], color="k", lw=2.5, label="Blumensaat's line")
    ax.set(aspect="equal", xlabel="% depth along Blumensaat's line", ylabel="% of the notch height",
           title="isometry over the femoral region\n(for the planned tibial insertion, intact motion)")
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.subplots_adjust(bottom=0.22)
    return report.figure_png(fig)
