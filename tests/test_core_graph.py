"""Communication graph of Section II and the stacked alpha of eq. (6)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from fleet_core.controller import FollowerLaw, Gains
from fleet_core.errors import GraphError
from fleet_core.graph import CommunicationGraph, alpha_exact
from fleet_core.simulator import neighbour_alpha
from fleet_core.vessel import VesselModel

PAPER_A = [[0, 0, 0], [1, 0, 0], [0, 0, 0]]
PAPER_B = [1, 0, 1]

MODEL = VesselModel.from_arrays([[14.97, 0, 0], [0, 14.95, 1.49], [0, 1.49, 4.8]],
                                (14.95, 1.49, 14.97), (2, -0.5), (2, -0.5, -1))
GAINS = [Gains(C1=c, C2=(3, 1, 7), d_K=0.05, d_1=0.05, varsigma=1.5, gamma=0.3)
         for c in [(10, 8, 9), (7, 7, 6), (7, 9, 11), (5, 6, 7), (8, 8, 8), (6, 5, 4)]]


def _laws(g):
    return [FollowerLaw(MODEL, GAINS[i % len(GAINS)], b=float(g.b[i]),
                        in_weights=[a for _, a in g.in_neighbours(i)],
                        out_weight_squares=g.out_weight_squares(i), N=g.N) for i in range(g.N)]


def _alphas(g, e1, e1_dot, *, force_sweeps=False):
    laws = _laws(g)
    neighbours = [[k for k, _ in g.in_neighbours(i)] for i in range(g.N)]
    order = None if force_sweeps else g.topological_order()
    out = neighbour_alpha(laws, neighbours, order, g.jacobi_sweeps(), e1, e1_dot)
    cb = [np.array(law.cbar1) for law in laws]
    return (np.array([a[0] for a in out]), np.array([a[1] for a in out]),
            alpha_exact(g, [cb[i] * e1[i] for i in range(g.N)]),
            alpha_exact(g, [cb[i] * e1_dot[i] for i in range(g.N)]))


def _random_e1(n, seed):
    rng = np.random.default_rng(seed)
    return ([tuple(r) for r in rng.uniform(-1, 1, (n, 3))], [tuple(r) for r in rng.uniform(-1, 1, (n, 3))])


def test_paper_graph_matrices_by_hand():
    g = CommunicationGraph(np.array(PAPER_A, float), np.array(PAPER_B, float))
    assert g.N == 3
    assert_array_equal(g.B, np.diag([1.0, 0.0, 1.0]))
    assert_array_equal(g.D, np.diag([0.0, 1.0, 0.0]))
    assert_array_equal(g.L, [[0, 0, 0], [-1, 1, 0], [0, 0, 0]])
    assert_array_equal(g.H, [[1, 0, 0], [-1, 1, 0], [0, 0, 1]])
    assert_array_equal(g.h, [1.0, 1.0, 1.0])
    assert g.in_neighbours(0) == [] and g.in_neighbours(1) == [(0, 1.0)] and g.in_neighbours(2) == []
    assert [g.out_weight_squares(i) for i in range(3)] == [1.0, 0.0, 0.0]
    assert g.topological_order() == [0, 1, 2] and g.is_acyclic
    assert g.jacobi_sweeps() == 2        # longest path 1 -> 2
    assert g.unreachable() == []
    assert g.names == ("follower 1", "follower 2", "follower 3")


def test_paper_graph_from_scenario(paper_scenario):
    g = paper_scenario.graph
    assert_array_equal(g.A, PAPER_A)
    assert_array_equal(g.b, PAPER_B)
    assert g.names == ("vessel_1", "vessel_2", "vessel_3")


def test_weighted_h_and_out_weights():
    A = np.array([[0, 0.5, 0], [2.0, 0, 0], [0, 3.0, 0]])
    g = CommunicationGraph(A, np.array([1.5, 0, 0]))
    assert_array_equal(g.h, [2.0, 2.0, 3.0])
    assert_array_equal(g.H, [[2.0, -0.5, 0], [-2.0, 2.0, 0], [0, -3.0, 3.0]])
    assert g.out_weight_squares(1) == 0.25 + 9.0     # a_01^2 + a_21^2
    assert g.out_weight_squares(0) == 4.0
    assert g.topological_order() is None and not g.is_acyclic


@pytest.mark.parametrize("A,b,match", [
    (np.zeros((2, 3)), np.ones(2), r"adjacency: must be a non-empty square matrix, got shape \(2, 3\)"),
    (np.zeros((0, 0)), np.ones(0), "adjacency: must be a non-empty square matrix"),
    (np.zeros(3), np.ones(3), "adjacency: must be a non-empty square matrix"),
    (np.array([[0, -1.0], [0, 0]]), np.ones(2), "must be non-negative"),
    (np.zeros((2, 2)), np.array([1.0, -1.0]), "must be non-negative"),
    (np.array([[1.0, 0], [0, 0]]), np.ones(2), r"adjacency: diagonal must be zero \(a_ii = 0\)"),
    (np.zeros((2, 2)), np.ones(3), r"leader_weights: expected 2 entries, got shape \(3,\)"),
    (np.array([[0, np.nan], [0, 0]]), np.ones(2), "entries must be finite"),
])
def test_validation_errors(A, b, match):
    with pytest.raises(GraphError, match=match):
        CommunicationGraph(A, b)


def test_unreachable_follower_is_named():
    # leader -> 1, 2 <-> 3 receive only from each other
    A = np.array([[0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    with pytest.raises(GraphError, match="no path from the leader to: follower 2, follower 3"):
        CommunicationGraph(A, np.array([1.0, 0, 0]))
    with pytest.raises(GraphError, match="no path from the leader to: bravo, charlie$"):
        CommunicationGraph(A, np.array([1.0, 0, 0]), ("alpha", "bravo", "charlie"))
    # 1 sends to 2, but nothing reaches 1: both named
    with pytest.raises(GraphError, match="no path from the leader to: follower 1, follower 2$"):
        CommunicationGraph(np.array([[0, 0, 0], [1.0, 0, 0], [0, 0, 0]]), np.array([0, 0, 1.0]))
    with pytest.raises(GraphError, match="names: expected 3, got 2"):
        CommunicationGraph(np.zeros((3, 3)), np.ones(3), ("a", "b"))


def _cycle_graph():
    """4 followers: 1 -> 2 -> 3 -> 1 cycle, leader -> 1, 3 -> 4 (non-unit weights)."""
    A = np.zeros((4, 4))
    A[1, 0] = 1.0     # 2 receives from 1
    A[2, 1] = 0.7     # 3 receives from 2
    A[0, 2] = 1.3     # 1 receives from 3
    A[3, 2] = 0.9     # 4 receives from 3
    return CommunicationGraph(A, np.array([1.5, 0.0, 0.0, 0.0]))


def test_cycle_graph_jacobi_sweeps_agree_with_exact_alpha():
    g = _cycle_graph()
    assert g.topological_order() is None
    sweeps = g.jacobi_sweeps()
    assert 10 < sweeps < 1000
    for seed in range(5):
        e1, e1_dot = _random_e1(4, seed)
        alpha, alpha_dot, ex, ex_dot = _alphas(g, e1, e1_dot)
        assert_allclose(alpha, ex, rtol=0, atol=1e-10)
        assert_allclose(alpha_dot, ex_dot, rtol=0, atol=1e-10)
        # (H kron I3) alpha = -Cbar1 e1, checked directly
        cb = np.array([law.cbar1 for law in _laws(g)])
        assert_allclose(g.H @ alpha, -cb * np.array(e1), atol=1e-10)
    # too few sweeps would not do
    laws = _laws(g)
    e1, e1_dot = _random_e1(4, 0)
    few = neighbour_alpha(laws, [[2], [0], [1], [2]], None, 3, e1, e1_dot)
    assert np.abs(np.array([a[0] for a in few]) - ex).max() > 1e-3


@pytest.mark.parametrize("A,b", [
    (PAPER_A, PAPER_B),
    # 5 followers: leader -> 1, 1 -> 2, 1 -> 3, (2, 3) -> 4, 4 -> 5, leader -> 3
    ([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [0, 2, 1, 0, 0], [0, 0, 0, 1, 0]],
     [1, 0, 2, 0, 0]),
])
def test_acyclic_topological_pass_is_exact(A, b):
    g = CommunicationGraph(np.array(A, float), np.array(b, float))
    assert g.topological_order() is not None
    for seed in range(3):
        e1, e1_dot = _random_e1(g.N, 10 + seed)
        alpha, alpha_dot, ex, ex_dot = _alphas(g, e1, e1_dot)
        assert_allclose(alpha, ex, rtol=1e-13, atol=1e-14)
        assert_allclose(alpha_dot, ex_dot, rtol=1e-13, atol=1e-14)
        # the Jacobi sweeps the distributed controllers run give the very same bits
        alpha_s, alpha_dot_s, _, _ = _alphas(g, e1, e1_dot, force_sweeps=True)
        assert_array_equal(alpha_s, alpha)
        assert_array_equal(alpha_dot_s, alpha_dot)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_jacobi_sweeps_is_longest_path_on_a_chain(n):
    """leader -> 1 -> 2 -> ... -> n: the longest path has n follower nodes."""
    A = np.zeros((n, n))
    for i in range(1, n):
        A[i, i - 1] = 1.0
    b = np.zeros(n)
    b[0] = 1.0
    g = CommunicationGraph(A, b)
    assert g.jacobi_sweeps() == n
    assert g.topological_order() == list(range(n))


def test_jacobi_sweeps_longest_path_branching():
    # leader -> 1 -> 2 -> 3 and leader -> 4 -> 3: longest path 1, 2, 3
    A = np.zeros((4, 4))
    A[1, 0] = A[2, 1] = A[2, 3] = 1.0
    g = CommunicationGraph(A, np.array([1.0, 0, 0, 1.0]))
    assert g.jacobi_sweeps() == 3
    assert g.topological_order() == [0, 1, 3, 2]
    # all followers on the leader only: one sweep
    assert CommunicationGraph(np.zeros((3, 3)), np.ones(3)).jacobi_sweeps() == 1
