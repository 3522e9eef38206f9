"""The ConMaze core: B mazes and their task streams, stepped together in numpy.

``ConMazeEnv`` is this core with B = 1 and ``ConMazeVectorEnv`` with B = num_envs, so both envs run
exactly the same rules. A pose is ``cell * 4 + heading``; each maze's action table
``next_pose[pose, action]`` is built once at load, so a step is one table lookup per maze.

A maze is static, so its first-person view is a pure function of the pose: when a maze is loaded,
the views of all its poses are rendered in one batched call (with every other maze loaded at the
same time) and a step only indexes that table. Memory is bounded by the number of poses, so it stays
flat however long the stream runs.
"""

from __future__ import annotations

import numpy as np

from con_bench.envs.maze.layout import (
    GRID_SIZE,
    HEADING_DELTAS,
    LANDMARKS,
    MAX_LANDMARKS_PER_MAZE,
    NUM_HEADINGS,
    NUM_LANDMARKS,
    TEXTURE_SIZE,
    MazeLayout,
    generate_layout,
)
from con_bench.envs.maze.raycaster import MazeRenderer
from con_bench.envs.planning import UNREACHABLE, NavGraph, PrivilegedScene, distances_to, goal_distance_table, read_only
from con_bench.envs.task_stream import StreamStep, TaskStreams

ACTION_NAMES = ("move_forward", "turn_left", "turn_right", "stop")
MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, STOP = range(4)
GOAL_TEXT = tuple(f"go to the {lm.name}" for lm in LANDMARKS)

NUM_CELLS = GRID_SIZE * GRID_SIZE
NUM_POSES = NUM_CELLS * NUM_HEADINGS


