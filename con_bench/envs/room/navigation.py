"""ConRoom's navigation lattice: the occupancy grid, the pose graph the experts plan on, and the
poses from which each goal instance counts as found.

The agent's position is continuous but its heading is always a multiple of 6 degrees. The lattice
quantises position to the 0.2 m floor-plan grid (``GRID``) and keeps all 60 headings: a state is
``cell * 60 + heading``. A cell is blocked when the agent's cylinder at its centre collides
(``HouseCollision`` decides); the real agent may stand in a blocked cell near its edge, so moves out of
blocked cells are allowed. From a cell centre, "move_forward" and "move_backward" lead to the cell holding the
point 0.2 m away along the heading (staying put if that cell is blocked or off the grid), turns
change the heading by 1 or 5 steps. Every action costs 1, except a move the lattice rounds into a
diagonal cell (0.28 m away): it costs sqrt(2), the real moves of 0.2 m that distance takes.
``shortest_path_length`` is the lattice distance from the task's start state, rounded to whole
actions; the env moves the real, continuous pose, so an agent can sometimes beat it by a step or two.
"""

from __future__ import annotations

import math

import numpy as np

from con_bench.envs.room.collision import HouseCollision
from con_bench.envs.room.layout import GRID, NUM_HEADINGS, HouseLayout

MOVE_FORWARD, MOVE_BACKWARD, TURN_LEFT, TURN_RIGHT, TURN_LEFT_SMALL, TURN_RIGHT_SMALL, STOP = range(7)
ACTION_NAMES = (  # ConMaze's scheme: move_*, turn_*, stop
    "move_forward",
    "move_backward",
    "turn_left",
    "turn_right",
    "turn_left_small",
    "turn_right_small",
    "stop",
)
MOVE_DISTANCE = 0.2
HEADING_STEP = {TURN_LEFT: 5, TURN_RIGHT: -5, TURN_LEFT_SMALL: 1, TURN_RIGHT_SMALL: -1}  # in 6 degree steps
HEADING_RADIANS = 2 * math.pi / NUM_HEADINGS


def heading_yaw(heading: int) -> float:
    return heading * HEADING_RADIANS


def move_target(x: float, y: float, heading: int, action: int) -> tuple[float, float]:
    sign = 1.0 if action == MOVE_FORWARD else -1.0
    yaw = heading_yaw(heading)
    return x + sign * MOVE_DISTANCE * math.cos(yaw), y + sign * MOVE_DISTANCE * math.sin(yaw)


def grid_cell(x: float, y: float, columns: int, rows: int) -> int:
    """The cell holding point (x, y) on a grid of ``columns`` (x) by ``rows`` (y) cells; -1 off the grid."""
    col, row = math.floor(x / GRID), math.floor(y / GRID)
    if 0 <= col < columns and 0 <= row < rows:
        return row * columns + col
    return -1


class Lattice:
    """Cells and states of one house."""

    def __init__(self, layout: HouseLayout, collision: HouseCollision, num_actions: int):
        self.columns, self.rows = layout.size_cells  # the lattice's grid: x columns, y rows
        self.num_cells = self.columns * self.rows
        self.num_actions = num_actions
        cell = np.arange(self.num_cells)
        self.centres = np.stack([(cell % self.columns + 0.5) * GRID, (cell // self.columns + 0.5) * GRID], 1)
        self.blocked = collision.collides_many(self.centres)
        self.state_cell, self.free_next_state, self.entered_cell = self._free_graph()
        self.next_state = self.free_next_state.copy()
        moves = [MOVE_FORWARD, MOVE_BACKWARD]
        entered = self.entered_cell[:, moves]
        stuck = (entered < 0) | self.blocked[np.maximum(entered, 0)]
        states = np.arange(len(self.state_cell))
        self.next_state[:, moves] = np.where(stuck, states[:, None], self.free_next_state[:, moves])
        # A move that the lattice rounds into a diagonal cell covers 0.28 m, which takes the real
        # agent sqrt(2) moves of 0.2 m: it costs that much, so lattice distances stay achievable.
        self.step_cost = np.ones(self.next_state.shape)
        target = np.maximum(entered, 0)
        diagonal = (target % self.columns != self.state_cell[:, None] % self.columns) & (
            target // self.columns != self.state_cell[:, None] // self.columns
        )
        self.step_cost[:, moves] = np.where(diagonal & ~stuck, np.sqrt(2.0), 1.0)

    def cell_of(self, x: float, y: float) -> int:
        """The cell holding point (x, y); -1 off the grid."""
        return grid_cell(x, y, self.columns, self.rows)

    def state_of(self, x: float, y: float, heading: int) -> int:
        return self.cell_of(x, y) * NUM_HEADINGS + heading

    def _free_graph(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = np.arange(self.num_cells * NUM_HEADINGS)
        cell, heading = states // NUM_HEADINGS, states % NUM_HEADINGS
        yaw = heading * HEADING_RADIANS
        next_state = np.repeat(states[:, None], self.num_actions, axis=1)
        entered = np.full((len(states), self.num_actions), -1, dtype=np.int64)
        for action, sign in ((MOVE_FORWARD, 1.0), (MOVE_BACKWARD, -1.0)):
            x = self.centres[cell, 0] + sign * MOVE_DISTANCE * np.cos(yaw)
            y = self.centres[cell, 1] + sign * MOVE_DISTANCE * np.sin(yaw)
            col, row = np.floor(x / GRID).astype(np.int64), np.floor(y / GRID).astype(np.int64)
            inside = (col >= 0) & (col < self.columns) & (row >= 0) & (row < self.rows)
            target = row * self.columns + col
            entered[:, action] = np.where(inside, target, -1)
            next_state[:, action] = np.where(inside, target * NUM_HEADINGS + heading, states)
        for action, step in HEADING_STEP.items():
            next_state[:, action] = cell * NUM_HEADINGS + (heading + step) % NUM_HEADINGS
        return cell, next_state, entered


def footprint_distance(x: np.ndarray, y: np.ndarray, footprint) -> np.ndarray:
    """Distance on the floor from points (x, y) to an axis-aligned footprint (0 inside it)."""
    x0, y0, x1, y1 = footprint
    dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
    return np.hypot(dx, dy)
