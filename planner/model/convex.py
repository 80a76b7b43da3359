"""Convex sub-problems for statically indeterminate networks (cvxpy + Clarabel).

When the ACL is two bundles (AM and PL), or the graft is double-bundle, Davies' method
leaves more than one primary variable: the cut-set law fixes the actions only up to its
null space.  The remaining freedom is chosen by minimum elastic energy,

    minimise  sum_i f_i^2 / k_i
    s.t.      A_N Psi = 0            (cut-set law, redundant rows removed by SVD)
              Psi_Fx = Fx            (the applied drawer force)
              f = E Psi              (element forces from the action magnitudes)
              f_i >= 0               ligaments in tension, contacts in compression,

a convex QP over all action magnitudes Psi.  The problem is built once as a parametrised
cvxpy problem (A_N and E are Parameters) and re-solved at every pose with Clarabel.
Infeasibility means the rigid model cannot carry the load with those signs; it is reported
as such, never replaced by a number.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from anatomy import Ligament

from .mechanism import LOAD_FORCE, DrawerLoad, knee_network
from .statics import numerical_rank


@dataclass
class IndeterminateResult:
    status: str  # cvxpy status: "optimal", "infeasible", ...
    forces: np.ndarray | None  # (n_elements,) [N], None unless solved
    moment: float | None
    energy: float | None
    n_primary: int  # C - rank(A_N): primaries the cut-set law leaves (1 = determinate)
    residual: float | None  # max |A_N Psi| at the solution

    @property
    def feasible(self) -> bool:
        return self.status in ("optimal", "optimal_inaccurate")


class MinimumEnergyStatics:
    """Minimum-energy force distribution over a fixed list of elements, pose by pose."""

    def __init__(self, knee, elements, stiffness, load: DrawerLoad = DrawerLoad(), pose=None, sign_constraints=True):
        self.knee = knee
        self.elements = tuple(elements)
        self.names = tuple(e.name for e in self.elements)
        self.load = load
        self.is_ligament = np.array([isinstance(e, Ligament) for e in self.elements])
        k = np.array([float(stiffness[n]) for n in self.names])
        if np.any(k <= 0):
            raise ValueError("stiffnesses must be positive")
        from .kinematics import KneeMotion

        pose = pose or KneeMotion(knee).pose(knee.reference_flexion)
        net = knee_network(knee, pose, load, elements=self.elements)
        a_n = net.network.unit_action_matrix()
        self.rank, _ = numerical_rank(a_n)
        self.cols = a_n.shape[1]
        self.n_primary = self.cols - self.rank
        self.col_fx = net.network.column(LOAD_FORCE)
        self.col_mz = net.network.column("Mz")
        self.a_param = cp.Parameter((self.rank, self.cols), name="A_N_reduced")
        self.e_param = cp.Parameter((len(self.elements), self.cols), name="element_extraction")
        psi = cp.Variable(self.cols, name="Psi")
        f = self.e_param @ psi
        cons = [self.a_param @ psi == 0, psi[self.col_fx] == load.force]
        if sign_constraints:
            cons.append(f >= 0)
        self.psi = psi
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(1.0 / np.sqrt(k), f))), cons)
        self.weights = 1.0 / k

    def solve(self, pose) -> IndeterminateResult:
        net = knee_network(self.knee, pose, self.load, elements=self.elements)
        a_n = net.network.unit_action_matrix()
        u, s, vt = np.linalg.svd(a_n, full_matrices=False)
        rank, _ = numerical_rank(a_n)
        if rank != self.rank:
            return IndeterminateResult(f"rank changed ({rank} instead of {self.rank}): singular pose", None, None, None,
                                       self.cols - rank, None)
        self.a_param.value = s[:rank, None] * vt[:rank] / s[0]  # row space of A_N, scaled
        self.e_param.value = net.extraction
        self.problem.solve(solver=cp.CLARABEL)
        status = self.problem.status
        if status not in ("optimal", "optimal_inaccurate"):
            return IndeterminateResult(status, None, None, None, self.n_primary, None)
        psi = np.asarray(self.psi.value)
        forces = self.e_param.value @ psi
        return IndeterminateResult(status, forces, float(psi[self.col_mz]), float(self.problem.value),
                                   self.n_primary, float(np.max(np.abs(a_n @ psi))))
