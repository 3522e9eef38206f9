"""ConRoom-v0: Continual Object Navigation in procedural multi-room houses (pybullet).

One house per ``reset``; object-category goals follow one another as in ConMaze (the same
``TaskStreams``). A task succeeds when the agent stands within ``success_distance`` of an instance
of the goal category (from the camera's floor point to the instance's footprint) and that instance
covers at least ``min_visible_fraction`` of the current frame (its pixels in the instance mask).
The house itself (geometry, lattice, success, visibility, rendering) is a ``House`` (core.py); this
module adds the task stream, the agent's pose and Gymnasium's API. The contract (spaces, actions,
info keys, rules) is documented in docs/envs.md.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from con_bench.envs.contract import PrivilegedInfo, check_render_mode, image_shape, invalid_action_error
from con_bench.envs.room.catalog import CATEGORIES, NUM_CATEGORIES
from con_bench.envs.room.house import FAR, RENDERERS, House
from con_bench.envs.room.layout import NUM_HEADINGS, ROOM_COUNTS, HouseLayout, generate_house
from con_bench.envs.room.navigation import ACTION_NAMES, STOP, heading_yaw
from con_bench.envs.room.raster import Camera, Rasteriser
from con_bench.envs.task_stream import TaskStreams
from con_bench.errors import InvalidInput

GOAL_TEXT = tuple(f"find a {name}" for name in CATEGORIES)
MAX_HOUSE_DRAWS = 20


class ConRoomEnv(gym.Env):
    """A persistent procedural house per ``reset``; goals follow one another until ``max_steps``.

    Args:
        render_mode: ``"rgb_array"`` makes ``render()`` return the first-person view.
        image_size: (height, width) of the observation; 224 x 394 as in SPOC.
        vertical_fov_degrees, camera_height, camera_pitch_degrees: the camera (pitched down so
            that objects within reach are in view).
        depth: add a float32 ``depth`` observation (metres along the view axis, at most 30).
        max_steps: steps per stream before ``truncated``; ``None`` for an unbounded stream.
        task_max_steps: steps a task may take before it times out and the next goal starts.
        require_stop: add a ``stop`` action; a task succeeds only when stop is taken at a goal.
        privileged: put ground truth (pose, lattice, objects, visibility) under ``info["privileged"]``.
        renderer: ``"raster"`` (the fast built-in rasteriser), ``"tiny"`` (pybullet's TinyRenderer)
            or ``"egl"`` (pybullet's hardware OpenGL through its EGL plugin; needs a GPU driver).
        num_rooms: rooms per house (1-8); random (3-8, mostly 4-6) when None.
        success_distance: metres from the camera's floor point to an instance's footprint.
        min_visible_fraction: share of the frame's pixels the instance must cover to count as seen.
        min_goal_distance: metres along the floor; a new goal is drawn among the categories with no
            findable instance nearer than this to the agent (among all when none is that far).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: str | None = None,
        image_size: tuple[int, int] = (224, 394),
        vertical_fov_degrees: float = 59.0,
        camera_height: float = 1.4,
        camera_pitch_degrees: float = -40.0,
        depth: bool = False,
        max_steps: int | None = 5000,
        task_max_steps: int = 1000,
        require_stop: bool = False,
        privileged: bool = False,
        renderer: str = "raster",
        num_rooms: int | None = None,
        success_distance: float = 1.0,
        min_visible_fraction: float = 0.001,
        min_goal_distance: float = 4.0,
    ):
        check_render_mode(render_mode)
        if renderer not in RENDERERS:
            raise InvalidInput(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        if num_rooms is not None and not 1 <= num_rooms <= max(ROOM_COUNTS):
            raise InvalidInput(f"num_rooms must be in 1..{max(ROOM_COUNTS)} or None, got {num_rooms}")
        height, width = image_shape(image_size)
        self.render_mode = render_mode
        self.camera = Camera(width, height, vertical_fov_degrees, camera_height, camera_pitch_degrees)
        self.depth_observation = depth
        self.require_stop = require_stop
        self.privileged = privileged
        self.renderer = renderer
        self.num_rooms = num_rooms
        self.success_distance = success_distance
        self.min_goal_distance = min_goal_distance
        self.min_visible_pixels = max(1, int(round(min_visible_fraction * width * height)))
        self.num_actions = 7 if require_stop else 6
        self.action_names = ACTION_NAMES[: self.num_actions]
        observation = {
            "image": spaces.Box(0, 255, shape=(height, width, 3), dtype=np.uint8),
            "goal": spaces.Discrete(NUM_CATEGORIES),
        }
        if depth:
            observation["depth"] = spaces.Box(0.0, FAR, shape=(height, width), dtype=np.float32)
        self.observation_space = spaces.Dict(observation)
        self.action_space = spaces.Discrete(self.num_actions)
        self.streams = TaskStreams(1, task_max_steps, max_steps)
        self._rasteriser = Rasteriser(self.camera)
        self.house: House | None = None

    # -- scenes ---------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new house from the seed. ``options`` may give ``"layout"`` (a HouseLayout to use
        instead of a generated one) and ``"pose"`` ((x, y, heading index) to start from)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"layout", "pose"}
        if unknown:
            raise InvalidInput(f"unknown reset options {sorted(unknown)}; ConRoom takes 'layout' and 'pose'")
        layout = options.get("layout")
        if layout is not None and not isinstance(layout, HouseLayout):
            raise TypeError(f"options['layout'] must be a HouseLayout, got {type(layout).__name__}")
        self._close_house()
        for _ in range(MAX_HOUSE_DRAWS):
            self._load_house(layout if layout is not None else generate_house(self.np_random, self.num_rooms), options)
            if len(self.house.scene_goals) >= 2 or layout is not None:
                break
            self._close_house()  # a rare house with under two findable categories: draw the next one
        if len(self.house.scene_goals) < 2:
            raise RuntimeError(
                f"this house has fewer than two findable goal categories: {self.house.scene_goals.tolist()}"
            )
        self._privileged_scene = self.house.privileged_scene(self.require_stop) if self.privileged else None
        self._render()
        self.streams.restart(0)
        self._begin_task()
        none = np.zeros(1, dtype=bool)
        return self._observation(), self._info(none, none)

    def _load_house(self, layout: HouseLayout, options: dict) -> None:
        """Build ``layout``'s house and draw the start pose (or take ``options["pose"]``)."""
        house = House(
            layout,
            self.camera,
            self.num_actions,
            self.success_distance,
            self.min_visible_pixels,
            self.renderer,
            self._rasteriser,
        )
        self.house = house
        main = np.flatnonzero(house.main_region())
        cell = int(main[self.np_random.integers(len(main))])
        self.x, self.y = (float(v) for v in house.lattice.centres[cell])
        self.heading = int(self.np_random.integers(NUM_HEADINGS))
        if "pose" in options:
            x, y, heading = options["pose"]
            if (
                not 0 <= int(heading) < NUM_HEADINGS
                or house.lattice.cell_of(x, y) < 0
                or house.collision.collides(x, y)
            ):
                raise InvalidInput(
                    f"options['pose'] {options['pose']} is off the floor, in collision or has a "
                    f"heading outside 0..{NUM_HEADINGS - 1}"
                )
            self.x, self.y, self.heading = float(x), float(y), int(heading)
        house.settle(self.state, 1 if self.require_stop else 0)

    def _close_house(self) -> None:
        if self.house is not None:
            self.house.close()
            self.house = None

    def close(self) -> None:
        self._close_house()
        super().close()

    @property
    def rasteriser(self) -> Rasteriser:
        """The renderer of every house of this env (one object, so the equivalence tests and
        benchmarks can swap in the reference kernels for all of them)."""
        return self._rasteriser

    @property
    def layout(self) -> HouseLayout | None:
        return None if self.house is None else self.house.layout

    @property
    def lattice(self):
        return self.house.lattice

    @property
    def scene_goals(self) -> np.ndarray:
        return self.house.scene_goals

    @property
    def goal_distance(self):
        return self.house.goal_distance

    # -- stepping -------------------------------------------------------------------------------
    def step(self, action):
        if self.house is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise invalid_action_error("ConRoom", action, self.action_names)
        action = int(action)
        self.x, self.y, self.heading = self.house.dynamics.step((self.x, self.y, self.heading), action)
        self._render()
        reached = self._goal_in_reach(int(self.streams.goal[0]))
        if self.require_stop:
            reached &= action == STOP
        outcome = self.streams.step(np.array([reached]))
        if outcome.task_ended[0]:
            self._begin_task()
        info = self._info(outcome.task_success, outcome.task_timeout)
        return self._observation(), float(outcome.task_success[0]), False, bool(outcome.truncated[0]), info

    def _render(self) -> None:
        # The frame of the current pose: its colours, depth (m) and instance ids (item index + 1, 0: none).
        self._rgb, self.depth_image, self.instance_ids = self.house.render(self.x, self.y, self.heading)

    def set_pose(self, x: float, y: float, heading: int) -> None:
        """Move the agent to a pose and render it, outside the task stream (for pictures and
        tests: the stream's counters do not move)."""
        self.x, self.y, self.heading = float(x), float(y), int(heading)
        self._render()

    def instance_pixels(self) -> np.ndarray:
        """(num_items,) pixels of each instance in the current frame."""
        return self.house.instance_pixels(self.instance_ids)

    def instances_found(self) -> np.ndarray:
        """(num_items,) bool: each instance is near enough and visible enough to count as found."""
        return self.house.instances_found(self.x, self.y, self.instance_ids)

    def _goal_in_reach(self, goal: int) -> bool:
        return bool(self.instances_found()[self.house.item_category == goal].any())

    def _begin_task(self) -> None:
        house = self.house
        satisfied = np.isin(house.scene_goals, house.item_category[self.instances_found()])
        if self.min_goal_distance > 0:
            near = house.floor_distances(self.x, self.y) < self.min_goal_distance
            far_enough = ~near & (house.scene_goals != self.streams.goal[0])
            if far_enough.any():
                satisfied |= near
        goal = self.streams.begin_task(0, self.np_random, house.scene_goals, satisfied=satisfied)
        self.streams.shortest_path_length[0] = house.goal_distance[goal][self.state]

    # -- observations ---------------------------------------------------------------------------
    @property
    def state(self) -> int:
        """The lattice state of the current pose."""
        return self.house.lattice.state_of(self.x, self.y, self.heading)

    def _observation(self) -> dict:
        obs = {"goal": int(self.streams.goal[0]), "image": self._rgb.copy()}  # the space's (sorted) key order
        if self.depth_observation:
            obs = {"depth": np.minimum(self.depth_image, FAR), **obs}
        return obs

    @property
    def max_steps(self) -> int | None:
        """Steps of a stream (None: unbounded); the env truncates there itself (no TimeLimit)."""
        return self.streams.max_steps

    def render(self):
        if self.render_mode == "rgb_array":
            return self._rgb.copy()
        return None

    def render_top_down(self, pixels_per_metre: int = 40) -> np.ndarray:
        """A map of the house with its items, the agent and the current goal's instances (for humans)."""
        from con_bench.envs.room.top_down import render_top_down

        return render_top_down(
            self.layout, self.x, self.y, heading_yaw(self.heading), int(self.streams.goal[0]), pixels_per_metre
        )

    def agent_map_point(self, pixels_per_metre: int = 40) -> tuple[int, int]:
        """Where the agent is on ``render_top_down``'s map, in pixels (x, y)."""
        from con_bench.envs.room.top_down import map_point

        return map_point(self.layout, self.x, self.y, pixels_per_metre)

    def visible_cells(self, stride: int = 6) -> np.ndarray:
        """Cells the camera sees now (see ``House.visible_cells``)."""
        return self.house.visible_cells(self.x, self.y, self.heading, self.depth_image, stride)

    def _info(self, success: np.ndarray, timeout: np.ndarray) -> dict[str, Any]:
        info = self.streams.info(GOAL_TEXT, success, timeout, b=0)
        if self.privileged:
            lat = self.house.lattice
            cell = lat.cell_of(self.x, self.y)
            info["privileged"] = PrivilegedInfo(
                {
                    "pose": self.state,
                    "cell": (cell // lat.columns, cell % lat.columns),
                    "heading": self.heading,
                    "position": (self.x, self.y),
                    "exact_pose": (self.x, self.y, self.heading),
                    "visible_cells": self.visible_cells(),
                    "scene": self._privileged_scene,
                }
            )
        return info
