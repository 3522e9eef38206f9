"""ConRoom-v0: Continual Object Navigation in procedural multi-room houses (pybullet).

One house per ``reset``; object-category goals follow one another as in ConMaze (the same
``TaskStreams``). A task succeeds when the agent stands within ``success_distance`` of an instance
of the goal category (from the camera's floor point to the instance's footprint) and that instance
covers at least ``min_visible_fraction`` of the current frame (its pixels in the instance mask).
The contract (spaces, actions, info keys, rules) is documented in docs/envs.md.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order

from con_bench.planning import NavGraph, PrivilegedScene, distances_to, read_only
from con_bench.room.catalog import CATEGORIES, NUM_CATEGORIES
from con_bench.room.layout import GRID, NUM_HEADINGS, HouseLayout, generate_house
from con_bench.room.navigation import (
    ACTION_NAMES,
    HEADING_STEP,
    MOVE_AHEAD,
    MOVE_BACK,
    STOP,
    TURN_LEFT,
    TURN_LEFT_SMALL,
    TURN_RIGHT,
    TURN_RIGHT_SMALL,
    Lattice,
    footprint_distance,
    heading_yaw,
    move_target,
)
from con_bench.room.raster import Camera, Rasteriser
from con_bench.room.scene import HouseScene, floor_texture, raster_scene
from con_bench.task_stream import TaskStreams

GOAL_TEXT = tuple(f"find a {name}" for name in CATEGORIES)
UNREACHABLE = np.iinfo(np.int32).max
RENDERERS = ("raster", "tiny", "egl")
MAX_HOUSE_DRAWS = 20
PLAN_MARGIN = 0.1  # planners aim this much inside the success distance: the real pose is off-centre
FAR = 30.0


class GoalDistances:
    """Lattice distances to success for each goal category, computed when first asked for."""

    def __init__(self, next_state: np.ndarray, goal_states: dict[int, np.ndarray], stop_cost: int):
        self._next_state = next_state
        self._goal_states = goal_states
        self._stop_cost = stop_cost
        self._cache: dict[int, np.ndarray] = {}

    def __getitem__(self, goal: int) -> np.ndarray:
        goal = int(goal)
        if goal not in self._cache:
            table = np.full(len(self._next_state), UNREACHABLE, dtype=np.int32)
            states = self._goal_states.get(goal)
            if states is not None and len(states):
                mask = np.zeros(len(self._next_state), dtype=bool)
                mask[states] = True
                dist = distances_to(self._next_state, mask)
                finite = np.isfinite(dist)
                table[finite] = dist[finite].astype(np.int32) + self._stop_cost
            table.flags.writeable = False
            self._cache[goal] = table
        return self._cache[goal]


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
        num_rooms: rooms per house (1-5); random when None.
        success_distance: metres from the camera's floor point to an instance's footprint.
        min_visible_fraction: share of the frame's pixels the instance must cover to count as seen.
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
    ):
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        if num_rooms is not None and not 1 <= num_rooms <= 5:
            raise ValueError(f"num_rooms must be in 1..5 or None, got {num_rooms}")
        height, width = (int(image_size), int(image_size)) if np.isscalar(image_size) else map(int, image_size)
        self.render_mode = render_mode
        self.camera = Camera(width, height, vertical_fov_degrees, camera_height, camera_pitch_degrees)
        self.depth = depth
        self.require_stop = require_stop
        self.privileged = privileged
        self.renderer = renderer
        self.num_rooms = num_rooms
        self.success_distance = success_distance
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
        self._scene: HouseScene | None = None
        self.layout: HouseLayout | None = None

    # -- scenes ---------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new house from the seed. ``options`` may give ``"layout"`` (a HouseLayout to use
        instead of a generated one) and ``"pose"`` ((x, y, heading index) to start from)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"layout", "pose"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; ConRoom takes 'layout' and 'pose'")
        self._close_scene()
        layout = options.get("layout")
        if layout is not None and not isinstance(layout, HouseLayout):
            raise TypeError(f"options['layout'] must be a HouseLayout, got {type(layout).__name__}")
        for _ in range(MAX_HOUSE_DRAWS):
            self._load_house(layout if layout is not None else generate_house(self.np_random, self.num_rooms), options)
            if len(self.scene_goals) >= 2 or layout is not None:
                break
            self._close_scene()  # a rare house with under two findable categories: draw the next one
        if len(self.scene_goals) < 2:
            raise RuntimeError(f"this house has fewer than two findable goal categories: {self.scene_goals.tolist()}")
        self.goal_distance = GoalDistances(self.lattice.next_state, self._goal_states, 1 if self.require_stop else 0)
        self._privileged_scene = self._make_privileged_scene() if self.privileged else None
        self._render()
        self.streams.restart(0)
        self._begin_task()
        return self._observation(), self._info(False, False)

    def _load_house(self, layout: HouseLayout, options: dict) -> None:
        """Build the scene, lattice, start pose and success states of ``layout``."""
        self.layout = layout
        pybullet_renders = self.renderer != "raster"
        self._scene = HouseScene(
            self.layout,
            visuals=pybullet_renders,
            floor="rooms" if pybullet_renders else None,
            egl=self.renderer == "egl",
        )
        self._body_ids = np.zeros(max(self._scene.body_item, default=0) + 2, dtype=np.int32)  # body -> item + 1
        for body, k in self._scene.body_item.items():
            self._body_ids[body] = k + 1
        self._raster = raster_scene(self.layout, floor_texture(self.layout)) if not pybullet_renders else None
        self.lattice = Lattice(self.layout, self._scene, self.num_actions)
        self._item_cells = [self._cells_under(item.footprint) for item in self.layout.items]
        self._footprints = np.array([item.footprint for item in layout.items], dtype=np.float64).reshape(-1, 4)
        self._item_category = np.array([item.category for item in layout.items], dtype=np.int64)
        main = np.flatnonzero(self._main_region())
        cell = int(main[self.np_random.integers(len(main))])
        self.x, self.y = (float(v) for v in self.lattice.centres[cell])
        self.heading = int(self.np_random.integers(NUM_HEADINGS))
        if "pose" in options:
            x, y, heading = options["pose"]
            if not 0 <= int(heading) < NUM_HEADINGS or self.lattice.cell_of(x, y) < 0 or self._scene.collides(x, y):
                raise ValueError(
                    f"options['pose'] {options['pose']} is off the floor, in collision or has a "
                    f"heading outside 0..{NUM_HEADINGS - 1}"
                )
            self.x, self.y, self.heading = float(x), float(y), int(heading)
        reachable = self._reachable_cells(self.state)
        self._instance_states = [self._success_states(k, reachable) for k in range(len(self.layout.items))]
        goal_states: dict[int, list[np.ndarray]] = {}
        for item, states in zip(self.layout.items, self._instance_states):
            if len(states):
                goal_states.setdefault(item.category, []).append(states)
        self._goal_states = {g: np.unique(np.concatenate(s)) for g, s in goal_states.items()}
        self.scene_goals = np.array(sorted(self._goal_states), dtype=np.int64)

    def _close_scene(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    def close(self) -> None:
        self._close_scene()
        super().close()

    def _cells_under(self, footprint) -> np.ndarray:
        x0, y0, x1, y1 = footprint
        c = self.lattice.centres
        inside = (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1)
        centre = self.lattice.cell_of((x0 + x1) / 2, (y0 + y1) / 2)
        return np.union1d(np.flatnonzero(inside), [centre]).astype(np.int64)

    def _main_region(self) -> np.ndarray:
        """(num_cells,) bool: the free cells of the largest 8-connected free region."""
        free = ~self.lattice.blocked.reshape(self.lattice.depth, self.lattice.width)
        labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
        main = np.argmax(np.bincount(labels.ravel())[1:]) + 1
        return (labels == main).ravel()

    def _reachable_cells(self, state: int) -> np.ndarray:
        """(num_cells,) bool: the free cells whose every heading the lattice reaches from ``state``."""
        next_state = self.lattice.next_state
        n, a = next_state.shape
        graph = csr_matrix(
            (np.ones(n * a, dtype=np.int8), (np.repeat(np.arange(n), a), next_state.ravel())), shape=(n, n)
        )
        states = breadth_first_order(graph, state, directed=True, return_predecessors=False)
        cells = np.zeros(self.lattice.num_cells, dtype=bool)
        cells[states // NUM_HEADINGS] = True  # turning in place reaches every heading of a cell
        return cells & ~self.lattice.blocked

    def _success_states(self, k: int, reachable: np.ndarray) -> np.ndarray:
        """Lattice states from whose cell centre instance k is within reach (less PLAN_MARGIN), with
        one of three points on its vertical axis in view (with a margin) and in the line of sight
        (a pybullet ray through the point hits the instance first)."""
        item = self.layout.items[k]
        lat = self.lattice
        dist = footprint_distance(lat.centres[:, 0], lat.centres[:, 1], item.footprint)
        cells = np.flatnonzero((dist <= self.success_distance - PLAN_MARGIN) & reachable)
        if len(cells) == 0:
            return np.zeros(0, dtype=np.int64)
        x0, y0, z0, x1, y1, z1 = item.box
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        targets = np.array([[cx, cy, z0 + f * (z1 - z0)] for f in (0.25, 0.5, 0.9)])
        eyes = np.column_stack([lat.centres[cells], np.full(len(cells), self.camera.height_m)])
        starts, aims = np.repeat(eyes, len(targets), 0), np.tile(targets, (len(cells), 1))
        # Rays run on past the aim point: it may be in the air (above a seat, inside an open tray).
        hits = self._scene.first_hits(starts, starts + 2.5 * (aims - starts))
        sees = hits.reshape(len(cells), len(targets)) == k
        states = []
        for heading in range(NUM_HEADINGS):
            forward, right, up = self.camera.basis(heading_yaw(heading))
            offset = targets[None, :, :] - eyes[:, None, :]  # (cells, targets, 3)
            zc = offset @ forward
            xc, yc = offset @ right, offset @ up
            focal = self.camera.focal
            u = self.camera.width / 2 + focal * xc / np.maximum(zc, 1e-6)
            v = self.camera.height / 2 - focal * yc / np.maximum(zc, 1e-6)
            margin = 0.05
            in_view = (zc > 0.1) & (u > margin * self.camera.width) & (u < (1 - margin) * self.camera.width)
            in_view &= (v > margin * self.camera.height) & (v < (1 - margin) * self.camera.height)
            ok = (in_view & sees).any(axis=1)
            states.append(cells[ok] * NUM_HEADINGS + heading)
        return np.sort(np.concatenate(states))

    def _make_privileged_scene(self) -> PrivilegedScene:
        lat = self.lattice
        nav = NavGraph(
            state_cell=read_only(lat.state_cell),
            next_state=read_only(lat.next_state),
            free_next_state=read_only(lat.free_next_state),
            entered_cell=read_only(lat.entered_cell),
            move_actions=(MOVE_AHEAD, MOVE_BACK, TURN_LEFT, TURN_RIGHT, TURN_LEFT_SMALL, TURN_RIGHT_SMALL),
            stop_action=STOP if self.require_stop else None,
        )
        object_cells: dict[int, set] = {}
        success_states: dict[tuple[int, int], list] = {}
        for item, cells, states in zip(self.layout.items, self._item_cells, self._instance_states):
            if not len(states):
                continue
            object_cells.setdefault(item.category, set()).update(int(c) for c in cells)
            for c in cells:
                success_states.setdefault((item.category, int(c)), []).append(states)
        return PrivilegedScene(
            nav_graph=nav,
            goal_distance=self.goal_distance,
            blocked_cells=read_only(lat.blocked),
            object_cells={g: tuple(sorted(c)) for g, c in object_cells.items()},
            layout=self.layout,
            success_states={key: read_only(np.unique(np.concatenate(v))) for key, v in success_states.items()},
            dynamics=_RoomDynamics(self),
        )

    # -- stepping -------------------------------------------------------------------------------
    def step(self, action):
        if self.layout is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            names = ", ".join(f"{i}={name}" for i, name in enumerate(self.action_names))
            raise ValueError(
                f"invalid action {action!r} for ConRoom action space Discrete({self.num_actions}) ({names})"
            )
        action = int(action)
        self.x, self.y, self.heading = self._apply(self.x, self.y, self.heading, action)
        self._render()
        reached = self._goal_in_reach(int(self.streams.goal[0]))
        if self.require_stop:
            reached &= action == STOP
        outcome = self.streams.step(np.array([reached]))
        if outcome.task_ended[0]:
            self._begin_task()
        info = self._info(bool(outcome.task_success[0]), bool(outcome.task_timeout[0]))
        return self._observation(), float(outcome.task_success[0]), False, bool(outcome.truncated[0]), info

    def _apply(self, x: float, y: float, heading: int, action: int) -> tuple[float, float, int]:
        if action in (MOVE_AHEAD, MOVE_BACK):
            nx, ny = move_target(x, y, heading, action)
            if self.lattice.cell_of(nx, ny) < 0 or self._scene.collides(nx, ny):
                return x, y, heading  # a move that would collide leaves the agent in place
            return nx, ny, heading
        if action in HEADING_STEP:
            return x, y, (heading + HEADING_STEP[action]) % NUM_HEADINGS
        return x, y, heading  # stop

    def _render(self) -> None:
        yaw = heading_yaw(self.heading)
        if self._raster is not None:
            self._rgb, self._depth, self._ids = self._rasteriser.render(self._raster, self.x, self.y, yaw)
        else:
            self._rgb, self._depth, self._ids = self._pybullet_render(yaw)

    def _pybullet_render(self, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import pybullet

        cam = self.camera
        forward, _, up = cam.basis(yaw)
        eye = np.array([self.x, self.y, cam.height_m])
        view = pybullet.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
        near = 0.05
        proj = pybullet.computeProjectionMatrixFOV(cam.vertical_fov_degrees, cam.width / cam.height, near, FAR)
        kind = pybullet.ER_TINY_RENDERER if self.renderer == "tiny" else pybullet.ER_BULLET_HARDWARE_OPENGL
        _, _, rgba, depth_buffer, seg = pybullet.getCameraImage(
            cam.width, cam.height, view, proj, shadow=0, renderer=kind, physicsClientId=self._scene.client
        )
        rgb = np.ascontiguousarray(np.reshape(rgba, (cam.height, cam.width, 4))[..., :3], dtype=np.uint8)
        d = np.reshape(depth_buffer, (cam.height, cam.width))
        depth = (FAR * near / (FAR - (FAR - near) * d)).astype(np.float32)
        seg = np.reshape(seg, (cam.height, cam.width)).astype(np.int64)
        lookup = self._body_ids
        ids = np.where((seg >= 0) & (seg < len(lookup)), lookup[np.clip(seg, 0, len(lookup) - 1)], 0)
        return rgb, depth, ids.astype(np.int32)

    def instance_pixels(self) -> np.ndarray:
        """(num_items,) pixels of each instance in the current frame."""
        return np.bincount(self._ids.ravel(), minlength=len(self.layout.items) + 1)[1:]

    def instances_found(self) -> np.ndarray:
        """(num_items,) bool: each instance is near enough and visible enough to count as found."""
        near = footprint_distance(self.x, self.y, self._footprints.T) <= self.success_distance
        return near & (self.instance_pixels() >= self.min_visible_pixels)

    def _goal_in_reach(self, goal: int) -> bool:
        return bool(self.instances_found()[self._item_category == goal].any())

    def _begin_task(self) -> None:
        satisfied = np.isin(self.scene_goals, self._item_category[self.instances_found()])
        goal = self.streams.begin_task(0, self.np_random, self.scene_goals, satisfied=satisfied)
        self.streams.shortest_path_length[0] = self.goal_distance[goal][self.state]

    # -- observations ---------------------------------------------------------------------------
    @property
    def state(self) -> int:
        """The lattice state of the current pose."""
        return self.lattice.state_of(self.x, self.y, self.heading)

    def _observation(self) -> dict:
        obs = {"image": self._rgb.copy(), "goal": int(self.streams.goal[0])}
        if self.depth:
            obs["depth"] = np.minimum(self._depth, FAR)
        return obs

    def render(self):
        if self.render_mode == "rgb_array":
            return self._rgb.copy()
        return None

    def render_top_down(self, pixels_per_metre: int = 40) -> np.ndarray:
        """A map of the house with its items, the agent and the current goal's instances (for humans)."""
        from con_bench.room.top_down import render_top_down

        return render_top_down(
            self.layout, self.x, self.y, heading_yaw(self.heading), int(self.streams.goal[0]), pixels_per_metre
        )

    def visible_cells(self, stride: int = 6) -> np.ndarray:
        """Cells the camera sees now (from the depth of every ``stride``-th pixel), plus the cells
        within 0.6 m of the agent, which the camera looks over."""
        cam = self.camera
        forward, right, up = cam.basis(heading_yaw(self.heading))
        rows = np.arange(stride // 2, cam.height, stride)
        cols = np.arange(stride // 2, cam.width, stride)
        a = (cols + 0.5 - cam.width / 2) / cam.focal
        b = -(rows + 0.5 - cam.height / 2) / cam.focal
        depth = self._depth[np.ix_(rows, cols)].astype(np.float64)
        depth = np.minimum(depth, 20.0)
        direction = forward[None, None, :] + a[None, :, None] * right + b[:, None, None] * up
        points = np.array([self.x, self.y, cam.height_m]) + depth[..., None] * direction
        # A point on a surface belongs to the cell just behind it along the ray.
        points = points + 0.02 * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
        col = np.floor(points[..., 0] / GRID).astype(np.int64)
        row = np.floor(points[..., 1] / GRID).astype(np.int64)
        lat = self.lattice
        ok = (col >= 0) & (col < lat.width) & (row >= 0) & (row < lat.depth)
        seen = row[ok] * lat.width + col[ok]
        near = np.flatnonzero(np.hypot(lat.centres[:, 0] - self.x, lat.centres[:, 1] - self.y) <= 0.6)
        return np.union1d(seen, near)

    def _info(self, success: bool, timeout: bool) -> dict[str, Any]:
        s = self.streams
        info = {
            "goal_text": GOAL_TEXT[s.goal[0]],
            "task_index": int(s.task_index[0]),
            "task_step": int(s.task_step[0]),
            "task_success": success,
            "task_timeout": timeout,
            "shortest_path_length": int(s.shortest_path_length[0]),
            "stream_step": int(s.step_count[0]),
        }
        if self.privileged:
            cell = self.lattice.cell_of(self.x, self.y)
            info["privileged"] = {
                "pose": self.state,
                "cell": (cell // self.lattice.width, cell % self.lattice.width),
                "heading": self.heading,
                "position": (self.x, self.y),
                "exact_pose": (self.x, self.y, self.heading),
                "visible_cells": self.visible_cells(),
                "scene": self._privileged_scene,
            }
        return info


class _RoomDynamics:
    """The env's exact motion model for planners: poses are (x, y, heading)."""

    def __init__(self, env: ConRoomEnv):
        self._env = env

    def step(self, pose: tuple, action: int) -> tuple:
        return self._env._apply(pose[0], pose[1], pose[2], action)

    def state_of(self, pose: tuple) -> int:
        return self._env.lattice.state_of(pose[0], pose[1], pose[2])
