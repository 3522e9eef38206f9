"""Dense perception targets from an env's ground truth: what one frame shows, the same for every env.

An image encoder pretrained to predict these from single frames learns what navigation needs to see
(which goal objects are in view, which way and how far they are, whether the way ahead is open)
before any sequence model is trained on it. They are read from a privileged env's
``info["privileged"]`` (the scene's ``PrivilegedScene``, the pose and the cells in view), so one code
path serves ConMaze and ConRoom:

| target | shape, dtype | meaning |
|---|---|---|
| ``goal_visible`` | (G,) bool | an instance of goal g stands in a cell the camera sees now |
| ``goal_steps`` | (G,) int16 | the oracle's actions to success for goal g from here; -1: not in the scene |
| ``goal_action`` | (G,) int8 | the first action of a shortest lattice path to goal g (stop at it); -1: none |
| ``forward_blocked`` | () bool | a forward move now would leave the agent where it is |

``goal_steps`` and ``goal_action`` hold for every goal in the scene, seen or not: trained only where
``goal_visible`` is set, they are a bearing and a distance; elsewhere they are map knowledge no
single frame holds. On ConRoom, whose poses are continuous, they are the planning lattice's (the
oracle's own approximation); ``forward_blocked`` is the exact motion model's.
"""

from __future__ import annotations

import numpy as np

from con_bench.envs.planning import UNREACHABLE, PrivilegedScene

PERCEPTION_TARGETS = ("goal_visible", "goal_steps", "goal_action", "forward_blocked")
NO_ACTION = -1  # goal_action where no path exists (or the goal is not in the scene)
NOT_IN_SCENE = -1  # goal_steps likewise
STEPS_MAX = np.iinfo(np.int16).max


class PerceptionLabeller:
    """Computes the targets at each step of one env's stream; per-scene tables are built once, when a
    step first shows a new scene."""

    def __init__(self, num_goals: int, forward_action: int):
        self.num_goals, self.forward_action = int(num_goals), int(forward_action)
        self._scene: PrivilegedScene | None = None

    def _prepare(self, scene: PrivilegedScene) -> None:
        nav = scene.nav_graph
        goals = np.array(sorted(scene.object_cells), dtype=np.int64)
        self._goals = goals
        self._cell_goals = np.zeros((nav.num_cells, self.num_goals), dtype=bool)  # cell -> goals standing in it
        for goal, cells in scene.object_cells.items():
            self._cell_goals[np.asarray(cells, dtype=np.int64), goal] = True
        # (goals in the scene, states): int64, so adding a step to UNREACHABLE cannot wrap
        self._tables = np.stack([np.asarray(scene.goal_distance[g], dtype=np.int64) for g in goals])
        self._moves = np.asarray(nav.move_actions, dtype=np.int64)
        self._scene = scene

    def __call__(self, privileged) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(goal_visible, goal_steps, goal_action, forward_blocked) at this step."""
        scene: PrivilegedScene = privileged["scene"]
        if scene is not self._scene:
            self._prepare(scene)
        nav, state = scene.nav_graph, int(privileged["pose"])
        visible = self._cell_goals[np.asarray(privileged["visible_cells"], dtype=np.int64)].any(axis=0)

        steps = np.full(self.num_goals, NOT_IN_SCENE, dtype=np.int16)
        here = self._tables[:, state]
        steps[self._goals] = np.where(here >= UNREACHABLE, NOT_IN_SCENE, np.minimum(here, STEPS_MAX))

        # greedy_action's choice for every goal at once: the cheapest move that changes the state,
        # ties to the earlier action
        after = nav.next_state[state, self._moves]
        value = np.where(after == state, np.inf, 1.0 + self._tables[:, after])
        best = np.argmin(value, axis=1)
        reachable = (value[np.arange(len(best)), best] <= UNREACHABLE) & (here < UNREACHABLE)
        chosen = np.where(reachable, self._moves[best], NO_ACTION)
        if nav.stop_action is not None:
            chosen = np.where(here == 1, nav.stop_action, chosen)
        actions = np.full(self.num_goals, NO_ACTION, dtype=np.int8)
        actions[self._goals] = chosen

        if scene.dynamics is not None:
            pose = tuple(privileged["exact_pose"])
            blocked = tuple(scene.dynamics.step(pose, self.forward_action)) == pose
        else:
            blocked = int(nav.next_state[state, self.forward_action]) == state
        return visible, steps, actions, bool(blocked)
