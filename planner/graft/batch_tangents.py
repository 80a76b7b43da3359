"""Derivatives of one solved pair's batch answers (:class:`planner.graft.compliant_batch.CompliantBatch`) along
directions of its inputs, by the implicit function theorem through the batch's three stages: no Newton iteration.

A stage's states z solve r(z, p) = 0 for inputs p (the insertions, the pretension, the fixation angle, and what an
earlier stage gives it: the slack length L0, the load's direction); along a direction of the inputs
dz = -J^-1 dr/dp dp, with J the stage's Jacobian at its solution.  The partial dr/dp dp comes from central
differences of the residual at the fixed solution (one evaluation of the equations for each of the 2K moved inputs,
no iteration), the earlier stages' inputs moved along their own tangents:

1. the fixation state (q, lambda, L0) at the fixation angle: moved by the insertions, the pretension and the
   fixation angle (its passive pose's compression direction and coordinates with it);
2. each unloaded state: by the insertions and L0 (the graft's k = stiffness x L0 with it);
3. each loaded state: by the insertions, L0 and the load's direction, the unloaded pose's anterior axis;
4. the graft's force at the loaded states and the ATT, the load point's move along that axis.

The tests hold these to central differences of whole batch solves and to the graft Function's exact Jacobian."""

from __future__ import annotations

import numpy as np

from ..model import compliant_kkt as kkt
from ..model import fibres as law


def _diff(x, steps):
    """Central differences (K, ...) of rows ordered (move k +, move k -) of x, over steps (K,)."""
    return (x[0::2] - x[1::2]) / (2.0 * steps.reshape((-1,) + (1,) * (x.ndim - 1)))


def tangents(batch, t, f, stiffness, pretension, offset, states, moves, steps) -> np.ndarray:
    """d(force (n); ATT (n); states (S))/d(move) ((2n + S) x K) of one pair solved by ``batch`` (or one with the same
    knee, grid and load) at its fixation plus ``offset`` [rad], its answers' ``states`` (the batch result's layout).
    ``moves`` (K x 8): each direction's (dt (3), df (3) [m], dpretension [N], dfixation [rad]); ``steps`` (K,): the
    residual's differences' step along each."""
    moves, steps = np.atleast_2d(np.asarray(moves, float)), np.asarray(steps, float)
    n, nz, k2 = len(batch.flexion), 5 + batch.nc, 2 * len(steps)
    zf, per = np.asarray(states[:nz + 1], float), np.asarray(states[nz + 6:], float).reshape(n, 2, nz)
    h = np.repeat(steps, 2) * np.tile([1.0, -1.0], len(steps))  # rows: (move k, +), (move k, -)
    mv = np.repeat(moves, 2, axis=0) * h[:, None]
    ts, fs = np.vstack([t + mv[:, :3], t]), np.vstack([f + mv[:, 3:6], f])  # the 2K moved rows, then the pair's
    fix = batch.fixations(np.append(offset + mv[:, 7], offset))
    r, jac, _ = batch.fixation_system(ts, fs, np.full(k2 + 1, stiffness), np.append(pretension + mv[:, 6], pretension),
                                      fix)(np.tile(zf, (k2 + 1, 1)), np.arange(k2 + 1))
    dzf = -np.linalg.solve(jac[-1], _diff(r[:-1], steps).T)  # (nz + 1, K)
    l0 = np.append(zf[nz] + h * np.repeat(dzf[nz], 2), zf[nz])
    js, rows = np.repeat(np.arange(n), k2 + 1), np.arange(n * (k2 + 1))
    ta, fa, la = np.tile(ts, (n, 1)), np.tile(fs, (n, 1)), np.tile(l0, n)

    def stage(z, load, direction):
        """(dz (n, nz, K), the moved states (n, 2K, nz)) of one stage's states z (n, nz)."""
        res, j_all, _ = batch.state_system(js, ta, fa, la, stiffness * la, load, direction)(np.repeat(z, k2 + 1, axis=0), rows)
        res, j_all = res.reshape(n, k2 + 1, nz), j_all.reshape(n, k2 + 1, nz, nz)[:, -1]
        dz = -np.linalg.solve(j_all, np.swapaxes(_diff(np.swapaxes(res[:, :-1], 0, 1), steps), 0, 2).swapaxes(0, 1))
        moved = z[:, None, :] + h[None, :, None] * np.repeat(dz, 2, axis=2).swapaxes(1, 2)
        return dz, moved

    dzr, zr = stage(per[:, 0], 0.0, np.zeros((len(js), 3)))
    rest_all = np.concatenate([zr, per[:, None, 0]], axis=1).reshape(-1, nz)
    axis = kkt.rotation_matrices(batch.flexion[js], rest_all[:, 0], rest_all[:, 1], batch.fixed.theta_ref)[:, :, 0]
    dzl, zl = stage(per[:, 1], batch.load, axis)
    force, att = _outputs(batch, zr.reshape(-1, nz), zl.reshape(-1, nz), np.tile(ts[:-1], (n, 1)),
                          np.tile(fs[:-1], (n, 1)), np.tile(l0[:-1], n), stiffness, np.repeat(np.arange(n), k2))
    per_angle = np.concatenate([dzr, dzl], axis=1).reshape(n * 2 * nz, -1)
    return np.vstack([_diff(force.reshape(n, k2).T, steps).T, _diff(att.reshape(n, k2).T, steps).T, dzf,
                      _diff(fix.coordinates[:-1], steps).T, per_angle])


def _outputs(batch, z_rest, z_load, t, f, l0, stiffness, js):
    """(graft force, ATT) of rows of unloaded and loaded states: the graft's law at its length in the loaded state, the
    load point's move from the unloaded to the loaded state along the unloaded pose's anterior axis."""
    theta, ref, point = batch.flexion[js], batch.fixed.theta_ref, batch.fixed.load_point
    r_rest = kkt.rotation_matrices(theta, z_rest[:, 0], z_rest[:, 1], ref)
    r_load = kkt.rotation_matrices(theta, z_load[:, 0], z_load[:, 1], ref)
    length = np.linalg.norm(z_load[:, 2:5] + np.einsum("mij,mj->mi", r_load, t) - f, axis=1)
    force = law.force(length / l0 - 1.0, stiffness * l0)
    move = z_load[:, 2:5] + r_load @ point - z_rest[:, 2:5] - r_rest @ point
    return force, np.einsum("mi,mi->m", r_rest[:, :, 0], move)
