"""Coupling graph G_C, action graph G_A and their fundamental cut-set / circuit matrices.

Integers only, no geometry.  Nodes are bodies, directed edges are couplings; an edge
``(tail, head)`` carries the actions that the tail body exerts on the head body.  In the
action graph G_A every coupling edge is replaced by one parallel edge per action unknown.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from anatomy import AclplanError


class GraphError(AclplanError):
    pass


@dataclass(frozen=True)
class CouplingGraph:
    n_nodes: int
    edges: tuple[tuple[int, int], ...]  # (tail, head)

    def __post_init__(self):
        for e, (a, b) in enumerate(self.edges):
            if not (0 <= a < self.n_nodes and 0 <= b < self.n_nodes) or a == b:
                raise GraphError(f"edge {e} ({a}->{b}) is not between two distinct nodes")

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    @property
    def n_cuts(self) -> int:
        """k = n - 1 independent cuts."""
        return self.n_nodes - 1

    @property
    def n_circuits(self) -> int:
        """l = e - n + 1 independent circuits."""
        return self.n_edges - self.n_nodes + 1

    def incidence_matrix(self) -> np.ndarray:
        """Node-edge incidence: +1 at the head (the body acted on), -1 at the tail."""
        inc = np.zeros((self.n_nodes, self.n_edges), dtype=int)
        for e, (a, b) in enumerate(self.edges):
            inc[a, e] -= 1
            inc[b, e] += 1
        return inc

    def spanning_tree(self, root: int = 0) -> tuple[int, ...]:
        """Edges of a breadth-first spanning tree (first edge found wins: deterministic)."""
        adjacency = [[] for _ in range(self.n_nodes)]
        for e, (a, b) in enumerate(self.edges):
            adjacency[a].append((e, b))
            adjacency[b].append((e, a))
        seen = {root}
        tree = []
        queue = deque([root])
        while queue:
            node = queue.popleft()
            for e, other in adjacency[node]:
                if other not in seen:
                    seen.add(other)
                    tree.append(e)
                    queue.append(other)
        if len(seen) != self.n_nodes:
            raise GraphError(f"coupling graph is not connected ({len(seen)} of {self.n_nodes} bodies reached)")
        return tuple(sorted(tree))

    def _tree_side(self, tree: tuple[int, ...], branch: int) -> set[int]:
        """Nodes on the head side of ``branch`` once it is removed from the tree."""
        adjacency = [[] for _ in range(self.n_nodes)]
        for e in tree:
            if e == branch:
                continue
            a, b = self.edges[e]
            adjacency[a].append(b)
            adjacency[b].append(a)
        start = self.edges[branch][1]
        side = {start}
        stack = [start]
        while stack:
            for other in adjacency[stack.pop()]:
                if other not in side:
                    side.add(other)
                    stack.append(other)
        return side

    def cutset_matrix(self, tree: tuple[int, ...] | None = None) -> np.ndarray:
        """Fundamental cut-set matrix Q (k x e) of the spanning tree.

        Row i belongs to tree branch i and is oriented like it: +1 for an edge entering the
        branch's head side, -1 for an edge leaving it.  Row i of the cut-set law says the
        bodies on the head side are in equilibrium.
        """
        tree = self.spanning_tree() if tree is None else tuple(tree)
        q = np.zeros((len(tree), self.n_edges), dtype=int)
        for i, branch in enumerate(tree):
            side = self._tree_side(tree, branch)
            for e, (a, b) in enumerate(self.edges):
                q[i, e] = int(b in side) - int(a in side)
        return q

    def circuit_matrix(self, tree: tuple[int, ...] | None = None) -> np.ndarray:
        """Fundamental circuit matrix B (l x e): one circuit per chord, oriented like it."""
        tree = self.spanning_tree() if tree is None else tuple(tree)
        chords = [e for e in range(self.n_edges) if e not in tree]
        # Q = [Q_tree = I | Q_chord] in tree order; then B = [-Q_chord^T | I] (orthogonality)
        q = self.cutset_matrix(tree)
        b = np.zeros((len(chords), self.n_edges), dtype=int)
        for j, chord in enumerate(chords):
            b[j, chord] = 1
            for i, branch in enumerate(tree):
                b[j, branch] = -q[i, chord]
        return b


def expand_to_actions(matrix: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray]:
    """Repeat each coupling column ``counts[c]`` times: the matrix of the action graph G_A.

    Returns the expanded matrix and, for each action column, the coupling it belongs to.
    """
    owner = np.repeat(np.arange(len(counts)), counts)
    return matrix[:, owner], owner
