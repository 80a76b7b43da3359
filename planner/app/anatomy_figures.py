"""Pictures of a plan in the surgeon's terms (from the PlanResult alone), isotropic in millimetres with
the clinical percentage grid drawn over them.

Tibia: the plateau seen from above, anterior up, medial and lateral marked: x = mm from the medial
edge along the medio-lateral line of the plateau landmarks (the axis runs from medial for either side:
for a left knee it is drawn reversed, so that medial is on the right as seen from above), y = mm from
the anterior edge along the antero-posterior line (posterior down); grid lines at 25 / 50 / 75 % of
the width and depth.  Femur: the lateral wall of the notch as on a lateral radiograph: x = mm along
Blumensaat's line from its deep end, y = mm below the line (towards the notch floor); the
Bernard-Hertel quadrant grid at 25 % steps of the line's length and the notch height.  Both with the
allowed region, excluded areas, the bone's limits (clips), native insertion, the near-optimal zone,
the planned tunnel at its true diameter, the drilling-error disc, the point optimum and the screened
deviation map; and the isometry map (the graft's length change over flexion across the femoral region
for the planned tibial point).  Sized for print: 7.5 inches wide, 9-point text.
"""

from __future__ import annotations

import math

import numpy as np

from . import report

PHI = np.linspace(0.0, 2 * math.pi, 121)
FONT = 9
TIBIAL = ("plateau_anterior_tibia", "plateau_posterior_tibia", "plateau_medial_tibia", "plateau_lateral_tibia")
FEMORAL = ("blumensaat_deep_femur", "blumensaat_shallow_femur", "notch_floor_femur")


class View:
    """Region-plane (u, v) [m] or bone-frame points (file frame) -> picture coordinates [mm]; ``size`` =
    (width, depth) of the tibial plateau or (length, height) of the notch [mm]."""

    def __init__(self, result, which):
        self.which, self.pic = which, result.regions[0 if which == "tibial" else 1]
        self.lm = {k: np.asarray(v) for k, v in result.explore.get("landmarks", {}).items()}
        self.left = result.side == "left"
        if which == "tibial":
            a, p, m, lat = (self.lm[k] for k in TIBIAL)
            self.o = (m, a)
            self.axes = ((lat - m) / np.linalg.norm(lat - m), (p - a) / np.linalg.norm(p - a))
            self.size = (np.linalg.norm(lat - m) * 1e3, np.linalg.norm(p - a) * 1e3)
        else:
            drop = np.array([1.0, 1.0, 0.0])
            deep, shallow, floor = (self.lm[k] * drop for k in FEMORAL)
            line = (shallow - deep) / np.linalg.norm(shallow - deep)
            h = (floor - deep) - ((floor - deep) @ line) * line
            self.o, self.axes = (deep, deep), (line * drop, h / np.linalg.norm(h) * drop)
            self.size = (np.linalg.norm(shallow - deep) * 1e3, np.linalg.norm(h) * 1e3)

    def uv_to_bone(self, uv):
        p = self.pic
        uv = np.atleast_2d(uv)
        return p.origin + uv[:, :1] * p.e_u + uv[:, 1:2] * p.e_v

    def xy(self, bone):
        """Bone-frame points (file frame) [m] -> (x, y) [mm]: x along the first axis, y = minus the second."""
        bone = np.atleast_2d(bone)
        return np.column_stack([(bone - self.o[0]) @ self.axes[0] * 1e3, -(bone - self.o[1]) @ self.axes[1] * 1e3])

    def uv_xy(self, uv):
        return self.xy(self.uv_to_bone(uv))

    def percent(self, xy):
        """(x, y) [mm] -> (% of the width / length, % of the depth / height) as the text reports them."""
        xy = np.atleast_2d(xy)
        return np.column_stack([xy[:, 0] / self.size[0] * 100.0, -xy[:, 1] / self.size[1] * 100.0])

    def affine(self):
        """(A (2, 2) per m, b (2,)) with xy = A uv + b: the map the report's script draws with."""
        b = self.uv_xy(np.zeros(2))[0]
        return np.column_stack([self.uv_xy([1.0, 0.0])[0] - b, self.uv_xy([0.0, 1.0])[0] - b]), b

    def circle(self, uv, radius):
        return self.uv_xy(np.asarray(uv) + radius * np.column_stack([np.cos(PHI), np.sin(PHI)]))


