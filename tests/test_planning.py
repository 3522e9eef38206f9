import numpy as np

from con_bench.envs.planning import distances_to, greedy_action


def test_distances_on_a_hand_made_graph():
    # States 0-1-2-3 in a line; action 0 goes right, action 1 goes left; state 4 is cut off.
    next_state = np.array([[1, 0], [2, 0], [3, 1], [3, 2], [4, 4]])
    targets = np.array([False, False, False, True, False])
    np.testing.assert_array_equal(distances_to(next_state, targets), [3, 2, 1, 0, np.inf])
    cost = np.array([[1.0, 1.0], [5.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(distances_to(next_state, targets, cost), [7, 6, 1, 0, np.inf])
    cost[1, 0] = np.inf
    assert np.isinf(distances_to(next_state, targets, cost)[:2]).all()


def test_duplicate_edges_keep_the_cheapest():
    next_state = np.array([[1, 1], [1, 1]])
    cost = np.array([[4.0, 2.0], [1.0, 1.0]])
    assert distances_to(next_state, np.array([False, True]), cost)[0] == 2.0


def test_several_target_sets_at_once():
    next_state = np.array([[1, 0], [2, 0], [2, 1]])
    targets = np.array([[True, False, False], [False, False, True]])
    np.testing.assert_array_equal(distances_to(next_state, targets), [[0, 1, 2], [2, 1, 0]])


def test_greedy_action_follows_the_gradient_and_breaks_ties_in_order():
    next_state = np.array([[1, 2, 0], [3, 3, 1], [3, 3, 2], [3, 3, 3]])
    distance = np.array([2.0, 1.0, 1.0, 0.0])
    assert greedy_action(next_state, distance, 0, (0, 1, 2)) == 0
    assert greedy_action(next_state, distance, 0, (1, 0)) == 1
    assert greedy_action(next_state, np.full(4, np.inf), 0, (0, 1)) is None
