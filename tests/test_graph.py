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


def test_cutset_of_a_square_whose_branch_cuts_off_more_than_one_node_by_hand():
    # nodes 0..3; e0: 0->1, e1: 1->2, e2: 2->3, e3: 0->3; BFS tree from 0 = {e0, e1, e3}, chord e2.
    # cut of e0 (the tree without it joins 1-2 and 0-3): head side {1, 2}: e0 enters (+1), e2 leaves it (-1)
    # cut of e1: head side {2}: e1 enters, e2 leaves;  cut of e3: head side {3}: e2 and e3 enter
    g = CouplingGraph(4, ((0, 1), (1, 2), (2, 3), (0, 3)))
    assert g.spanning_tree() == (0, 1, 3)
    np.testing.assert_array_equal(g.cutset_matrix(), [[1, 0, -1, 0], [0, 1, -1, 0], [0, 0, 1, 1]])
    np.testing.assert_array_equal(g.circuit_matrix(), [[1, 1, 1, -1]])  # e2's circuit: 2->3, back 3->0, 0->1->2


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
    for bad in ((0, 2), (2, 0), (-1, 1), (1, -1)):  # an end outside the nodes, either end
        with pytest.raises(GraphError, match=r"edge 1 \(" + str(bad[0])):
            CouplingGraph(2, ((0, 1), bad))
    assert CouplingGraph(2, ((1, 0), (0, 1))).n_edges == 2  # edges into node 0 are edges


def test_expand_to_actions():
    m = np.array([[1, -1], [0, 1]])
    e, owner = expand_to_actions(m, [3, 1])
    np.testing.assert_array_equal(e, [[1, 1, 1, -1], [0, 0, 0, 1]])
    np.testing.assert_array_equal(owner, [0, 0, 0, 1])
