"""What the batched compliant graft (:mod:`planner.graft.compliant_batch`) returns, and the pairs' fixations it
solves them at."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: why a pair failed (index = reason code; 0 = ok)
REASONS = ("ok", "the equilibrium did not converge", "a contact would open (negative contact force)",
           "an equilibrium is unstable", "the knee is not held at rest", "the slack length is not positive")


@dataclass(frozen=True)
class Fixations:
    """The pairs' fixation angles [rad] and their passive poses' compression directions, positions, coordinates."""

    theta: np.ndarray  # (N,)
    comp_dir: np.ndarray  # (N, 3)
    passive_p: np.ndarray  # (N, 3)
    coordinates: np.ndarray  # (N, 5)


@dataclass(frozen=True)
class CompliantBatchResult:
    graft_force: np.ndarray  # (N, n) [N], NaN where the pair failed
    att: np.ndarray  # (N, n) [m]
    slack_length: np.ndarray  # (N,) [m]
    fixation_length: np.ndarray  # (N,) [m]: the graft's length in the fixation state
    ok: np.ndarray  # (N,) bool
    reason: np.ndarray  # (N,) int, index into REASONS
    states: np.ndarray  # (N, head + per n, compliant_functions.state_sizes): the unknowns of planner.graft.compliant_functions (a guess for its Newton)

    def reasons(self) -> dict:
        """{reason: number of pairs} of the failed pairs."""
        codes, counts = np.unique(self.reason[~self.ok], return_counts=True)
        return {REASONS[c]: int(k) for c, k in zip(codes, counts)}
