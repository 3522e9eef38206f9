"""Expert policies for every con-bench env, over the env's ``NavGraph`` (see planning.py).

Both experts are privileged agents: they read ``info["privileged"]``, so the env must be made with
``privileged=True``. They follow the agent interface of ``con-bench evaluate``: ``reset()`` at the
start of each stream, then ``act(observation, info)`` every step.

- ``OracleExpert`` knows the whole scene and follows a shortest path: on ConMaze its steps per task
  equal the task's ``shortest_path_length``; on ConRoom, whose lattice idealises the continuous
  motion, it steers the real pose by the true map (``FieldSteerer``).
- ``ExploringExpert`` knows only what its camera has shown it (``visible_cells``): it goes straight
  to the goal when it remembers where the goal is, and otherwise to the nearest unexplored cell,
  with unknown cells costing extra. ``keep_ratio`` and the random-action noise schedule make it the
  behaviour policy of the imitation datasets (``ExploringExpert.behaviour``).
"""

from __future__ import annotations

import numpy as np

from con_bench.envs.planning import CellSteering, NavGraph, PrivilegedScene, distances_to, greedy_action
from con_bench.errors import InvalidInput

UNKNOWN, FREE, WALL = 0, 1, 2


def _random_move(rng: np.random.Generator, nav: NavGraph) -> int:
    return nav.move_actions[rng.integers(len(nav.move_actions))]


class FieldSteerer:
    """Continuous-pose envs (ConRoom): steers by a distance field over grid cells
    (``CellSteering``) to the cells holding target states, then turns to a target heading. Both
    experts use it: the oracle over the true map, the explorer over what it believes. A move that
    collides is remembered at that position, and the next best heading taken."""

    def __init__(self):
        self._steering: CellSteering | None = None
        self._key = None
        self._field: np.ndarray | None = None
        self._blocked_moves: tuple | None = None  # (x, y), headings whose move forward collided there

    def act(
        self,
        scene: PrivilegedScene,
        priv: dict,
        cell_cost: np.ndarray,
        target_cells: np.ndarray,
        targets: np.ndarray | None,
    ) -> int | None:
        """``cell_cost`` (cells,): the cost of entering each cell (inf: never); ``target_cells``
        (cells,) bool; ``targets`` (S,) bool: the target states (None: reaching a cell is enough).
        None when no target is reachable."""
        dynamics = scene.dynamics
        if self._steering is None or self._steering.dynamics is not dynamics:
            self._steering = CellSteering(dynamics)
        steering = self._steering
        pose = priv["exact_pose"]
        heading = pose[2]
        if targets is not None:
            cell = scene.nav_graph.state_cell[priv["pose"]]
            if target_cells[cell]:  # in a cell that finds the goal: face it
                good = np.flatnonzero(targets[cell * steering.headings : (cell + 1) * steering.headings])
                return steering.turn_towards(heading, int(good[np.argmin(steering.turns(heading, good))]))
        key = (cell_cost.tobytes(), target_cells.tobytes())
        if key != self._key:
            self._field = steering.distances(cell_cost, target_cells)
            self._key = key
        if self._blocked_moves is None or self._blocked_moves[0] != pose[:2]:
            self._blocked_moves = (pose[:2], set())
        avoid = self._blocked_moves[1]
        while True:
            action = steering.action(pose, self._field, np.isfinite(cell_cost), avoid)
            if action != dynamics.move_forward or dynamics.step(pose, action) != pose:
                return action
            avoid.add(heading)  # the move forward collides here: pick the next best heading


def cells_of(nav: NavGraph, states: np.ndarray) -> np.ndarray:
    """(cells,) bool: the cells holding any of the (S,) bool ``states``."""
    cells = np.zeros(nav.num_cells, dtype=bool)
    cells[nav.state_cell[states]] = True
    return cells


