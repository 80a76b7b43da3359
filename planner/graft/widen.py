"""Grafts whose closure may lie past the batch's traced span (reconstructed mode).

:class:`~planner.graft.reconstructed.ReconstructedBatch` traces each angle's pose curve over a
span around the intact pose.  A graft whose root lies beyond it is not dropped: the curve of
that angle is traced again over a wider span (built once, on demand), the root found there,
and then the pose made exact by Newton on the full closure (graft included) from that point,
and the graft force taken from the tibia's equilibrium at the exact pose.  A graft with no root
on the wider curve either cannot close near the intact motion (NaN, reported as infeasible).
"""

from __future__ import annotations

import numpy as np

from ..model.kinematics import Pose, newton_fixed_flexion, rotation
from ..model.mechanism import DrawerLoad, tibia_equilibrium
from .exact import GRAFT, with_graft
from .reconstructed import ReconstructedBatch


class WideResolver:
    def __init__(self, knee, poses, fixation_pose: Pose, load: DrawerLoad, s_max: float = 1.0, degree: int = 56):
        self.knee, self.poses, self.fix, self.load = knee, list(poses), fixation_pose, load
        self.opts = {"s_max": s_max, "degree": degree}
        self._wide: dict[int, ReconstructedBatch] = {}

    def _batch(self, j: int) -> ReconstructedBatch:
        if j not in self._wide:
            self._wide[j] = ReconstructedBatch(self.knee, [self.poses[j]], self.fix, self.load, **self.opts)
        return self._wide[j]

    def _exact(self, j, t, f, lfix, x0) -> float:
        knee_g = with_graft(self.knee, t, f, lfix)
        theta = self.poses[j].flexion
        x, err, ok = newton_fixed_flexion(knee_g, theta, x0)
        if not ok:
            return np.nan
        pose = Pose(theta, float(x[0]), float(x[1]), x[2:5].copy(), rotation(theta, x[0], x[1], self.knee.reference_flexion), err)
        forces, _ = tibia_equilibrium(knee_g, pose, self.load)
        return float(forces[knee_g.element_names.index(GRAFT)])

    def resolve(self, t, f, lfix, force, z) -> tuple[np.ndarray, int]:
        """Fill in the forces of the entries the batch flagged as possibly past its span (inf z).
        Returns the forces and the number of pairs resolved this way."""
        lost = np.isnan(force) & np.isinf(z)
        rows = np.flatnonzero(np.any(lost, axis=1))
        for j in np.flatnonzero(np.any(lost, axis=0)):
            idx = np.flatnonzero(lost[:, j])
            wide = self._batch(j)
            f_w, z_w, _ = wide.solve(t[idx], f[idx])
            curve = wide.curves[0]
            for k, i in enumerate(idx):
                if np.isfinite(f_w[k, 0]):
                    force[i, j] = self._exact(j, t[i], f[i], lfix[i], curve.pose_at(curve.to_s(z_w[k, 0])))
        return force, len(rows)
