import numpy as np
import pytest

from planner.model.graph import CouplingGraph, GraphError, expand_to_actions


def test_cutset_of_a_triangle_by_hand():
    # nodes 0,1,2; edges e0: 0->1, e1: 1->2, e2: 0->2; BFS tree from 0 = {e0, e2}
    g = CouplingGraph(3, ((0, 1), (1, 2), (0, 2)))
    assert g.spanning_tree() == (0, 2)
    q = g.cutset_matrix()
    # cut of e0 isolates node 1: e0 enters (+1), e1 leaves (-1), e2 does not cross
    # cut of e2 isolates node 2: e1 enters (+1), e2 enters (+1)
    np.testing.assert_array_equal(q, [[1, -1, 0], [0, 1, 1]])


def test_cutsets_and_circuits_are_orthogonal_and_span_equilibrium():
    # the knee's sphere-on-sphere coupling graph: femur 0, tibia 1, links 2..6, load edges 0->1
    edges = []
    for link in range(2, 7):
        edges += [(0, link), (link, 1)]
    edges += [(0, 1), (0, 1)]
    g = CouplingGraph(7, tuple(edges))
    q, b = g.cutset_matrix(), g.circuit_matrix()
    assert q.shape == (6, 12) and b.shape == (6, 12)
    np.testing.assert_array_equal(q @ b.T, 0)
    inc = g.incidence_matrix()[1:]  # equilibrium of every body but the femur
    assert np.linalg.matrix_rank(np.vstack([q, inc])) == np.linalg.matrix_rank(q) == 6


def test_disconnected_graph_and_bad_edges():
    with pytest.raises(GraphError, match="not connected"):
        CouplingGraph(3, ((0, 1),)).spanning_tree()
    with pytest.raises(GraphError):
        CouplingGraph(2, ((0, 0),))


def test_expand_to_actions():
    m = np.array([[1, -1], [0, 1]])
    e, owner = expand_to_actions(m, [3, 1])
    np.testing.assert_array_equal(e, [[1, 1, 1, -1], [0, 0, 0, 1]])
    np.testing.assert_array_equal(owner, [0, 0, 0, 1])