class OracleExpert:
    """Follows a shortest path over the whole scene. On a lattice that is the env's motion (ConMaze)
    it descends the exact goal distances; where poses are continuous (ConRoom) it steers by the true
    map with ``FieldSteerer`` to the states the lattice counts as finding the goal, stepping off and
    back where the real pose there does not find it."""

    privileged = True

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._steerer = FieldSteerer()
        self._targets: tuple | None = None  # (goal distance table, target states, target cells, cell costs)

    def act(self, observation: dict, info: dict) -> int:
        priv = info["privileged"]
        scene: PrivilegedScene = priv["scene"]
        nav = scene.nav_graph
        state = priv["pose"]
        distance = scene.goal_distance[observation["goal"]]
        final = 0 if nav.stop_action is None else 1  # the distance left at a state that finds the goal
        if nav.stop_action is not None and distance[state] == 1:
            return nav.stop_action  # standing at the goal: one action (stop) left
        if scene.dynamics is not None:
            if self._targets is None or self._targets[0] is not distance:
                targets = distance == final
                cost = np.where(scene.blocked_cells, np.inf, 1.0)
                self._targets = (distance, targets, cells_of(nav, targets), cost)
            _, targets, target_cells, cost = self._targets
            if targets[state]:  # the lattice counts this pose as found, the env did not: step off
                return _random_move(self.rng, nav)
            action = self._steerer.act(scene, priv, cost, target_cells, targets)
            return _random_move(self.rng, nav) if action is None else action
        action = greedy_action(nav.next_state, distance, state, nav.move_actions)
        if action is None:
            raise RuntimeError(f"goal {observation['goal']} is unreachable from state {state}")
        return action


