"""Shortest paths over discrete navigation states, shared by the experts of every env.

An env describes its navigation problem as a ``NavGraph``: states (a pose: cell plus heading), what
each action does from each state, and which grid cell each state stands in. The oracle descends the
env's exact goal distances; the exploring expert plans on the same graph with costs from what it
believes about each cell. Distances are reverse multi-source Dijkstra (scipy's C implementation: the
exploring expert replans whenever its map changes, which is most steps while exploring).

Where the env's poses are continuous (ConRoom: free positions, 6 degree headings) the lattice is an
approximation of the motion: planners there steer the exact pose by a distance field over grid
cells (``CellSteering``), a search a hundred times smaller than the lattice's, which the exploring
expert can afford every step as its map changes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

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


class PoseDynamics(Protocol):
    """An env's exact motion model, for envs whose poses (x, y, heading index) are continuous
    (ConRoom), with the grid geometry that ``CellSteering`` steers by."""

    move_forward: int  # the action that moves along the heading
    heading_step: Mapping[int, int]  # turn action -> change of heading index
    num_headings: int  # heading index h points at yaw(h)
    cell_size: float  # metres per grid cell; cell = row * columns + column, row from y, column from x
    grid_shape: tuple[int, int]  # (rows, columns)

    def step(self, pose: tuple, action: int) -> tuple: ...  # the pose an action leads to, collisions included

    def state_of(self, pose: tuple) -> int: ...  # the lattice state holding a pose

    def yaw(self, heading: int) -> float: ...  # radians


@dataclass(frozen=True)
class PrivilegedScene:
    """The static ground truth of one scene, shared by reference with privileged agents every step
    (under ``info["privileged"]["scene"]``); its arrays are read-only."""

    nav_graph: NavGraph
    goal_distance: Any  # [goal] -> (S,) int32 actions to success from each state; int32 max = unreachable
    blocked_cells: np.ndarray  # (n_cells,) bool, cells an agent cannot enter
    object_cells: dict[int, tuple[int, ...]]  # goal id -> the cells holding an instance of it
    layout: Any  # the env's own scene description (a MazeLayout for ConMaze)
    # (goal, cell) -> the states from which the goal's instance in that cell counts as found; None:
    # standing in the cell (ConMaze). ConRoom counts instances in reach and in view.
    success_states: Mapping[tuple[int, int], np.ndarray] | None = None
    # The exact motion model where poses are continuous and the lattice approximates them (ConRoom);
    # planners then steer by it (CellSteering) from ``info["privileged"]["exact_pose"]``.
    dynamics: PoseDynamics | None = None

    def target_states(self, goal: int, cells: np.ndarray) -> np.ndarray:
        """(S,) bool: the states that find one of ``goal``'s instances held in ``cells``."""
        nav = self.nav_graph
        if self.success_states is None:
            return np.isin(nav.state_cell, cells)
        mask = np.zeros(nav.num_states, dtype=bool)
        for cell in cells:
            states = self.success_states.get((int(goal), int(cell)))
            if states is not None:
                mask[states] = True
        return mask


UNREACHABLE = np.iinfo(np.int32).max  # goal-distance tables: no path


def goal_distance_table(distance: np.ndarray, stop_cost: int) -> np.ndarray:
    """int32 actions to success from float ``distance`` (``distances_to``): rounded to whole
    actions, plus ``stop_cost`` (1 where the env requires a stop action), UNREACHABLE where inf."""
    table = np.full(np.shape(distance), UNREACHABLE, dtype=np.int32)
    finite = np.isfinite(distance)
    table[finite] = np.rint(distance[finite]).astype(np.int32) + stop_cost
    return table


def read_only(array: np.ndarray) -> np.ndarray:
    """A read-only view, for the arrays a PrivilegedScene shares with agents."""
    view = array.view()
    view.flags.writeable = False
    return view


