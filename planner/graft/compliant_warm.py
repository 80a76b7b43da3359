"""The compliant graft Function warm-started from its own last solution (for IPOPT).

:func:`planner.graft.compliant_functions.build` gives the graft's forces and ATTs as one Newton
rootfinder over every state, started from a guess that is an input.  Inside one IPOPT run the guess
is the batch's states at the start point, and IPOPT's trial points wander millimetres from it: a
Newton from that far away fails (IPOPT then backtracks, each failure costing the rootfinder's full
iteration limit) or converges slowly.  :class:`WarmGraft` wraps the same Function and starts each
evaluation from the converged states of the nearest point it has solved (a point IPOPT comes back to
starts from its own states, so it is solved again), then from the last converged states, then from the
given guess: successive IPOPT points, which lie close together, converge in a few Newton steps.
Measured on the compliant demo: the whole plan 10.6 s -> 6.8-7.4 s (``studies.benchmark_plan``).

The result does not depend on the start where the equilibrium is unique (the rootfinder's ``ok``
and the plan's check by the exact path still apply); the derivatives are those of the wrapped Function
(the implicit function theorem through the rootfinder), evaluated at the converged states; the guess
input has zero derivative.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

#: inputs of the graft Function: the two insertions, pretension, fixation, stiffness, guess
_N_IN = 6
#: converged points remembered per IPOPT run (each a start for later evaluations)
HISTORY = 32


class WarmGraft(ca.Callback):
    """(tibial[3], femoral[3], pretension, fixation, stiffness, guess) -> (graft_force[1xn], att[1xn]): inf where
    the Newton fails from every start (its reverse sweep: NaN, which stops IPOPT as a failure)."""

    def __init__(self, name, fn, n):
        ca.Callback.__init__(self)
        self.fn, self.n, self.warm, self.history = fn, n, None, []
        self.ns = fn.size1_in(5)
        ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(5)]
        guess = ca.MX.sym("guess", self.ns)
        out = fn(*ins, guess)
        # one reverse sweep of the wrapped Function (the IFT through the rootfinder): seeds of force and ATT -> the
        # sensitivities of the five inputs, and whether the Newton converged from the given start (and its states)
        seeds = [ca.MX.sym("seed_force", 1, n), ca.MX.sym("seed_att", 1, n)]
        sens = ca.reverse([out[0], out[1]], ins, [seeds])[0]
        self.rev_fn = ca.Function("rev_" + name, ins + [guess] + seeds, list(sens) + [out[2], out[3]])
        self._revs = []  # the reverse callbacks must outlive the Functions that call them
        self.construct(name, {})

    def get_n_in(self):
        return _N_IN

    def get_n_out(self):
        return 2

    def get_name_in(self, i):
        return self.fn.name_in(i)

    def get_name_out(self, i):
        return ("graft_force", "att")[i]

    def get_sparsity_in(self, i):
        return self.fn.sparsity_in(i)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.n)

    def reset(self):
        """Forget the warm starts (a new IPOPT run from a new point): the next evaluation starts from its guess."""
        self.warm, self.history = None, []

    def _starts(self, arg):
        """Where the Newton starts, in order: the converged states of the nearest point already solved (the point
        itself when IPOPT comes back to it, so that a point once solved is solved again), the last converged states,
        the given guess."""
        key = self._key(arg)
        out = []
        if self.history:
            d = [float(np.max(np.abs(k - key))) for k, _ in self.history]
            out.append(self.history[int(np.argmin(d))][1])
        if self.warm is not None and not any(o is self.warm for o in out):
            out.append(self.warm)
        return out + [np.asarray(arg[5]).ravel()]

    @staticmethod
    def _key(arg):
        """The point, scaled for a distance: insertions in mm, pretension in 10 N, fixation in 5 deg."""
        t, f, pretension, fixation, _ = (np.asarray(a, float).ravel() for a in arg[:5])
        return np.concatenate([t * 1e3, f * 1e3, pretension / 10.0, np.degrees(fixation) / 5.0])

    def _remember(self, arg, states):
        self.warm = np.asarray(states).ravel()
        self.history = (self.history + [(self._key(arg), self.warm)])[-HISTORY:]

    def _solve(self, arg):
        """(force, att, converged) from the first start that converges."""
        for g in self._starts(arg):
            force, att, ok, states = self.fn(*arg[:5], g)
            if float(ok) > 0.5:
                self._remember(arg, states)
                return force, att, True
        return force, att, False

    def eval(self, arg):
        force, att, ok = self._solve(arg)
        return [force, att] if ok else [ca.DM.inf(1, self.n), ca.DM.inf(1, self.n)]

    def reverse_at(self, arg, seed_force, seed_att):
        """The five inputs' sensitivities to the seeds at arg, from the warm states (NaN if the Newton fails)."""
        for g in self._starts(arg):
            out = self.rev_fn(*arg[:5], g, seed_force, seed_att)
            if float(out[5]) > 0.5:
                self._remember(arg, out[6])
                return out[:5]
        return [ca.DM.nan(*self.fn.sparsity_in(i).shape) for i in range(5)]

    def has_reverse(self, nadj):
        return True

    def get_reverse(self, nadj, name, inames, onames, opts):
        """inames: the six inputs, the two nominal outputs, the two seeds (nadj columns each); onames: the six
        sensitivities (nadj columns each; the guess's are zero)."""
        rev = _ReverseCallback(name + "_sweeps", self, nadj)
        self._revs.append(rev)
        ins = [ca.MX.sym(inames[i], self.sparsity_in(i)) for i in range(_N_IN)]
        nom = [ca.MX.sym(inames[_N_IN + i], self.sparsity_out(i)) for i in range(2)]
        seeds = [ca.MX.sym(inames[_N_IN + 2 + i], 1, self.n * nadj) for i in range(2)]
        sens = rev(*ins, *seeds)
        return ca.Function(name, ins + nom + seeds, list(sens) + [ca.MX(self.ns, nadj)], inames, onames, opts)


class _ReverseCallback(ca.Callback):
    """nadj reverse sweeps of a :class:`WarmGraft` at its warm states."""

    def __init__(self, name, parent: WarmGraft, nadj: int):
        ca.Callback.__init__(self)
        self.parent, self.nadj = parent, nadj
        self.construct(name, {})

    def get_n_in(self):
        return _N_IN + 2

    def get_n_out(self):
        return 5

    def get_sparsity_in(self, i):
        return self.parent.sparsity_in(i) if i < _N_IN else ca.Sparsity.dense(1, self.parent.n * self.nadj)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.fn.size1_in(i), self.nadj)

    def eval(self, arg):
        n = self.parent.n
        cols = [self.parent.reverse_at(arg[:_N_IN], arg[_N_IN][:, j * n:(j + 1) * n], arg[_N_IN + 1][:, j * n:(j + 1) * n])
                for j in range(self.nadj)]
        return [ca.horzcat(*[c[i] for c in cols]) for i in range(5)]
