"""The clinical limits of a plan that couple its two insertions, as numbers (screening, the checks of
every local optimum, the verdict) and as IPOPT constraints: the graft's roof clearance in maximal
extension (Howell's criterion, :class:`~planner.planning.clinical.LateralView`) and, in native mode,
its shortening from fixation over the grid (beyond ``max_shortening`` a fixed graft goes slack; the
knee keeps its intact motion there, so nothing else would tell).  The bone's own limits (back wall,
roof line, plateau rim) are clips of the regions (:mod:`planner.planning.clinical`)."""

from __future__ import annotations

import numpy as np

from .clinical import FEMORAL, CasadiNamespace, LateralView

#: a constraint counts as met within this [m]
TOL = 1e-9


class Limits:
    """The pair limits of one planning problem (computation frame, SI)."""

    def __init__(self, model):
        prob = model.problem
        self.enabled = prob.clinical_constraints
        self.native = prob.mode == "native"
        knee = prob.knee
        self.view = LateralView(knee) if all(k in knee.landmarks for k in FEMORAL) else None
        lo, hi = model.intact.reachable_range
        self.roof_pose = model.intact.pose(min(max(prob.roof_flexion, lo), hi))
        self.radius, self.required, self.max_short = prob.graft_radius, prob.roof_clearance, prob.max_shortening

    @property
    def roof_flexion(self) -> float:
        return self.roof_pose.flexion

    def roof(self, t, f) -> np.ndarray | None:
        """Roof clearance [m] of pairs (N, 3); +inf where no part of the graft lies under the roof's
        anterior half; None without femoral landmarks."""
        if self.view is None:
            return None
        c = self.view.roof_clearance(self.roof_pose.tibia2femur(np.atleast_2d(t)), np.atleast_2d(f), self.radius)
        return np.where(np.isnan(c), np.inf, c)

    @staticmethod
    def shortening(dl) -> np.ndarray:
        """The most the graft shortens from fixation over the grid [m] (N,)."""
        return -np.min(np.asarray(dl, float), axis=1, initial=0.0)

    def violations(self, t, f, dl, roof=None) -> dict:
        """{limit: (N,) bool} of the pairs that break each limit (empty when the limits are off); ``roof``: the
        pairs' :meth:`roof` clearances where already computed."""
        if not self.enabled:
            return {}
        out = {}
        roof = self.roof(t, f) if roof is None else roof
        if roof is not None:
            out["roof"] = roof < self.required - TOL
        if self.native:
            out["shortening"] = self.shortening(dl) > self.max_short + TOL
        return out

    def expressions(self, ca, t, f, length, lfix) -> list:
        """g <= 0 of one pair (t, f: 3-vectors; length n x 1, lfix 1 x 1 MX)."""
        if not self.enabled:
            return []
        g = []
        if self.view is not None:
            x_ext = ca.DM(self.roof_pose.p) + ca.mtimes(ca.DM(self.roof_pose.R), t)
            # the clearance (the least of three heights less the radius) at least the requirement: each height at least
            # the requirement plus the radius (the same set, without the least's kink)
            g += [self.required + self.radius - h for h in self.view.roof_candidates(x_ext, f, CasadiNamespace(ca))]
        if self.native:
            g.append(-(length - lfix) - self.max_short)
        return g