def _grid(ax, view, labels):
    (w, d) = view.size
    for q in (25, 50, 75, 100) if view.which == "femoral" else (25, 50, 75):
        ax.axvline(q / 100 * w, color="0.82", lw=0.7, zorder=0)
        ax.axhline(-q / 100 * d, color="0.82", lw=0.7, zorder=0)
        ax.text(q / 100 * w, 0.5, f"{q} %", ha="center", va="bottom", fontsize=FONT - 2, color="0.45")
        ax.text(w + 0.8, -q / 100 * d, f"{q} %", ha="left", va="center", fontsize=FONT - 2, color="0.45")
    for x, y, text, kw in labels:
        ax.text(x, y, text, fontsize=FONT, **kw)


def _overlays(ax, result, view, uv, tunnel_r):
    pic, k = view.pic, 0 if view.which == "tibial" else 1
    zone = result.zone.get("tibial_uv" if k == 0 else "femoral_uv") if result.zone else None
    if zone is not None and len(zone):
        ax.scatter(*view.uv_xy(zone).T, s=10, marker="s", color="darkorange", alpha=0.55, lw=0, zorder=5.5,
                   label=f"near-optimal zone (within {result.zone['tolerance']:g} N RMS)")
    ax.plot(*view.uv_xy(pic.outline_uv).T, color="k", lw=1.3, label="allowed region", zorder=3)
    for j, ex in enumerate(pic.exclusions_uv):
        ax.fill(*view.uv_xy(ex).T, color="r", alpha=0.12, lw=1.0, ls="--", ec="r", zorder=2,
                label="excluded area (native footprint)" if j == 0 else None)
    nat = result.native_uv[k]
    ax.plot(*view.uv_xy(nat)[0], "x", color="darkred", ms=8, mew=2, label="native insertion", zorder=4)
    ax.fill(*view.circle(uv, tunnel_r).T, color="C0", alpha=0.25, ec="C0", lw=1.2, zorder=5,
            label=f"planned tunnel, {2e3 * tunnel_r:g} mm")
    ax.plot(*view.circle(uv, result.placement_error.radius).T, ":", color="0.15", lw=1.0, zorder=5,
            label=f"{result.placement_error.radius * 1e3:g} mm drilling error")
    ax.plot(*view.uv_xy(uv)[0], "+", color="k", ms=10, mew=1.6, label="recommended insertion (centre)", zorder=6)
    o = result.point_optimum
    if o and not np.allclose(o["tibial_uv" if k == 0 else "femoral_uv"], uv):
        ax.plot(*view.uv_xy(o["tibial_uv" if k == 0 else "femoral_uv"])[0], "o", mfc="none", mec="m", ms=7, mew=1.4,
                label="point optimum", zorder=6)
    if result.robust is not None and result.robust.improved:
        r_uv = result.robust.tibial_uv if k == 0 else result.robust.femoral_uv
        ax.plot(*view.uv_xy(r_uv)[0], "^", mfc="none", mec="c", ms=7, mew=1.4, label="drilling-error plan", zorder=6)


def _deviation_map(ax, result, view):
    from .plan_figures import _best_partner

    grid, best = _best_partner(result.screening, 0 if view.which == "tibial" else 1)
    if np.any(np.isfinite(best)):
        return ax.scatter(*view.uv_xy(grid).T, c=np.log10(best), s=7, cmap="viridis", alpha=0.8, zorder=0, lw=0)
    return None


