"""The compliant graft for many insertion pairs at once: the exact path's equations
(:mod:`planner.graft.compliant_graft`) solved by one batched Newton over pairs and angles.

Three stages, each a set of independent small systems (:mod:`planner.model.compliant_kkt`):

1. fixation: per pair the unloaded state at the fixation angle and the graft's slack length L0,
   z = (q, lambda, L0), with "graft force = pretension" as the last equation (L0 = L when the
   pretension is zero: the graft just taut);
2. the unloaded state at every grid angle with that graft (z = (q, lambda));
3. the drawer: the load along the anterior axis of the unloaded pose (a dead load).

Guesses come from the intact compliant knee at the same angles.  The contacts are taken closed
(as at every state of the bundled knees); a state whose contact force comes out negative (the
contact would open), which does not converge, is unstable, or is not held at rest (the drawer's
test) makes its pair fail with that reason -- never a number.  The tests check pairs against the
exact path (IPOPT with unilateral contacts) to 1e-6 N.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from ..model import compliant_kkt as kkt
from ..model import row_kernels, workers
from ..model import fibres as law
from ..model.compliant import CompliantKnee
from ..model.drawer import GRAFT_HOLD_DISTANCE, drawer, held
from ..model.kinematics import KneeMotion
from ..model.planes import Planes
from .batch_march import march
from .batch_result import REASONS, CompliantBatchResult, Fixations  # noqa: F401 (REASONS: the batch's names)
from .compliant_graft import CompliantGraftError, slack_from_tension

#: a contact force below this is negative (an opening contact) [N]
LAMBDA_TOL = -1e-9
CHUNK_PAIRS = 1000
#: the neighbours solved with a new angle of the intact rest reference [rad] (the linearised search's central
#: differences of it in the fixation angle: a smooth path, truncation ~1e-10 relative)
REFERENCE_STEP = 1e-5


#: the batch's kkt takes a slack path over an ellipsoid by its bound (kkt's slack_bounds; False: the baseline)
SLACK_BOUNDS = True
#: the batch's Newton carries the planes of the paths over ellipsoids from one evaluation of a state to the next
#: (:mod:`planner.model.planes`; False: every evaluation makes them afresh, the baseline)
CARRY_PLANES = True
#: a batch of at least twice this many pairs is shared among row_kernels.THREADS workers, a chunk of pairs each
#: (:func:`planner.model.workers.share`: forked processes, else threads; a chunk's kernels keep to its worker): the
#: Python and numpy work between the kernels' calls, about half a batch's time, then runs beside the other chunks'
#: (in processes; threads take turns at it)
MIN_THREAD_PAIRS = 32


def chunk_bounds(n: int) -> list:
    """Bounds of the chunks of n pairs: at most CHUNK_PAIRS each, and at least row_kernels.THREADS chunks where there
    are MIN_THREAD_PAIRS pairs for each (fixed by n and THREADS alone: a pair's numbers do not depend on the
    workers' timing)."""
    k = max(-(-n // CHUNK_PAIRS), min(row_kernels.THREADS, n // MIN_THREAD_PAIRS), 1)
    return [i * n // k for i in range(k + 1)]


def _extras(out):
    keys = ("hessian", "gap_jacobian", "lengths", "R", "load_point", "extra_length", "unsettled")
    return {k: out[k] for k in keys if k in out}


class CompliantBatch:
    """Graft force and ATT under the drawer over a flexion grid, for batches of insertion pairs."""

    #: the march guesses the graft's effect at an angle by extrapolating it from the parent angle and the parent's
    #: parent (False: the parent's effect alone, the baseline)
    extrapolate = True

    def __init__(self, knee, flexion, fixation, load=110.0, motion: KneeMotion | None = None, grid_intact=None):
        """``grid_intact``: the intact knee's drawer over ``flexion`` at ``load`` (another batch's ``grid_intact``),
        shared by batches that differ in their fixation angle only (each angle's states are independent)."""
        if knee.compliance.contact_stiffness != 0.0:
            raise CompliantGraftError("the batched compliant graft needs rigid contacts (contact_stiffness_N_per_mm = 0)")
        self.knee, self.load = knee, float(load)
        self.flexion = np.atleast_1d(np.asarray(flexion, float))
        self.motion = motion or KneeMotion(knee)
        self.fixation = float(fixation)
        self.fixed = kkt.Fixed.of(knee, tuple(f for f in knee.fibres if f.ligament != "ACL"))
        self.nc = len(knee.contacts)
        grid = np.append(self.flexion, self.fixation)
        intact = CompliantKnee(knee)
        on_grid = grid_intact if grid_intact is not None else drawer(intact, self.flexion, [self.load], motion=self.motion)
        at_fix = drawer(intact, grid[-1:], [self.load], motion=self.motion)
        for sim in (on_grid, at_fix):
            if not np.all(sim.ok):
                bad = int(np.flatnonzero(~sim.ok[:, 0])[0])
                raise CompliantGraftError(f"the intact compliant knee fails at {np.degrees(sim.flexion[bad]):g} deg "
                                          f"({sim.status[bad][0]}): no reference to plan against")
        self.grid_intact = on_grid
        poses = self.motion.poses(grid)
        self.fix_coordinates = poses[-1].coordinates
        #: the unloaded states' rest reference on the grid and at the fixation angle (the drawer's: the passive
        #: poses, or the intact knee's rest where the knee's rest_reference is "intact")
        self.intact_reference = knee.compliance.rest_reference == "intact"
        self._rest_memo, self._intact_fixed = {}, None  # the intact rest at other angles (_intact_rest)
        self.passive_p = (np.vstack([on_grid.rest_q[:, 2:5], at_fix.rest_q[:, 2:5]]) if self.intact_reference
                          else np.array([p.p for p in poses]))
        self.comp_dir = np.array([p.R[:, 1] for p in poses])
        self.rest_guess = np.vstack([np.hstack([s.rest_q, s.rest_contact_forces]) for s in (on_grid, at_fix)])
        self.load_guess = np.vstack([np.hstack([s.q[:, 0], s.contact_forces[:, 0]]) for s in (on_grid, at_fix)])
        self.intact_force = on_grid.ligament_forces["ACL"][:, 0]
        self.intact_att = on_grid.att[:, 0]

    # -- the three stages ------------------------------------------------------------------
    def fixation_system(self, t, f, stiffness, pretension, fix):
        """fun(z, idx) -> (r, J, extras) of the fixation states of the pairs (rows of t, f, stiffness, pretension;
        ``fix`` their fixation angles, :meth:`fixations`): z = (q, lambda, L0), the kkt equations and "graft force =
        pretension" (L0 = the graft's length where the pretension is zero)."""
        nc, theta, c, taut = self.nc, fix.theta, fix.comp_dir, pretension > 0

        def fun(z, idx):
            l0 = z[:, 5 + nc]
            out = kkt.kkt(self.fixed, theta[idx], z[:, :5], z[:, 5:5 + nc], 0.0, np.zeros((len(idx), 3)), c[idx],
                          kkt.Extra(f[idx], t[idx], l0, stiffness[idx] * l0), slack_bounds=SLACK_BOUNDS, forces=False)
            tt = taut[idx]
            eps, k = out["extra_length"] / l0 - 1.0, stiffness[idx] * l0
            fg, dfde = law.force(eps, k), law.stiffness(eps, k)
            df_dl0 = (fg - dfde * (1.0 + eps)) / l0
            jac = np.zeros((len(idx), 6 + nc, 6 + nc))
            jac[:, :5 + nc, :5 + nc] = out["J"]
            jac[:, :5, 5 + nc] = df_dl0[:, None] * out["extra_grad"]
            jac[:, 5 + nc, :5] = np.where(tt, dfde / l0, -1.0)[:, None] * out["extra_grad"]
            jac[:, 5 + nc, 5 + nc] = np.where(tt, df_dl0, 1.0)
            last = np.where(tt, fg - pretension[idx], l0 - out["extra_length"])
            return np.hstack([out["r"], last[:, None]]), jac, _extras(out)
        return fun

    def _fixation(self, t, f, stiffness, pretension, fix, z0=None, origin=None):
        """(z (N, 6 + nc): q, lambda, L0; converged; the final kkt evaluation) of the fixation states (at the pairs'
        own fixation angles ``fix``, each with its passive pose's compression direction), from ``z0`` where given, else
        from the state ``origin`` (q, lambda; default the intact rest) with the pretension's slack lengths there."""
        fun, scale = self.fixation_system(t, f, stiffness, pretension, fix), np.append(kkt.residual_scale(5 + self.nc, self.nc), 1.0)
        if z0 is None:
            z0 = self._fixation_guess(self.rest_guess[-1] if origin is None else origin, t, f, stiffness, pretension, fix)
        z, conv, out = kkt.newton(fun, np.array(z0, float), scale)
        return z, conv, self._forces(out, z[:, 5 + self.nc] * stiffness)

    def _template(self, t, f, stiffness, pretension, fix):
        """The batch's fixation states' origin (:meth:`_fixation`): the fixation state of the pair nearest the pairs'
        middle, solved from the intact rest (the others then start near theirs: ~5 evaluations a pair instead of
        ~14); the intact rest where there is one pair or that one fails.  Made once for the batch, before its chunks,
        so that a pair's numbers do not depend on the chunk it is solved in."""
        if len(t) < 2:
            return None
        mid = int(np.argmin(np.sum((t - np.median(t, axis=0)) ** 2 + (f - np.median(f, axis=0)) ** 2, axis=1)))
        one = slice(mid, mid + 1)
        sub = Fixations(*(x[one] for x in (fix.theta, fix.comp_dir, fix.passive_p, fix.coordinates)))
        zt, ct, _ = self._fixation(t[one], f[one], stiffness[one], pretension[one], sub)
        return zt[0, :5 + self.nc] if ct[0] else None

    def _fixation_guess(self, state, t, f, stiffness, pretension, fix):
        """The fixation states' guess from a state (q, lambda) of the knee: that state, L0 that makes the graft's force
        the pretension there."""
        guess = np.broadcast_to(state, (len(t), 5 + self.nc))
        r = kkt.Rotations.of(fix.theta[:1], guess[:1, :5], self.knee.reference_flexion).r[0]
        lengths = np.linalg.norm(f - guess[:, 2:5] - t @ r.T, axis=1)
        l0 = np.array([slack_from_tension(L, T, s) if T > 0 else L for L, T, s in zip(lengths, pretension, stiffness)])
        return np.hstack([guess, l0[:, None]])

    def _forces(self, out, kg):
        """The Newton's final extras with the fibres' forces (its kkt evaluations leave them: ``forces`` False), the
        graft's (its k = stiffness x slack length ``kg``) first."""
        return {**out, **kkt.fibre_outputs(self.fixed, kkt.Extra(None, None, None, kg), out["lengths"])}

    def state_system(self, ang, t, f, l0, kg, load, direction, planes=None):
        """fun(z, idx) -> (r, J, extras) of the states z = (q, lambda) at the grid angles ``ang`` (one per row) with a
        graft (rows of t, f, its slack length l0 and k = stiffness x l0) under the dead ``load`` (a scalar or one per
        row) along ``direction``; the planes of the paths over ellipsoids carried from a row's evaluation to its next
        (:mod:`planner.model.planes`, CARRY_PLANES), from ``planes`` (a :class:`Planes`, its rows') where given."""
        theta, c = self.flexion[ang], self.comp_dir[ang]
        loads = np.broadcast_to(np.asarray(load, float), (len(ang),))
        el = self.fixed.ellipsoids
        memo = None if not CARRY_PLANES or el is None else Planes(len(ang), len(el.slack)) if planes is None else planes

        def fun(z, idx):
            out = kkt.kkt(self.fixed, theta[idx], z[:, :5], z[:, 5:], loads[idx], direction[idx], c[idx],
                          kkt.Extra(f[idx], t[idx], l0[idx], kg[idx]), slack_bounds=SLACK_BOUNDS, forces=False,
                          planes=None if memo is None else memo.rows(idx))
            return out["r"], out["J"], _extras(out)
        fun.planes = memo
        return fun

    def _states(self, z0, ang, t, f, l0, kg, load, direction, planes=None):
        """(z, converged, final kkt evaluation) of the states at the grid angles ``ang`` (with their planes at the last
        evaluation, :meth:`Planes.kept`, where carried; from ``planes`` where given)."""
        system = self.state_system(ang, t, f, l0, kg, load, direction, planes)
        z, conv, out = kkt.newton(system, z0, kkt.residual_scale(5 + self.nc, self.nc))
        return z, conv, {**self._forces(out, kg), **({} if system.planes is None else system.planes.kept())}

    def _codes(self, z, conv, out, passive_p=None) -> np.ndarray:
        """Reason codes of the states (0 = ok); with passive_p also the drawer's 'held at rest' test."""
        lam = z[:, 5:5 + self.nc]
        code = np.where(conv, 0, 1)
        code = np.where((code == 0) & np.any(lam < LAMBDA_TOL, axis=1), 2, code)
        finite = code == 0
        eig = np.full(len(z), np.inf)
        if np.any(finite):
            eig[finite] = kkt.reduced_min_eigenvalues(out["hessian"][finite], out["gap_jacobian"][finite])
        code = np.where((code == 0) & ~(eig > 0.0), 3, code)
        if passive_p is not None:
            loose = (np.linalg.norm(z[:, 2:5] - passive_p, axis=1) > GRAFT_HOLD_DISTANCE) | \
                ~held(out["fibre_forces"], lam, eig, GRAFT_HOLD_DISTANCE)
            code = np.where((code == 0) & loose, 4, code)
        return code

    def _march_order(self):
        """(angle index, parent) in the order the grid is solved: outwards from the fixation angle, each
        angle from the nearest one already solved, or from the fixation state (parent -1) where that is nearer (a tie
        goes to the solved angle: its loaded state also guesses the graft's effect on the load's)."""
        order, done = np.argsort(np.abs(self.flexion - self.fixation), kind="stable"), []
        out = []
        for j in order:
            near = min(done, key=lambda i: abs(self.flexion[i] - self.flexion[j]), default=None)
            use = near is not None and abs(self.flexion[near] - self.flexion[j]) <= abs(self.fixation - self.flexion[j])
            out.append((int(j), int(near) if use else -1))
            done.append(j)
        return out

    def _levels(self):
        """The march in levels (lists of (angle, parent) in march order): every parent is solved in an earlier
        level, so a level's angles are solved together, in one Newton (the rows are independent systems)."""
        depth, levels = {-1: -1}, {}
        for j, parent in self._march_order():
            depth[j] = depth[parent] + 1
            levels.setdefault(depth[j], []).append((j, parent))
        return [levels[d] for d in sorted(levels)]

    def warm(self, t, f):
        """Make every compiled kernel a chunk may call (one state of each stage with the graft (t, f) (1, 3) each, and
        the late kernel), so that forked workers inherit them rather than each make its own."""
        from ..model.ellipsoid_kernels import late_kernel

        z, extra = self.rest_guess[-1:], kkt.Extra(f, t, np.ones(1), np.ones(1))
        for load in (0.0, self.load):
            kkt.kkt(self.fixed, [self.fixation], z[:, :5], z[:, 5:], load, self.comp_dir[-1:], self.comp_dir[-1:], extra,
                    slack_bounds=SLACK_BOUNDS)
        if self.fixed.ellipsoids is not None:
            late_kernel()

    def fixations(self, offsets):
        """The pairs' fixation angles (the batch's plus ``offsets`` [rad], small: the guesses stay the batch's) with
        their passive poses' compression directions, positions and coordinates."""
        theta = self.fixation + offsets
        if not np.any(offsets):
            n = len(offsets)
            return Fixations(theta, np.broadcast_to(self.comp_dir[-1], (n, 3)), np.broadcast_to(self.passive_p[-1], (n, 3)),
                              np.broadcast_to(self.fix_coordinates, (n, 5)))
        values, inverse = np.unique(theta, return_inverse=True)
        poses = self.motion.poses(values)
        ref = self._intact_rest(values) if self.intact_reference else np.array([p.p for p in poses])
        return Fixations(theta, np.array([p.R[:, 1] for p in poses])[inverse], ref[inverse],
                          np.array([p.coordinates for p in poses])[inverse])

    def _intact_rest(self, theta) -> np.ndarray:
        """The intact knee's rest positions (k, 3) at the angles [rad]: its unloaded states by the batch's Newton (the
        kkt equations of every fibre, contacts closed: the drawer's states where they are closed, tested equal), each
        from the intact rest known at the nearest angle (the grid's, the fixation's, those found before), a new angle
        with its neighbours at +-REFERENCE_STEP (the linearised search's derivative of the reference) in the same
        Newton; remembered (the optimiser's fixation angles come back).  A named failure where the intact knee has no
        stable rest with both contacts closed there."""
        memo = self._rest_memo
        keys = [round(float(x), 12) for x in theta]
        new = sorted({k for k in keys if k not in memo})
        if new:
            new = np.array(sorted({round(k + d, 12) for k in new for d in (-REFERENCE_STEP, 0.0, REFERENCE_STEP)} - set(memo)))
            known = np.concatenate([self.flexion, [self.fixation], list(memo)])
            guess = np.vstack([self.rest_guess] + [memo[k] for k in memo])[np.argmin(np.abs(known[None] - new[:, None]), axis=1)]
            if self._intact_fixed is None:  # the intact knee's fibres as the kkt equations stack them
                self._intact_fixed = kkt.Fixed.of(self.knee, self.knee.fibres)
            fixed = self._intact_fixed
            comp = np.array([p.R[:, 1] for p in self.motion.poses(new)])

            def fun(z, idx):
                out = kkt.kkt(fixed, new[idx], z[:, :5], z[:, 5:], 0.0, np.zeros((len(idx), 3)), comp[idx],
                              slack_bounds=SLACK_BOUNDS, forces=False)
                return out["r"], out["J"], _extras(out)
            z, conv, out = kkt.newton(fun, guess, kkt.residual_scale(5 + self.nc, self.nc))
            code = self._codes(z, conv, out)
            for k, zk, c in zip(new, z, code):
                if c:
                    raise CompliantGraftError(f"the intact compliant knee, the rest reference, has no unloaded state at "
                                              f"{np.degrees(k):g} deg ({REASONS[c]})")
                memo[float(k)] = zk
        return np.array([memo[k][2:5] for k in keys])

    def _chunk(self, t, f, stiffness, pretension, fix, guesses=None, origin=None):
        """One chunk of pairs, their fixations ``fix`` (:meth:`fixations`, made beforehand: the chunks may run in
        workers and the intact rest's memo is the batch's), from the batch's ``guesses`` or fixation ``origin``."""
        n_pairs, n, nz = len(t), len(self.flexion), 5 + self.nc
        force, att = np.full((n_pairs, n), np.nan), np.full((n_pairs, n), np.nan)
        zf, conv, out_f = self._fixation(t, f, stiffness, pretension, fix, None if guesses is None else guesses[:, :nz + 1],
                                         origin)
        l0 = zf[:, nz]
        code = self._codes(zf, conv, out_f, fix.passive_p)
        code = np.where((code == 0) & ~(l0 > 0), 5, code)
        z_rest, z_load = np.full((n + 1, n_pairs, nz), np.nan), np.full((n + 1, n_pairs, nz), np.nan)
        z_rest[-1] = zf[:, :nz]  # index -1: the fixation state
        if guesses is not None:
            self._from_guesses(guesses, t, f, l0, stiffness * l0, code, z_rest, z_load, force, att)
            return self._assembled(zf, fix, z_rest, z_load, force, att, l0, out_f, code)
        march(self, t, f, l0, stiffness * l0, code, z_rest, z_load, force, att)
        return self._assembled(zf, fix, z_rest, z_load, force, att, l0, out_f, code)

    def _from_guesses(self, guesses, t, f, l0, kg, code, z_rest, z_load, force, att):
        """Every grid angle's unloaded, then loaded states in one Newton each, from ``guesses`` (the states' layout):
        no march; the pairs' codes updated in place (a pair whose Newton fails from its guesses is marked, for the
        caller to solve again by the march)."""
        n, nz = len(self.flexion), 5 + self.nc
        alive = np.flatnonzero(code == 0)
        if not len(alive):
            return
        g = guesses[:, 11 + self.nc:].reshape(len(guesses), n, 2, nz)
        js, rows = np.tile(np.arange(n), len(alive)), np.repeat(alive, n)
        args = (js, t[rows], f[rows], l0[rows], kg[rows])
        z0, c0, o0 = self._states(g[rows, js, 0], *args, 0.0, np.zeros((len(js), 3)))
        d = o0["R"][:, :, 0]
        z1, c1, o1 = self._states(g[rows, js, 1], *args, self.load, d)
        c = self._codes(z0, c0, o0, self.passive_p[js])
        c = np.where(c > 0, c, self._codes(z1, c1, o1))
        z_rest[js, rows], z_load[js, rows] = z0[:, :nz], z1[:, :nz]
        force[rows, js] = o1["fibre_forces"][:, 0]
        att[rows, js] = np.einsum("mi,mi->m", d, o1["load_point"] - o0["load_point"])
        code[alive] = np.max(c.reshape(len(alive), n), axis=1)

    def _assembled(self, zf, fix, z_rest, z_load, force, att, l0, out_f, code):
        n, n_pairs = len(self.flexion), len(zf)
        ok = code == 0
        force[~ok], att[~ok] = np.nan, np.nan
        per_angle = np.concatenate([z_rest[:n], z_load[:n]], axis=2).transpose(1, 0, 2).reshape(n_pairs, -1)
        states = np.hstack([zf, fix.coordinates, per_angle])
        return force, att, l0, out_f["extra_length"], ok, code, states

    def solve(self, t, f, stiffness, pretension, fixation_offsets=0.0, guesses=None, again=True) -> CompliantBatchResult:
        """Graft force and ATT of the pairs t (N, 3, tibia frame), f (N, 3, femur frame) [m] for a graft
        of ``stiffness`` [N/m] fixed with ``pretension`` [N] (scalars or one per pair), at the batch's fixation angle
        plus ``fixation_offsets`` [rad] (one per pair or a scalar; small: a derivative's steps, the guesses are the
        batch's).  With ``guesses`` (N, states: a nearby solution's states, moved along their linearisation, say) every
        angle is solved at once from them; a pair that fails so is solved again by the march, from the intact knee (with
        ``again`` False it is left failed, for a caller that solves it again itself)."""
        t, f = np.atleast_2d(np.asarray(t, float)), np.atleast_2d(np.asarray(f, float))
        stiffness = np.broadcast_to(np.asarray(stiffness, float), (len(t),))
        pretension = np.broadcast_to(np.asarray(pretension, float), (len(t),))
        offsets = np.broadcast_to(np.asarray(fixation_offsets, float), (len(t),))
        fix = self.fixations(offsets)
        cuts = chunk_bounds(len(t))
        origin = self._template(t, f, stiffness, pretension, fix) if guesses is None else None

        def chunk(i):
            part = slice(cuts[i], cuts[i + 1])
            return self._chunk(t[part], f[part], stiffness[part], pretension[part], Fixations(*(
                x[part] for x in (fix.theta, fix.comp_dir, fix.passive_p, fix.coordinates))),
                None if guesses is None else guesses[part], origin)
        if len(cuts) > 2 and workers.available():
            self.warm(t[:1], f[:1])  # the kernels made here: the forked workers share them
        parts = workers.share(chunk, len(cuts) - 1, row_kernels.THREADS)
        force, att, l0, lfix, ok, code, states = (np.concatenate(x) for x in zip(*parts))
        if guesses is not None and again and not np.all(ok):  # those pairs again by the march, from the intact knee
            bad = np.flatnonzero(~ok)
            redo = self.solve(t[bad], f[bad], stiffness[bad], pretension[bad], offsets[bad])
            for mine, field in zip((force, att, l0, lfix, ok, code, states), fields(CompliantBatchResult)):
                mine[bad] = getattr(redo, field.name)
        return CompliantBatchResult(force, att, l0, lfix, ok, code, states)
