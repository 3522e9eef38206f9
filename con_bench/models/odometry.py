"""Dead reckoning on ConMaze's grid: where the agent is, relative to where its memory began.

ConMaze moves in whole cells and quarter turns, and a maze's view is a pure function of the pose, so
an agent can track its own pose from what it already has: its actions, and whether a forward move
changed the view (a move into a wall leaves the frame as it was). The pose is the cell offset and
heading since the stream's first step, in the frame the agent faced then, so nothing privileged is
read: ``Odometer`` is what an agent computes while acting, and the trainer runs the same class over
a recorded trajectory (``poses_along``), so training sees exactly the inputs acting will.

Why a model would want it: to reach a goal seen a few steps ago, a memory that holds only what was
seen must also integrate every move since, through its recurrent state; with the pose as an input,
it can store where a landmark was and compare that with where it is now.
"""

from __future__ import annotations

import numpy as np

# The maze's own rules: its action ids and heading order (heading h + 1 is a right turn from h).
# Anything else an agent sends (stop, "no previous action") leaves the pose as it was.
from con_bench.envs.maze.core import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from con_bench.envs.maze.layout import GRID_SIZE, HEADING_DELTAS, NUM_HEADINGS

# The grid keeps every offset within +-(GRID_SIZE - 1) cells; further ones (never met) clamp to the edge.
MAX_OFFSET = GRID_SIZE - 1
OFFSET_IDS = 2 * MAX_OFFSET + 1


class Odometer:
    """The dead-reckoned pose of B streams. ``step`` takes the action each stream took last (the one
    that led into ``frames``) and the frames now in view, and returns the pose ids (B, 3) int64:
    row offset + MAX_OFFSET, column offset + MAX_OFFSET, heading, the ids a model embeds."""

    def __init__(self, batch: int):
        self.offset = np.zeros((batch, 2), dtype=np.int64)
        self.heading = np.zeros(batch, dtype=np.int64)
        self.fresh = np.ones(batch, dtype=bool)  # no frame yet since the stream began or was forgotten
        self.last_frames: np.ndarray | None = None

    def step(self, previous_actions: np.ndarray, frames: np.ndarray) -> np.ndarray:
        previous_actions = np.asarray(previous_actions).reshape(-1)
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4 or len(frames) != len(self.heading):
            raise ValueError(
                f"odometry needs the frames as rendered, uint8 (B, H, W, 3) for {len(self.heading)} streams; "
                f"got {frames.dtype} {frames.shape}"
            )
        if self.last_frames is not None:
            changed = (frames != self.last_frames).reshape(len(frames), -1).any(axis=1)
            moved = (previous_actions == MOVE_FORWARD) & changed & ~self.fresh
            self.offset[moved] += HEADING_DELTAS[self.heading[moved]]
            turn = (previous_actions == TURN_RIGHT).astype(np.int64) - (previous_actions == TURN_LEFT)
            self.heading = (self.heading + np.where(self.fresh, 0, turn)) % NUM_HEADINGS
        self.last_frames = frames.copy()
        self.fresh[:] = False
        return self.pose_ids()

    def pose_ids(self) -> np.ndarray:
        offsets = np.clip(self.offset, -MAX_OFFSET, MAX_OFFSET) + MAX_OFFSET
        return np.concatenate([offsets, self.heading[:, None]], axis=1)

    def forget(self, rows: np.ndarray) -> None:
        """Streams where ``rows`` (B,) is True start again from the origin, as a fresh stream does."""
        rows = np.asarray(rows, dtype=bool)
        self.offset[rows] = 0
        self.heading[rows] = 0
        self.fresh |= rows


def poses_along(previous_actions: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(T, 3) int64: the pose ids an ``Odometer`` gives at each step of one recorded trajectory, whose
    ``previous_actions[t]`` led into ``frames[t]`` (t = 0: none)."""
    odometer = Odometer(1)
    poses = np.empty((len(frames), 3), dtype=np.int64)
    for t in range(len(frames)):
        action = previous_actions[t] if t else -1
        poses[t] = odometer.step(np.array([action]), frames[t : t + 1])[0]
    return poses