def _tibia(ax, result):
    view = View(result, "tibial")
    w, d = view.size
    c = np.array([w / 2, -d / 2])
    ax.plot(c[0] + w / 2 * np.cos(PHI), c[1] + d / 2 * np.sin(PHI), color="0.55", lw=1, label="plateau (through its landmarks)")
    sc = _deviation_map(ax, result, view)
    _overlays(ax, result, view, result.tibial_uv, 0.5 * result.tunnel.get("diameter", 9e-3))
    _grid(ax, view, [(1.0, 3.0, "medial", {"ha": "left"}), (w - 1.0, 3.0, "lateral", {"ha": "right"}),
                     (w / 2, 3.0, "anterior", {"ha": "center"}), (w / 2, -d - 3.5, "posterior", {"ha": "center"})])
    ax.set(xlim=(-4, w + 8), ylim=(-d - 6, 8), aspect="equal", xlabel="mm from the medial edge (grid: % of the ML width)",
           ylabel="mm from the anterior edge (grid: % of the AP depth)")
    if view.left:
        ax.invert_xaxis()
    ax.set_title(f"tibial plateau from above ({result.side.upper()} knee), anterior up", fontsize=FONT + 1)
    return sc


def _femur(ax, result):
    view = View(result, "femoral")
    length, height = view.size
    ax.plot([0, length], [0, 0], color="k", lw=2.5, label="Blumensaat's line (notch roof)")
    wall = result.limits.get("back_wall", 0.0) * 1e3 if result.limits.get("constraints", True) else None
    if wall is not None:
        ax.plot([wall, wall], [0, -height], color="0.3", lw=1.2, ls="-.", label=f"back wall limit ({wall:g} mm rim)")
    sc = _deviation_map(ax, result, view)
    _overlays(ax, result, view, result.femoral_uv,
              0.5 * result.tunnel.get("femoral_diameter", result.tunnel.get("diameter", 9e-3)))
    _grid(ax, view, [(0.5, 3.0, "deep (posterior)", {"ha": "left"}), (length, 3.0, "shallow (anterior)", {"ha": "right"}),
                     (-1.0, -height, "notch floor", {"ha": "right", "va": "center"})])
    ax.set(xlim=(-12, length + 9), ylim=(-height - 5, 8), aspect="equal",
           xlabel="mm along Blumensaat's line from the deep border (grid: % of its length)",
           ylabel="mm below the line (grid: % of the notch height)")
    ax.set_title("femoral notch, lateral view: Bernard-Hertel grid", fontsize=FONT + 1)
    return sc


def anatomical_plot(result) -> bytes:
    plt = report.pyplot()
    with plt.rc_context({"font.size": FONT}):
        fig, axes = plt.subplots(2, 1, figsize=(7.5, 10.5))
        scs = [_tibia(axes[0], result), _femur(axes[1], result)]
        handles = {}
        for ax in axes:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(lab, h)
        for ax, sc in zip(axes, scs):
            if sc is not None:
                fig.colorbar(sc, ax=ax, fraction=0.035, pad=0.02, label="log10 J, best partner")
        fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=2, fontsize=FONT, frameon=False)
        fig.subplots_adjust(bottom=0.2, top=0.96, hspace=0.3)
        return report.figure_png(fig)


def isometry_plot(result) -> bytes:
    iso = result.explore["isometry"]
    view = View(result, "femoral")
    plt = report.pyplot()
    with plt.rc_context({"font.size": FONT}):
        fig, ax = plt.subplots(figsize=(7.5, 5.0))
        sc = ax.scatter(*view.uv_xy(np.asarray(iso["femoral_uv"])).T, c=np.asarray(iso["length_change_range"]) * 1e3, s=12,
                        cmap="magma_r", lw=0)
        fig.colorbar(sc, ax=ax, label="length change over flexion, max - min [mm]", shrink=0.85)
        ax.plot(*view.uv_xy(result.femoral_uv)[0], "+", color="k", ms=12, mew=1.8, label="recommended insertion")
        ax.plot([0, view.size[0]], [0, 0], color="k", lw=2.5, label="Blumensaat's line")
        ax.set(aspect="equal", xlabel="mm along Blumensaat's line from the deep border", ylabel="mm below the line")
        ax.set_title("isometry over the femoral region (for the recommended tibial insertion, intact motion)",
                     fontsize=FONT)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2, fontsize=FONT, frameon=False)
        fig.subplots_adjust(bottom=0.25)
        return report.figure_png(fig)
