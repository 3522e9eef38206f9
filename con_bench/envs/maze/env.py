"""ConMaze-v0: Continual Object Navigation in first-person 15x15 grid mazes.

Thin Gymnasium wrappers over ``ConMazeCore``: ``ConMazeEnv`` is one maze, ``ConMazeVectorEnv`` many
mazes stepped in one numpy call. The contract (spaces, actions, info keys, protocol rules) is
documented in docs/envs.md.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from con_bench.envs.contract import PrivilegedInfo, check_render_mode, image_shape, invalid_action_error
from con_bench.envs.maze.core import ACTION_NAMES, GOAL_TEXT, ConMazeCore
from con_bench.envs.maze.layout import NUM_LANDMARKS
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS  # noqa: F401  (re-exported)
from con_bench.errors import InvalidInput


def _observation_space(height: int, width: int) -> spaces.Dict:
    return spaces.Dict(  # Dict sorts its keys: observations are built in the same order
        {
            "goal": spaces.Discrete(NUM_LANDMARKS),
            "image": spaces.Box(0, 255, shape=(height, width, 3), dtype=np.uint8),
        }
    )


def _build_core(
    num_mazes: int,
    render_mode: str | None,
    image_size: int | tuple[int, int] = 64,
    fov_degrees: float = 90.0,
    max_steps: int | None = 5000,
    task_max_steps: int = 500,
    require_stop: bool = False,
    privileged: bool = False,
) -> ConMazeCore:
    check_render_mode(render_mode)
    return ConMazeCore(
        num_mazes, image_shape(image_size), fov_degrees, task_max_steps, max_steps, require_stop, privileged
    )


class ConMazeEnv(gym.Env):
    """One persistent maze per ``reset``; goals follow one another until ``max_steps``.

    Args:
        render_mode: ``"rgb_array"`` makes ``render()`` return the first-person view.
        image_size: observation height and width (an int for square images).
        fov_degrees: horizontal field of view.
        max_steps: steps per stream before ``truncated``; ``None`` for an unbounded stream.
        task_max_steps: steps a task may take before it times out and the next goal starts.
        require_stop: add a ``stop`` action; a task succeeds only when stop is taken at the goal.
        privileged: put ground truth (pose, map, objects, visibility) under ``info["privileged"]``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: str | None = None,
        image_size: int | tuple[int, int] = 64,
        fov_degrees: float = 90.0,
        max_steps: int | None = 5000,
        task_max_steps: int = 500,
        require_stop: bool = False,
        privileged: bool = False,
    ):
        self._core = _build_core(
            1, render_mode, image_size, fov_degrees, max_steps, task_max_steps, require_stop, privileged
        )
        self.render_mode = render_mode
        self.privileged = privileged
        self.observation_space = _observation_space(self._core.renderer.height, self._core.renderer.width)
        self.action_space = spaces.Discrete(self._core.num_actions)
        self.action_names = ACTION_NAMES[: self._core.num_actions]
        self._all = np.zeros(1, dtype=np.int64)
        self._action = np.zeros(1, dtype=np.int64)

    @property
    def core(self) -> ConMazeCore:
        return self._core

    @property
    def max_steps(self) -> int | None:
        """Steps of a stream (None: unbounded); the env truncates there itself (no TimeLimit)."""
        return self._core.streams.max_steps

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._core.load(self._all, [self.np_random])
        info = self._info(np.zeros(1, dtype=bool), np.zeros(1, dtype=bool))
        return self._observation(), info

    def step(self, action):
        if self._core.layouts[0] is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise invalid_action_error("ConMaze", action, self.action_names)
        self._action[0] = int(action)
        outcome = self._core.step(self._action, [self.np_random])
        info = self._info(outcome.task_success, outcome.task_timeout)
        return self._observation(), float(outcome.task_success[0]), False, bool(outcome.truncated[0]), info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._core.images(self._all)[0]
        return None

    def render_top_down(self, cell_pixels: int = 16) -> np.ndarray:
        """A map of the whole maze with the landmarks, the agent and its current goal (for humans)."""
        from con_bench.envs.maze.top_down import render_top_down  # cv2 is slow to import; only maps need it

        core = self._core
        return render_top_down(core.layouts[0], int(core.pose[0]), int(core.streams.goal[0]), cell_pixels)

    def agent_map_point(self, cell_pixels: int = 16) -> tuple[int, int]:
        """Where the agent is on ``render_top_down``'s map, in pixels (x, y)."""
        from con_bench.envs.maze.top_down import map_point

        return map_point(int(self._core.pose[0]), cell_pixels)

    def _observation(self) -> dict:
        return {"goal": int(self._core.streams.goal[0]), "image": self._core.images(self._all)[0]}

    def _info(self, success: np.ndarray, timeout: np.ndarray) -> dict:
        info = self._core.streams.info(GOAL_TEXT, success, timeout, b=0)
        if self.privileged:
            info["privileged"] = PrivilegedInfo(self._core.privileged(0))
        return info


class ConMazeVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` independent ConMaze streams stepped together in numpy (next-step autoreset).

    Sub-env i seeded with ``seed + i`` produces exactly the stream of ``ConMazeEnv`` reset with
    that seed. After a stream truncates, the next ``step`` ignores that env's action and returns
    the first observation of a fresh maze (reward 0, not truncated).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, render_mode: str | None = None, **settings):
        """``settings`` are ConMazeEnv's keyword arguments, with the same defaults."""
        if num_envs < 1:
            raise InvalidInput(f"num_envs must be >= 1, got {num_envs}")
        self._core = _build_core(num_envs, render_mode, **settings)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.privileged = self._core.track_visibility
        self.single_observation_space = _observation_space(self._core.renderer.height, self._core.renderer.width)
        self.single_action_space = spaces.Discrete(self._core.num_actions)
        self.action_names = ACTION_NAMES[: self._core.num_actions]
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator] = []
        self._all = np.arange(num_envs)
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    @property
    def core(self) -> ConMazeCore:
        return self._core

    @property
    def max_steps(self) -> int | None:
        """Steps of a stream (None: unbounded); the env truncates there itself (no TimeLimit)."""
        return self._core.streams.max_steps

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs if not self._rngs else None
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InvalidInput(f"got {len(seeds)} seeds for {self.num_envs} envs")
        if seeds is not None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._core.load(self._all, self._rngs)
        self._needs_reset[:] = False
        none = np.zeros(self.num_envs, dtype=bool)
        return self._observation(), self._info(none, none)

    def step(self, actions):
        if not self._rngs:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise InvalidInput(f"actions must be {self.num_envs} integers, got {actions!r}")
        bad = (actions < 0) | (actions >= self._core.num_actions)
        bad &= ~self._needs_reset
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise invalid_action_error("ConMaze", actions[i], self.action_names)

        resetting = self._needs_reset.copy()
        if resetting.any():
            self._core.load(np.flatnonzero(resetting), self._rngs)
        outcome = self._core.step(actions, self._rngs, active=~resetting)
        self._needs_reset = outcome.truncated.copy()
        rewards = outcome.task_success.astype(np.float32)
        terminations = np.zeros(self.num_envs, dtype=bool)
        return (
            self._observation(),
            rewards,
            terminations,
            outcome.truncated,
            self._info(outcome.task_success, outcome.task_timeout),
        )

    def reset_streams(self, indices, seeds: list[int] | None = None) -> tuple[dict, dict]:
        """Start a fresh maze now on the streams ``indices`` (from ``seeds``, else drawn from their
        own generators as the next-step autoreset would), for wrappers that reset in the step that
        ended a stream (SB3)."""
        indices = np.asarray(indices, dtype=np.int64)
        if seeds is not None:
            if len(seeds) != len(indices):
                raise InvalidInput(f"got {len(seeds)} seeds for {len(indices)} streams")
            for b, seed in zip(indices, seeds):
                self._rngs[b] = seeding.np_random(int(seed))[0]
        if len(indices):
            self._core.load(indices, self._rngs)
            self._needs_reset[indices] = False
        none = np.zeros(self.num_envs, dtype=bool)
        return self._observation(), self._info(none, none)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each stream's view, a tuple of frames as Gymnasium 1.x vector envs return them."""
        if self.render_mode == "rgb_array":
            return tuple(self._core.images(self._all))
        return None

    def render_top_down(self, b: int = 0, cell_pixels: int = 16) -> np.ndarray:
        """The map of stream ``b`` (see ``ConMazeEnv.render_top_down``)."""
        from con_bench.envs.maze.top_down import render_top_down

        core = self._core
        return render_top_down(core.layouts[b], int(core.pose[b]), int(core.streams.goal[b]), cell_pixels)

    def agent_map_point(self, b: int = 0, cell_pixels: int = 16) -> tuple[int, int]:
        from con_bench.envs.maze.top_down import map_point

        return map_point(int(self._core.pose[b]), cell_pixels)

    def _observation(self) -> dict:
        return {"goal": self._core.streams.goal.copy(), "image": self._core.images(self._all)}

    def _info(self, success: np.ndarray, timeout: np.ndarray) -> dict:
        info = self._core.streams.info(GOAL_TEXT, success, timeout)
        if self.privileged:
            info["privileged"] = np.empty(self.num_envs, dtype=object)
            for b in range(self.num_envs):
                info["privileged"][b] = PrivilegedInfo(self._core.privileged(b))
        present = np.ones(self.num_envs, dtype=bool)
        for key in list(info):
            info[f"_{key}"] = present
        return info
