"""Expert policies for every con-bench env, over the env's ``NavGraph`` (see planning.py).

Both experts are privileged agents: they read ``info["privileged"]``, so the env must be made with
``privileged=True``. They follow the agent interface of ``con-bench evaluate``: ``reset()`` at the
start of each stream, then ``act(observation, info)`` every step.

- ``OracleExpert`` knows the whole scene and follows an exact shortest path: its steps per task
  equal the task's ``shortest_path_length``.
- ``ExploringExpert`` knows only what its camera has shown it (``visible_cells``): it goes straight
  to the goal when it remembers where the goal is, and otherwise to the nearest unexplored cell,
  with unknown cells costing extra. ``keep_ratio`` and the random-action noise schedule make it the
  behaviour policy of the imitation datasets (``ExploringExpert.behaviour``).
"""

from __future__ import annotations

import numpy as np

from con_bench.planning import NavGraph, PrivilegedScene, distances_to, greedy_action

UNKNOWN, FREE, WALL = 0, 1, 2


class OracleExpert:
    privileged = True

    def reset(self, seed: int | None = None) -> None:
        pass  # stateless

    def act(self, observation: dict, info: dict) -> int:
        priv = info["privileged"]
        nav: NavGraph = priv["scene"].nav_graph
        state = priv["pose"]
        distance = priv["scene"].goal_distance[observation["goal"]]
        if nav.stop_action is not None and distance[state] == 1:
            return nav.stop_action  # standing at the goal: one action (stop) left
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
            raise ValueError(f"keep_ratio must be in [0, 1], got {keep_ratio}")
        if unknown_cost < 1.0:
            raise ValueError(f"unknown_cost must be >= 1, got {unknown_cost}")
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
        self.memory: np.ndarray | None = None  # (n_cells + 1,) UNKNOWN / FREE / WALL; last = off-grid
        self.memory_object: np.ndarray | None = None  # (n_cells,) object id remembered in each cell
        self.steps = 0
        self._plan_key = None
        self._distance = None

    def noise(self) -> float:
        fraction = min(1.0, self.steps / self.noise_decay_steps)
        return float(np.clip(self.noise_start + (self.noise_end - self.noise_start) * fraction, 0.0, 1.0))

    def act(self, observation: dict, info: dict) -> int:
        priv = info["privileged"]
        nav: NavGraph = priv["scene"].nav_graph
        belief, objects = self.observe(priv)
        action = self.plan(int(observation["goal"]), priv["pose"], nav, belief, objects)
        if self.rng.random() < self.noise():
            action = nav.move_actions[self.rng.integers(len(nav.move_actions))]
        self.steps += 1
        return action

    def observe(self, priv: dict) -> tuple[np.ndarray, np.ndarray]:
        """Fold the current view into memory; return the belief (memory plus what is in view)."""
        scene: PrivilegedScene = priv["scene"]
        nav = scene.nav_graph
        if self.memory is None:
            self.memory = np.full(nav.num_cells + 1, UNKNOWN, dtype=np.int8)
            self.memory[-1] = WALL
            self.memory_object = np.full(nav.num_cells, -1, dtype=np.int64)
            self._cell_object = np.full(nav.num_cells, -1, dtype=np.int64)  # read only where visible
            for goal, cells in scene.object_cells.items():
                self._cell_object[list(cells)] = goal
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

    def plan(self, goal: int, state: int, nav: NavGraph, belief: np.ndarray, objects: np.ndarray) -> int:
        goal_cells = np.flatnonzero(objects == goal)
        at_goal = nav.state_cell[state] in goal_cells
        if at_goal and nav.stop_action is not None:
            return nav.stop_action
        if len(goal_cells):
            target_cells = np.zeros(nav.num_cells, dtype=bool)
            target_cells[goal_cells] = True
        else:
            target_cells = belief[:-1] == UNKNOWN
        key = (belief.tobytes(), target_cells.tobytes())
        if key != self._plan_key:
            self._step_cost = self._cost_of_belief[belief[nav.entered_cell]]
            turns = nav.entered_cell < 0
            self._step_cost[turns] = 1.0
            if nav.stop_action is not None:
                self._step_cost[:, nav.stop_action] = np.inf
            self._distance = distances_to(nav.free_next_state, target_cells[nav.state_cell], self._step_cost)
            self._plan_key = key
        action = greedy_action(nav.free_next_state, self._distance, state, nav.move_actions, self._step_cost)
        if action is None:  # nothing left to explore and the goal not in memory: wander
            action = nav.move_actions[self.rng.integers(len(nav.move_actions))]
        return action