class _ReverseGraph:
    """The edges of an action table, reversed and de-duplicated once, so that each search only
    fills in the edge costs (the exploring expert searches the same graph almost every step)."""

    def __init__(self, next_state: np.ndarray):
        n_states = next_state.shape[0]
        source = np.repeat(np.arange(n_states), next_state.shape[1])
        target = next_state.ravel()
        edges = np.flatnonzero(source != target)  # self-loops never help
        edges = edges[np.lexsort((source[edges], target[edges]))]
        src, dst = source[edges], target[edges]
        first = np.ones(len(edges), dtype=bool)
        first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
        self.edges = edges  # flat (state * A + action) index of each edge, grouped by (dst, src)
        self.groups = np.flatnonzero(first)  # several actions may lead to the same state
        self.indices = src[first]
        self.indptr = np.searchsorted(dst[first], np.arange(n_states + 1))
        self.shape = (n_states, n_states)

    def matrix(self, step_cost: np.ndarray | None) -> csr_matrix:
        if step_cost is None:
            data = np.ones(len(self.indices))
        else:  # the cheapest of duplicate edges; inf costs stay as edges that never help
            data = np.minimum.reduceat(np.asarray(step_cost, dtype=np.float64).ravel()[self.edges], self.groups)
        return csr_matrix((data, self.indices, self.indptr), shape=self.shape)


_GRAPH_CACHE: dict[int, tuple[np.ndarray, _ReverseGraph]] = {}
_GRAPH_CACHE_SIZE = 4


def _reverse_graph(next_state: np.ndarray) -> _ReverseGraph:
    if next_state.flags.writeable:  # only read-only tables are sure not to change under the cache
        return _ReverseGraph(next_state)
    hit = _GRAPH_CACHE.get(id(next_state))
    if hit is None or hit[0] is not next_state:
        if len(_GRAPH_CACHE) >= _GRAPH_CACHE_SIZE:
            _GRAPH_CACHE.pop(next(iter(_GRAPH_CACHE)))
        hit = (next_state, _ReverseGraph(next_state))
        _GRAPH_CACHE[id(next_state)] = hit
    return hit[1]


def distances_to(next_state: np.ndarray, targets: np.ndarray, step_cost: np.ndarray | None = None) -> np.ndarray:
    """Cost of the cheapest action sequence from each state to any target state.

    ``next_state`` is (S, A); ``targets`` a bool mask (S,), or (K, S) for K target sets sharing one
    graph; ``step_cost`` (S, A) gives each action's cost (inf: forbidden), unit costs when None.
    Returns float distances shaped like ``targets``; inf where no target is reachable. Read-only
    ``next_state`` tables keep their reversed graph between calls.
    """
    reverse = _reverse_graph(next_state).matrix(step_cost)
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


