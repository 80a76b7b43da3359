"""The planes of the paths over ellipsoids carried through a batched Newton (:func:`planner.model.batch_newton.newton`),
from one evaluation of a state to the next.

A path over an ellipsoid lies in the plane of least length among those through its ends (angle psi,
:mod:`planner.model.ellipsoid_wrap`).  Made afresh at every evaluation, the plane costs the wrapped kernel its
unrolled Newton steps from a guess, more than half its time.  A Newton's states move less and less from one
evaluation to the next, and the plane with them: each evaluation leaves, per crossing path, the plane after one
more exact Newton step on it and the plane's derivative in the state s (the flexion's angle and q; the implicit
function theorem, from the derivatives the kernel computes anyway), and the next evaluation of that state starts from
that plane moved by the derivative times the state's move.  Its error there is of second order in the move.  A march
state's first evaluation starts from its parent angle's planes so moved, a loaded state's from its unloaded one's
(:mod:`planner.graft.batch_march`).

A path's derivatives at a plane off the settled one by dpsi are off by O(dpsi^2) (gradient) and O(dpsi) (Hessian),
its length by exactly what the plane's next Newton step would shorten it by, the excess.  An evaluation whose
carried paths all have an excess of at most CARRIED_SETTLED is as exact as one from the wrapped kernel's settled
planes; a carried path whose excess is at most LOOSE makes its state's evaluation "unsettled": good enough to step
from, never a converged state (the Newton evaluates such a state again, its planes one step further); a carried path
whose excess is larger is made afresh by the wrapped kernel."""

from __future__ import annotations

import numpy as np

from .helpers import plane_leave, plane_starts

#: a carried plane whose path the next Newton step would shorten by more than this [m] is made afresh
LOOSE = 1e-6
#: a carried plane whose path its next Newton step would shorten by at most this [m] is settled: the length is off
#: by that much (a strand's force by ~1e-10 N at lenhart2015's stiffest, 1e-3 of the Newton's tolerance), the
#: gradient by the square of the plane's offset.  (The wrapped kernel's TERMS_SETTLED, 1e-18 m, is the excess of
#: its last central-difference step, whose own plane lies up to ~1e-7 rad off the exact one, ~4e-17 m of excess in the
#: exact step's measure: where a path barely wraps, the length is flat in the plane and the exact steps converge
#: only linearly, from ~1e-15 m.)
CARRIED_SETTLED = 1e-15


class Planes:
    """The carried planes of a Newton's M states (rows, the Newton's ``idx``) and nw paths over ellipsoids: unknown
    (NaN) until a state's path has crossed its ellipsoid at an evaluation, and again where it did not at the last.
    Each with its derivative in the state s = (-(theta - theta_ref), beta, gamma, p) and that s."""

    def __init__(self, m: int, nw: int):
        self.psi = np.full((m, nw), np.nan)
        self.moves = np.zeros((m, nw, 6))  # dpsi/ds at the last evaluation
        self.s = np.zeros((m, 6))  # the state there

    @classmethod
    def seeded(cls, psi, moves, s) -> "Planes":
        """Planes carried in from other states' Newtons (a march's parent angle, a loaded state's unloaded one): their
        :meth:`kept` arrays, moved to the new states by their derivatives at the first evaluation."""
        out = cls.__new__(cls)  # (C-contiguous copies: PlaneRows writes through flat views of them)
        out.psi, out.moves, out.s = (np.array(x, dtype=float, order="C") for x in (psi, moves, s))
        return out

    def kept(self) -> dict:
        """The planes as arrays by state (the batch's per-state outputs: "planes_psi", "planes_moves", "planes_s")."""
        return {"planes_psi": self.psi, "planes_moves": self.moves, "planes_s": self.s}

    def rows(self, idx) -> "PlaneRows":
        """The planes of the states ``idx``, the rows of one evaluation (the Newton's ``fun(z, idx)``)."""
        return PlaneRows(self, np.asarray(idx))


class PlaneRows:
    """One evaluation's view of :class:`Planes`: starts of its crossing paths, what it leaves, its unsettled states."""

    def __init__(self, planes: Planes, idx):
        self.planes, self.idx = planes, idx
        self.unsettled = np.zeros(len(idx), bool)

    def starts(self, s_idx, w, s) -> np.ndarray:
        """The start planes of the crossing cells (the evaluation's states ``s_idx``, strands ``w``) at the states
        s (M, 6): the carried plane moved by its derivative; NaN where none is carried."""
        pl = self.planes
        return plane_starts(s_idx, w, self.idx, s, pl.s, pl.psi, pl.moves)

    def leave(self, s_idx, w, psi, moves, s) -> None:
        """Keep the evaluation's planes (psi (n,), moves (6, n) of the crossing cells) for the states' next
        evaluation; the paths that did not cross forget theirs."""
        pl, rows = self.planes, self.idx
        pl.psi[rows] = np.nan
        plane_leave(s_idx, w, rows, psi, moves, pl.psi, pl.moves)
        pl.s[rows] = s
