"""Statics by Davies' method on a general coupling network.

A network is a set of bodies and couplings.  Each coupling joins a tail body to a head body
and carries ``c`` action unknowns, each with a unit wrench (the action of the tail on the
head per unit magnitude), expressed in one common frame.  With a fundamental cut-set matrix
Q (k x e) of the coupling graph G_C, expanded to the action graph G_A (k x C), the unit
network action matrix is

    A_N[6i:6i+6, j] = Q_A[i, j] * $_j        (lambda k x C, lambda = 6)

and the cut-set law A_N Psi = 0 says that every cut of the network is in equilibrium.
Choosing C - rank(A_N) primary variables Psi_P (known actions), the secondary ones follow
from  A_NS Psi_S = -A_NP Psi_P,  solved by column-pivoted QR (A_NS has full column rank but
redundant rows, one per idle freedom).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from anatomy import AclplanError

from .graph import CouplingGraph, expand_to_actions

LAMBDA = 6
#: relative singular-value threshold for numerical rank
RANK_RTOL = 1e-10


class StaticsError(AclplanError):
    pass


@dataclass(frozen=True)
class Coupling:
    name: str
    tail: int
    head: int
    wrenches: np.ndarray  # (6, c): unit action wrenches of tail on head, common frame
    kind: str = "spherical"

    @property
    def n_actions(self) -> int:
        return self.wrenches.shape[1]

    def freedom_twists(self) -> np.ndarray:
        """(6, 6 - c) unit twists of the relative motions the coupling allows (reciprocal to its wrenches)."""
        _, sv, vt = np.linalg.svd(self.wrenches.T)
        rank = int(np.sum(sv > RANK_RTOL * sv[0])) if sv.size and sv[0] > 0 else 0
        return vt[rank:].T


@lru_cache(maxsize=64)
def _cutset(graph: CouplingGraph, tree) -> np.ndarray:
    """Cut-set matrix of a graph, computed once per topology (read-only)."""
    q = graph.cutset_matrix(tree)
    q.setflags(write=False)
    return q


def numerical_rank(a: np.ndarray) -> tuple[int, np.ndarray]:
    s = np.linalg.svd(a, compute_uv=False)
    if s.size == 0 or s[0] == 0.0:
        return 0, s
    return int(np.sum(s > RANK_RTOL * s[0])), s


@dataclass(frozen=True)
class CouplingNetwork:
    bodies: tuple[str, ...]
    couplings: tuple[Coupling, ...]

    @property
    def graph(self) -> CouplingGraph:
        return CouplingGraph(len(self.bodies), tuple((c.tail, c.head) for c in self.couplings))

    @property
    def action_counts(self) -> list[int]:
        return [c.n_actions for c in self.couplings]

    @property
    def action_labels(self) -> list[str]:
        return [f"{c.name}[{j}]" if c.n_actions > 1 else c.name
                for c in self.couplings for j in range(c.n_actions)]

    def column(self, coupling_name: str, component: int = 0) -> int:
        start = 0
        for c in self.couplings:
            if c.name == coupling_name:
                if not 0 <= component < c.n_actions:
                    raise StaticsError(f"coupling '{coupling_name}' has no action {component}")
                return start + component
            start += c.n_actions
        raise StaticsError(f"no coupling named '{coupling_name}'")

    def coupling(self, name: str) -> Coupling:
        for c in self.couplings:
            if c.name == name:
                return c
        raise StaticsError(f"no coupling named '{name}'")

    def columns(self, coupling_name: str) -> slice:
        first = self.column(coupling_name, 0)
        return slice(first, first + next(c.n_actions for c in self.couplings if c.name == coupling_name))

    def unit_action_matrix(self, tree=None) -> np.ndarray:
        """A_N (lambda k x C) from the fundamental cut-set matrix of a spanning tree."""
        q = _cutset(self.graph, None if tree is None else tuple(tree))
        q_a, _ = expand_to_actions(q, self.action_counts)
        wrenches = np.hstack([c.wrenches for c in self.couplings])  # (6, C)
        # block (i, j) = Q_A[i, j] * $_j
        return (q_a[:, None, :] * wrenches[None, :, :]).reshape(LAMBDA * q.shape[0], -1)

    def unit_motion_matrix(self, tree=None) -> np.ndarray:
        """M_N (lambda l x F) from the fundamental circuit matrix (the motion-side dual)."""
        b = self.graph.circuit_matrix(tree)
        twists = [c.freedom_twists() for c in self.couplings]
        b_m, _ = expand_to_actions(b, [t.shape[1] for t in twists])
        t_all = np.hstack(twists)
        return (b_m[:, None, :] * t_all[None, :, :]).reshape(LAMBDA * b.shape[0], -1)

    def mobility(self) -> int:
        """Gross mobility M = F - rank(M_N) (idle freedoms included)."""
        m_n = self.unit_motion_matrix()
        return m_n.shape[1] - numerical_rank(m_n)[0]

    def body_residuals(self, psi: np.ndarray) -> np.ndarray:
        """Net wrench on every body (n, 6) for action magnitudes psi."""
        out = np.zeros((len(self.bodies), 6))
        start = 0
        for c in self.couplings:
            w = c.wrenches @ psi[start:start + c.n_actions]
            out[c.head] += w
            out[c.tail] -= w
            start += c.n_actions
        return out


@dataclass(frozen=True)
class DaviesSolution:
    psi: np.ndarray  # (C,) magnitudes of every action
    rows: int
    cols: int
    rank: int
    primary: tuple[int, ...]  # column indices of the primary variables
    primary_labels: tuple[str, ...]
    residual: float  # max |A_N psi| (moment rows in N m, force rows in N)
    null_space: np.ndarray  # (C, C - rank): A_N null space basis


def choose_primaries(a_n: np.ndarray, preferred=(), rank: int | None = None) -> list[int]:
    """Primary variables: the preferred columns first, then the columns column-pivoted QR leaves out."""
    rank = numerical_rank(a_n)[0] if rank is None else rank
    n_primary = a_n.shape[1] - rank
    chosen = list(preferred)
    if len(chosen) > n_primary:
        raise StaticsError(f"{len(chosen)} primary variables given but the network admits {n_primary}")
    rest = [j for j in range(a_n.shape[1]) if j not in chosen]
    if len(chosen) == n_primary:  # only the independence of the rest to check
        if rank and numerical_rank(a_n[:, rest])[0] < rank:
            raise StaticsError("the chosen primary variables are not independent: the secondary ones are not determined")
        return chosen
    import scipy.linalg

    # pivot order puts the most independent columns first; the tail becomes primary
    _, r, piv = scipy.linalg.qr(a_n[:, rest], pivoting=True, mode="economic")
    diag = np.abs(np.diag(r))
    if rank and (len(diag) < rank or diag[rank - 1] <= RANK_RTOL * diag[0]):
        raise StaticsError("the chosen primary variables are not independent: the secondary ones are not determined")
    chosen += sorted(rest[j] for j in piv[rank:])
    return chosen


def solve_davies(network: CouplingNetwork, primary_values: dict[int, float], tree=None,
                 a_n: np.ndarray | None = None) -> DaviesSolution:
    """Secondary variables from the primary ones: Psi_S = -A_NS^+ A_NP Psi_P.

    ``primary_values`` maps action columns to known magnitudes; it must hold exactly
    C - rank(A_N) independent columns (otherwise the statics are indeterminate: use
    :mod:`planner.model.convex`, which works on the returned null space).
    """
    a_n = network.unit_action_matrix(tree) if a_n is None else a_n
    rows, cols = a_n.shape
    _, s, vt = np.linalg.svd(a_n)
    rank = int(np.sum(s > RANK_RTOL * s[0])) if s.size and s[0] > 0 else 0
    primary = choose_primaries(a_n, list(primary_values), rank)
    if len(primary) != len(primary_values):
        missing = [network.action_labels[j] for j in primary if j not in primary_values]
        raise StaticsError(f"statics indeterminate: {cols - rank} primary variables needed, "
                           f"values missing for {', '.join(missing)}")
    psi = solve_secondary(a_n[None], primary, np.array([[primary_values[j] for j in primary]]))[0]
    return DaviesSolution(psi, rows, cols, rank, tuple(primary),
                          tuple(network.action_labels[j] for j in primary),
                          float(np.max(np.abs(a_n @ psi))), vt[rank:].T.copy())


def solve_secondary(a_n: np.ndarray, primary, values: np.ndarray) -> np.ndarray:
    """Davies' solution for a stack of networks of one topology: A_N (m, rows, C), the primary
    columns and their values (m, len(primary)) -> Psi (m, C).

    A_NS has full column rank (checked by the caller's choice of primaries) but redundant
    rows, one per idle freedom: its QR factorisation gives the exact solution of the
    consistent system."""
    cols = a_n.shape[2]
    secondary = [j for j in range(cols) if j not in primary]
    rhs = -np.einsum("mij,mj->mi", a_n[:, :, primary], values)
    q, r = np.linalg.qr(a_n[:, :, secondary])
    z = np.linalg.solve(r, np.einsum("mij,mi->mj", q, rhs)[..., None])[..., 0]
    psi = np.zeros((a_n.shape[0], cols))
    psi[:, primary] = values
    psi[:, secondary] = z
    return psi


def batch_rank(a_n: np.ndarray) -> np.ndarray:
    """Numerical rank of each matrix of a stack (m, rows, C)."""
    s = np.linalg.svd(a_n, compute_uv=False)
    return np.sum(s > RANK_RTOL * s[:, :1], axis=1)