def _free_space_graph(num_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose transitions of an empty grid: (state_cell, free_next_pose, entered_cell)."""
    pose = np.arange(NUM_POSES)
    cell, heading = pose // NUM_HEADINGS, pose % NUM_HEADINGS
    row, col = cell // GRID_SIZE + HEADING_DELTAS[heading, 0], cell % GRID_SIZE + HEADING_DELTAS[heading, 1]
    inside = (row >= 0) & (row < GRID_SIZE) & (col >= 0) & (col < GRID_SIZE)
    ahead = np.where(inside, row * GRID_SIZE + col, -1)
    next_pose = np.empty((NUM_POSES, num_actions), dtype=np.int64)
    next_pose[:, MOVE_FORWARD] = np.where(inside, ahead * NUM_HEADINGS + heading, pose)
    next_pose[:, TURN_LEFT] = cell * NUM_HEADINGS + (heading - 1) % NUM_HEADINGS
    next_pose[:, TURN_RIGHT] = cell * NUM_HEADINGS + (heading + 1) % NUM_HEADINGS
    if num_actions > STOP:
        next_pose[:, STOP] = pose
    entered = np.full((NUM_POSES, num_actions), -1, dtype=np.int64)
    entered[:, MOVE_FORWARD] = ahead
    return cell, next_pose, entered


class ConMazeCore:
    def __init__(
        self,
        num_mazes: int,
        image_size: tuple[int, int],
        fov_degrees: float,
        task_max_steps: int,
        max_steps: int | None,
        require_stop: bool,
        track_visibility: bool = False,
    ):
        height, width = image_size
        self.track_visibility = track_visibility
        self.num_mazes = num_mazes
        self._every_maze = np.arange(num_mazes)
        self.require_stop = require_stop
        self.num_actions = 4 if require_stop else 3
        self.renderer = MazeRenderer(width, height, fov_degrees)
        self.streams = TaskStreams(num_mazes, task_max_steps, max_steps)
        self.state_cell, self.free_next_pose, self.entered_cell = _free_space_graph(self.num_actions)

        b = num_mazes
        self.layouts: list[MazeLayout | None] = [None] * b
        self.scenes: list[PrivilegedScene | None] = [None] * b
        self.walls = np.ones((b, GRID_SIZE, GRID_SIZE), dtype=bool)
        self.textures = np.zeros((b, TEXTURE_SIZE, TEXTURE_SIZE, 3), dtype=np.uint8)
        self.backgrounds = np.zeros((b, height, 3), dtype=np.float32)
        self.landmark_ids = np.full((b, MAX_LANDMARKS_PER_MAZE), -1, dtype=np.int64)
        self.landmark_cells = np.zeros((b, MAX_LANDMARKS_PER_MAZE), dtype=np.int64)
        self.cell_object = np.full((b, NUM_CELLS), -1, dtype=np.int64)  # landmark id in each cell
        self.next_pose = np.zeros((b, NUM_POSES, self.num_actions), dtype=np.int64)
        self.goal_distance = np.full((b, NUM_LANDMARKS, NUM_POSES), UNREACHABLE, dtype=np.int32)
        self.pose = np.zeros(b, dtype=np.int64)
        # np.zeros maps pages lazily: poses in wall cells are never rendered and take no memory.
        self.views = np.zeros((b, NUM_POSES, height, width, 3), dtype=np.uint8)
        self.visible = np.zeros((b, NUM_POSES if track_visibility else 0, NUM_CELLS), dtype=bool)

    # -- scenes ---------------------------------------------------------------------------------
    def load(self, indices: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Generate a new maze for each slot b in ``indices`` from ``rngs[b]``, render its views and
        start its stream with a first goal."""
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        for b in indices:
            self._store_layout(int(b), generate_layout(rngs[b]))
        self._render_all_views(indices)
        for b in indices:
            b = int(b)
            layout = self.layouts[b]
            self.scenes[b] = self._privileged_scene(b)
            self.pose[b] = layout.start_cell * NUM_HEADINGS + layout.start_heading
            self.streams.restart(b)
            self.begin_task(b, rngs[b])

    def _store_layout(self, b: int, layout: MazeLayout) -> None:
        self.layouts[b] = layout
        self.walls[b] = layout.walls
        self.textures[b] = layout.wall_texture
        self.backgrounds[b] = self.renderer.background(layout.floor_rgb, layout.ceiling_rgb)
        n = len(layout.landmark_ids)
        self.landmark_ids[b] = -1
        self.landmark_ids[b, :n] = layout.landmark_ids
        self.landmark_cells[b, :n] = layout.landmark_cells
        self.cell_object[b] = -1
        self.cell_object[b, layout.landmark_cells] = layout.landmark_ids

        forward = self.free_next_pose[:, MOVE_FORWARD]
        blocked = layout.walls.ravel()[self.state_cell[forward]]
        self.next_pose[b] = self.free_next_pose
        self.next_pose[b, :, MOVE_FORWARD] = np.where(blocked, np.arange(NUM_POSES), forward)
        targets = self.state_cell[None, :] == layout.landmark_cells[:, None]
        dist = distances_to(self.next_pose[b], targets)  # (L, P)
        self.goal_distance[b] = UNREACHABLE
        self.goal_distance[b, layout.landmark_ids] = goal_distance_table(dist, 1 if self.require_stop else 0)

    def _render_all_views(self, indices: np.ndarray) -> None:
        """Render every pose on a free cell of the given mazes, in chunks that bound the memory."""
        free = ~self.walls[indices].reshape(len(indices), -1)[:, self.state_cell]  # (n, P)
        maze, pose = np.nonzero(free)
        maze = indices[maze]
        height, width = self.renderer.height, self.renderer.width
        chunk = max(16, 1_000_000 // (height * width))
        for start in range(0, len(pose), chunk):
            b, p = maze[start : start + chunk], pose[start : start + chunk]
            cells, headings = p // NUM_HEADINGS, p % NUM_HEADINGS
            self.views[b, p] = self.renderer.render(
                self.walls[b],
                self.textures[b],
                self.backgrounds[b],
                self.landmark_ids[b],
                self.landmark_cells[b],
                cells,
                headings,
            )
            if self.track_visibility:
                self.visible[b, p] = self.renderer.visible_cells(self.walls[b], cells, headings)

    def _privileged_scene(self, b: int) -> PrivilegedScene:
        layout = self.layouts[b]
        nav = NavGraph(
            state_cell=read_only(self.state_cell),
            next_state=read_only(self.next_pose[b].copy()),  # copies: the slot is reused by the next maze
            free_next_state=read_only(self.free_next_pose),
            entered_cell=read_only(self.entered_cell),
            move_actions=(MOVE_FORWARD, TURN_LEFT, TURN_RIGHT),
            stop_action=STOP if self.require_stop else None,
        )
        return PrivilegedScene(
            nav_graph=nav,
            goal_distance=read_only(self.goal_distance[b].copy()),
            blocked_cells=read_only(layout.walls.ravel()),
            object_cells={int(g): (int(c),) for g, c in zip(layout.landmark_ids, layout.landmark_cells)},
            layout=layout,
        )

    # -- the task protocol ----------------------------------------------------------------------
    def begin_task(self, b: int, rng: np.random.Generator) -> None:
        layout = self.layouts[b]
        here = self.cell_object[b, self.pose[b] // NUM_HEADINGS]
        goal = self.streams.begin_task(b, rng, layout.landmark_ids, satisfied=layout.landmark_ids == here)
        self.streams.shortest_path_length[b] = self.goal_distance[b, goal, self.pose[b]]

    def step(
        self, actions: np.ndarray, rngs: list[np.random.Generator], active: np.ndarray | None = None
    ) -> StreamStep:
        """Apply ``actions`` (B,) to the mazes selected by ``active`` (all when None)."""
        index = self._every_maze if active is None else np.flatnonzero(active)
        act = actions[index]
        self.pose[index] = self.next_pose[index, self.pose[index], act]
        at_goal = self.cell_object[index, self.pose[index] // NUM_HEADINGS] == self.streams.goal[index]
        if self.require_stop:
            at_goal &= act == STOP
        reached = np.zeros(self.num_mazes, dtype=bool)
        reached[index] = at_goal
        outcome = self.streams.step(reached, active)
        for b in np.flatnonzero(outcome.task_ended):
            self.begin_task(int(b), rngs[b])
        return outcome

    # -- observations ---------------------------------------------------------------------------
    def images(self, index: np.ndarray) -> np.ndarray:
        """First-person views (len(index), H, W, 3) of the mazes in ``index`` at their poses."""
        return self.views[index, self.pose[index]]

    def visible_cells(self, b: int) -> np.ndarray:
        """Flat indices of the cells the camera of maze b sees now (walls it hits included)."""
        if not self.track_visibility:
            raise RuntimeError("visibility is tracked only for privileged envs")
        return np.flatnonzero(self.visible[b, self.pose[b]])

    def privileged(self, b: int) -> dict:
        """Ground truth for privileged agents (experts); never part of the public observation."""
        p = int(self.pose[b])
        cell = p // NUM_HEADINGS
        return {
            "pose": p,
            "cell": (cell // GRID_SIZE, cell % GRID_SIZE),
            "heading": p % NUM_HEADINGS,
            "visible_cells": self.visible_cells(b),
            "scene": self.scenes[b],
        }
