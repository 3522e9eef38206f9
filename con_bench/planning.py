"""Shortest paths over discrete navigation states, shared by the experts of every env.

An env describes its navigation problem as a ``NavGraph``: states (a pose: cell plus heading), what
each action does from each state, and which grid cell each state stands in. The oracle descends the
env's exact goal distances; the exploring expert plans on the same graph with costs from what it
believes about each cell. Distances are reverse multi-source Dijkstra (scipy's C implementation: the
exploring expert replans whenever its map changes, which is most steps while exploring).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


@dataclass(frozen=True)
class NavGraph:
    state_cell: np.ndarray  # (S,) the grid cell each state stands in
    next_state: np.ndarray  # (S, A) where each action leads, obstacles included (privileged truth)
    free_next_state: np.ndarray  # (S, A) where each action would lead if every cell were free
    entered_cell: np.ndarray  # (S, A) the cell a move action enters, -1 for actions that stay put
    move_actions: tuple[int, ...]  # the actions planners choose among (never the stop action)
    stop_action: int | None  # the action that claims success, when the env requires one

    @property
    def num_cells(self) -> int:
        return int(self.state_cell.max()) + 1

    @property
    def num_states(self) -> int:
        return len(self.state_cell)


@dataclass(frozen=True)
class PrivilegedScene:
    """The static ground truth of one scene, shared by reference with privileged agents every step
    (under ``info["privileged"]["scene"]``); its arrays are read-only."""

    nav_graph: NavGraph
    goal_distance: np.ndarray  # (num_goal_classes, S) actions to success from each state; int32 max = unreachable
    blocked_cells: np.ndarray  # (n_cells,) bool, cells an agent cannot enter
    object_cells: dict[int, tuple[int, ...]]  # goal id -> the cells holding an instance of it
    layout: Any  # the env's own scene description (a MazeLayout for ConMaze)


def distances_to(next_state: np.ndarray, targets: np.ndarray, step_cost: np.ndarray | None = None) -> np.ndarray:
    """Cost of the cheapest action sequence from each state to any target state.

    ``next_state`` is (S, A); ``targets`` a bool mask (S,), or (K, S) for K target sets sharing one
    graph; ``step_cost`` (S, A) gives each action's cost (inf: forbidden), unit costs when None.
    Self-loops never help and are dropped. Returns float distances shaped like ``targets``; inf
    where no target is reachable.
    """
    n_states = next_state.shape[0]
    source = np.broadcast_to(np.arange(n_states)[:, None], next_state.shape)
    cost = np.ones(next_state.shape) if step_cost is None else step_cost
    keep = (next_state != source) & np.isfinite(cost)
    src, dst, w = source[keep], next_state[keep], cost[keep]
    # Several actions may lead to the same state: keep the cheapest edge (csr would sum duplicates).
    order = np.lexsort((w, src, dst))
    src, dst, w = src[order], dst[order], w[order]
    first = np.ones(len(src), dtype=bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    reverse = csr_matrix((w[first], (dst[first], src[first])), shape=(n_states, n_states))
    target_sets = np.atleast_2d(targets)
    out = np.full(target_sets.shape, np.inf)
    for k, mask in enumerate(target_sets):
        target_states = np.flatnonzero(mask)
        if len(target_states):
            out[k] = dijkstra(reverse, directed=True, indices=target_states, min_only=True)
    return out.reshape(np.shape(targets))


def greedy_action(
    next_state: np.ndarray,
    distance: np.ndarray,
    state: int,
    actions: tuple[int, ...],
    step_cost: np.ndarray | None = None,
) -> int | None:
    """The action among ``actions`` that starts a cheapest path; ties go to the earlier action.
    None when no target is reachable from ``state``."""
    best, best_value = None, np.inf
    for a in actions:
        nxt = next_state[state, a]
        if nxt == state:
            continue
        value = (1.0 if step_cost is None else step_cost[state, a]) + distance[nxt]
        if value < best_value:
            best, best_value = a, value
    return best