class CellSteering:
    """Steers continuous poses by a distance field over grid cells (8-connected), for planners that
    must decide every step (the exploring expert): a Dijkstra over a few thousand cells instead of
    the pose lattice's hundreds of thousands of states. ``distances`` gives the field; ``action``
    turns towards, or moves along, the heading whose point two moves ahead is cheapest to finish
    from, counting the turns to reach that heading."""

    LOOKAHEAD_MOVES = 4  # measured: 2 -> 61 steps a task, 3 -> 47, 4 -> 46, 5 -> 48 (two test houses)

    def __init__(self, dynamics: PoseDynamics):
        self.dynamics = dynamics
        rows, cols = dynamics.grid_shape
        self.rows, self.cols = rows, cols
        cell = np.arange(rows * cols)
        r, c = cell // cols, cell % cols
        src, dst, length, side_a, side_b = [], [], [], [], []
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == dc == 0:
                    continue
                ok = (r + dr >= 0) & (r + dr < rows) & (c + dc >= 0) & (c + dc < cols)
                src.append(cell[ok])
                dst.append((r[ok] + dr) * cols + c[ok] + dc)
                length.append(np.full(ok.sum(), np.hypot(dr, dc)))
                # A diagonal step passes both side cells: it is open only when both are.
                side_a.append(r[ok] * cols + c[ok] + dc)
                side_b.append((r[ok] + dr) * cols + c[ok])
        src, dst = np.concatenate(src), np.concatenate(dst)
        # Edges reversed (dst -> src: the search runs out from the targets), in CSR order once, so
        # that each search only fills in the costs.
        order = np.lexsort((src, dst))
        self._dst = dst[order]
        self._length = np.concatenate(length)[order]
        self._sides = np.stack([np.concatenate(side_a), np.concatenate(side_b)])[:, order]
        self._diagonal = self._length > 1
        self._indices = src[order]
        self._indptr = np.searchsorted(self._dst, np.arange(rows * cols + 1))
        n = self.headings = dynamics.num_headings
        yaw = np.array([dynamics.yaw(h) for h in range(n)])
        self._direction = np.stack([np.cos(yaw), np.sin(yaw)], 1)
        self._turn_steps = self._turn_table(n, dynamics.heading_step)

    @staticmethod
    def _turn_table(n: int, heading_step: Mapping[int, int]) -> np.ndarray:
        """(n,) fewest turn actions that change the heading by d (mod n)."""
        steps = np.full(n, -1)
        steps[0], frontier = 0, [0]
        while frontier:
            nxt = []
            for d in frontier:
                for delta in heading_step.values():
                    e = (d + delta) % n
                    if steps[e] < 0:
                        steps[e] = steps[d] + 1
                        nxt.append(e)
            frontier = nxt
        return steps

    def distances(self, cell_cost: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(cells,) cost from each cell to the nearest target cell; entering a cell costs its
        ``cell_cost`` (inf: never) times the step length in cells."""
        cost = cell_cost[self._dst] * self._length
        blocked_side = ~np.isfinite(cell_cost[self._sides]).all(0)
        cost[self._diagonal & blocked_side] = np.inf  # inf edges stay in the graph and never help
        n = self.rows * self.cols
        reverse = csr_matrix((cost, self._indices, self._indptr), shape=(n, n))
        target_cells = np.flatnonzero(targets)
        if not len(target_cells):
            return np.full(n, np.inf)
        return dijkstra(reverse, directed=True, indices=target_cells, min_only=True)

    def action(self, pose: tuple, field: np.ndarray, passable: np.ndarray, avoid: set | None = None) -> int | None:
        """The action that starts the cheapest way from ``pose`` along ``field``; None when no
        heading leads anywhere finite. ``passable`` (cells,) bool marks the cells a lookahead may
        cross; headings in ``avoid`` (blocked moves seen at this pose) are skipped."""
        x, y, heading = pose
        dyn = self.dynamics
        size = dyn.cell_size
        ahead = np.arange(1, self.LOOKAHEAD_MOVES + 1) * size  # the lattice moves one cell per step
        points = np.array([x, y]) + ahead[None, :, None] * self._direction[:, None, :]  # (H, moves, 2)
        col = np.floor(points[..., 0] / size).astype(np.int64)
        row = np.floor(points[..., 1] / size).astype(np.int64)
        inside = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
        cells = np.where(inside, row * self.cols + col, 0)
        open_way = (inside & passable[cells]).all(1)
        value = np.where(open_way, field[cells[:, -1]], np.inf)
        if avoid:
            value[list(avoid)] = np.inf
        turns = self.turns(heading, np.arange(self.headings))
        total = value + turns + self.LOOKAHEAD_MOVES
        best = int(np.argmin(total))
        if not np.isfinite(total[best]):
            return None
        if best == heading:
            return dyn.move_forward
        return self.turn_towards(heading, best)

    def turns(self, heading: int, targets: np.ndarray) -> np.ndarray:
        """Fewest turn actions from ``heading`` to each heading in ``targets``."""
        return self._turn_steps[(np.asarray(targets) - heading) % self.headings]

    def turn_towards(self, heading: int, target: int) -> int:
        """The first turn action of a shortest turn sequence from ``heading`` to ``target``."""
        need = self._turn_steps[(target - heading) % self.headings]
        for action, delta in self.dynamics.heading_step.items():
            if self._turn_steps[(target - heading - delta) % self.headings] == need - 1:
                return action
        raise AssertionError("the turn table has no first step")  # every heading is reachable by turns