class ExploringExpert:
    """Map-building frontier explorer.

    Args:
        keep_ratio: probability that a cell in view is written to long-term memory at each sighting
            (1.0: perfect recall). Cells in the current view are always known.
        noise_start, noise_end, noise_decay_steps: the probability of a uniformly random move
            action goes linearly from ``noise_start`` to ``noise_end`` over ``noise_decay_steps``
            steps of the stream, then stays (values are clipped to [0, 1]).
        unknown_cost: cost of stepping into a cell never seen (known free cells cost 1).
        seed: seed of the expert's own random draws (memory keeping and noise).
    """

    privileged = True

    def __init__(
        self,
        keep_ratio: float = 1.0,
        noise_start: float = 0.0,
        noise_end: float = 0.0,
        noise_decay_steps: int = 1000,
        unknown_cost: float = 2.0,
        seed: int | None = None,
    ):
        if not 0.0 <= keep_ratio <= 1.0:
            raise InvalidInput(f"keep_ratio must be in [0, 1], got {keep_ratio}")
        if unknown_cost < 1.0:
            raise InvalidInput(f"unknown_cost must be >= 1, got {unknown_cost}")
        self.keep_ratio = keep_ratio
        self.noise_start, self.noise_end = noise_start, noise_end
        self.noise_decay_steps = max(1, noise_decay_steps)
        self.unknown_cost = unknown_cost
        self.rng = np.random.default_rng(seed)
        self._cost_of_belief = np.array([unknown_cost, 1.0, np.inf])  # indexed by UNKNOWN, FREE, WALL
        self.reset()

    @classmethod
    def behaviour(cls, rng: np.random.Generator) -> ExploringExpert:
        """The dataset behaviour policy with per-trajectory knobs drawn as in the paper's data
        protocol: keep ratio ~ U(0.05, 1), noise from ~U(0.5, 1.5) down to ~U(0, 0.5) over 1000 steps."""
        return cls(
            keep_ratio=float(rng.uniform(0.05, 1.0)),
            noise_start=float(rng.uniform(0.5, 1.5)),
            noise_end=float(rng.uniform(0.0, 0.5)),
            noise_decay_steps=1000,
            seed=int(rng.integers(2**63)),
        )

    def reset(self, seed: int | None = None) -> None:
        """Forget the scene; with ``seed``, also restart the expert's random draws from it."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.forget()

    def forget(self, streams: list[int] | None = None) -> None:
        """Wipe the map memory and any plan made from it (the scene and the random draws stay).
        ``streams`` is the agent contract's argument (``[0]``: this expert's one stream)."""
        self.memory: np.ndarray | None = None  # (n_cells + 1,) UNKNOWN / FREE / WALL; last = off-grid
        self.memory_object: np.ndarray | None = None  # (n_cells,) bit g set: goal g remembered in the cell
        self._plan_key = None
        self._distance = None
        self._steerer = FieldSteerer()

    def noise(self) -> float:
        fraction = min(1.0, self.steps / self.noise_decay_steps)
        return float(np.clip(self.noise_start + (self.noise_end - self.noise_start) * fraction, 0.0, 1.0))

    def act(self, observation: dict, info: dict) -> int:
        priv = info["privileged"]
        nav: NavGraph = priv["scene"].nav_graph
        belief, objects = self.observe(priv)
        action = self.plan(int(observation["goal"]), priv, belief, objects)
        if self.rng.random() < self.noise():
            action = _random_move(self.rng, nav)
        self.steps += 1
        return action

    def observe(self, priv: dict) -> tuple[np.ndarray, np.ndarray]:
        """Fold the current view into memory; return the belief (memory plus what is in view)."""
        scene: PrivilegedScene = priv["scene"]
        nav = scene.nav_graph
        if self.memory is None:
            self.memory = np.full(nav.num_cells + 1, UNKNOWN, dtype=np.int8)
            self.memory[-1] = WALL
            self.memory_object = np.zeros(nav.num_cells, dtype=np.int64)
            self._cell_object = np.zeros(nav.num_cells, dtype=np.int64)  # read only where visible
            for goal, cells in scene.object_cells.items():
                self._cell_object[list(cells)] |= 1 << goal
        visible = priv["visible_cells"]
        seen = np.where(scene.blocked_cells[visible], WALL, FREE).astype(np.int8)
        seen_object = self._cell_object[visible]
        keep = visible if self.keep_ratio >= 1.0 else visible[self.rng.random(len(visible)) < self.keep_ratio]
        kept = np.isin(visible, keep)
        self.memory[visible[kept]] = seen[kept]
        self.memory_object[visible[kept]] = seen_object[kept]
        belief, objects = self.memory.copy(), self.memory_object.copy()
        belief[visible], objects[visible] = seen, seen_object
        return belief, objects

    def plan(self, goal: int, priv: dict, belief: np.ndarray, objects: np.ndarray) -> int:
        scene: PrivilegedScene = priv["scene"]
        nav = scene.nav_graph
        state = priv["pose"]
        goal_cells = np.flatnonzero(objects & (1 << goal))
        targets = scene.target_states(goal, goal_cells) if len(goal_cells) else None
        if targets is not None and targets[state]:
            if nav.stop_action is not None:
                return nav.stop_action
            # At a pose the lattice counts as found but the env did not: step off and retry.
            return _random_move(self.rng, nav)
        if scene.dynamics is not None:
            action = self._steer(scene, priv, belief, targets)
        else:
            if targets is None:
                targets = (belief[:-1] == UNKNOWN)[nav.state_cell]
            self._update_distance(nav, belief, targets)
            action = greedy_action(nav.free_next_state, self._distance, state, nav.move_actions, self._step_cost)
        if action is None:  # nothing left to explore and the goal not in memory: wander
            action = _random_move(self.rng, nav)
        return action

    def _update_distance(self, nav: NavGraph, belief: np.ndarray, targets: np.ndarray) -> None:
        key = (belief.tobytes(), targets.tobytes())
        if key != self._plan_key:
            self._step_cost = self._cost_of_belief[belief[nav.entered_cell]]
            turns = nav.entered_cell < 0
            self._step_cost[turns] = 1.0
            if nav.stop_action is not None:
                self._step_cost[:, nav.stop_action] = np.inf
            self._distance = distances_to(nav.free_next_state, targets, self._step_cost)
            self._plan_key = key

    def _steer(self, scene: PrivilegedScene, priv: dict, belief: np.ndarray, targets: np.ndarray | None) -> int | None:
        """Continuous-pose envs: steer over the believed map to the cells from which the goal counts
        as found, or to the nearest unexplored cell."""
        cells = belief[:-1]
        target_cells = cells == UNKNOWN if targets is None else cells_of(scene.nav_graph, targets)
        return self._steerer.act(scene, priv, self._cost_of_belief[cells], target_cells, targets)
