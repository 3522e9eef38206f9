"""The Continual Object Navigation task stream, shared by every con-bench env.

A stream lives in one persistent scene and issues object goals one after another. This module owns
the protocol rules and the step accounting, for B streams at once (the single envs use B = 1):

- a task ends on success or after ``task_max_steps`` steps (timeout); the next goal is then drawn
  uniformly from the scene's objects, never the goal just ended and never one already satisfied at
  the agent's current pose; goals may repeat later;
- the stream truncates after ``max_steps`` steps (``None``: never) and never terminates.

Envs decide what counts as reaching a goal; the stream only counts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from con_bench.errors import InvalidInput

# The info keys every env returns on every reset and step (docs/envs.md); agents see only these.
PUBLIC_INFO_KEYS = (
    "goal_text",
    "task_index",
    "task_step",
    "task_success",
    "task_timeout",
    "shortest_path_length",
    "stream_step",
)


def public_info(info: dict, privileged: bool) -> dict:
    """What an agent is shown of one stream's info: the public keys (and the ground truth if privileged)."""
    out = {key: info[key] for key in PUBLIC_INFO_KEYS}
    if privileged:
        out["privileged"] = info["privileged"]
    return out


@dataclass(frozen=True)
class StreamStep:
    """What one step did to each stream, (B,) arrays."""

    task_success: np.ndarray  # the task ended this step by reaching its goal
    task_timeout: np.ndarray  # the task ended this step at its step cap
    truncated: np.ndarray  # the stream reached max_steps

    @property
    def task_ended(self) -> np.ndarray:
        return self.task_success | self.task_timeout


class TaskStreams:
    def __init__(self, num_streams: int, task_max_steps: int, max_steps: int | None):
        if task_max_steps < 1:
            raise InvalidInput(f"task_max_steps must be >= 1, got {task_max_steps}")
        if max_steps is not None and max_steps < 1:
            raise InvalidInput(f"max_steps must be >= 1 or None, got {max_steps}")
        self.task_max_steps = task_max_steps
        self.max_steps = max_steps
        self.goal = np.full(num_streams, -1, dtype=np.int64)
        self.task_index = np.zeros(num_streams, dtype=np.int64)
        self.task_step = np.zeros(num_streams, dtype=np.int64)
        self.step_count = np.zeros(num_streams, dtype=np.int64)
        self.shortest_path_length = np.zeros(num_streams, dtype=np.int64)

    def restart(self, b: int) -> None:
        """Start stream b afresh (a new scene); the caller then draws its first goal."""
        self.goal[b] = -1
        self.task_index[b] = -1  # begin_task makes the first task index 0
        self.step_count[b] = 0

    def begin_task(
        self, b: int, rng: np.random.Generator, scene_goals: np.ndarray, satisfied: np.ndarray | None = None
    ) -> int:
        """Draw stream b's next goal from ``scene_goals``, skipping the current goal and any goal for
        which ``satisfied`` (a bool mask over ``scene_goals``) is already true at the agent's pose."""
        allowed = scene_goals != self.goal[b]
        if satisfied is not None:
            allowed &= ~satisfied
        choices = scene_goals[allowed]
        if len(choices) == 0:
            raise RuntimeError(f"no goal can follow goal {self.goal[b]} among scene goals {scene_goals.tolist()}")
        self.goal[b] = choices[rng.integers(len(choices))]
        self.task_index[b] += 1
        self.task_step[b] = 0
        return int(self.goal[b])

    def info(self, goal_text: Sequence[str], success: np.ndarray, timeout: np.ndarray, b: int | None = None) -> dict:
        """The public info dict (``PUBLIC_INFO_KEYS``): of stream ``b`` as Python scalars, or of all
        streams as (B,) arrays when ``b`` is None. ``goal_text`` is indexed by goal id."""
        if b is None:
            return {
                "goal_text": np.asarray(goal_text, dtype=object)[self.goal],
                "task_index": self.task_index.copy(),
                "task_step": self.task_step.copy(),
                "task_success": success,
                "task_timeout": timeout,
                "shortest_path_length": self.shortest_path_length.copy(),
                "stream_step": self.step_count.copy(),
            }
        return {
            "goal_text": goal_text[self.goal[b]],
            "task_index": int(self.task_index[b]),
            "task_step": int(self.task_step[b]),
            "task_success": bool(success[b]),
            "task_timeout": bool(timeout[b]),
            "shortest_path_length": int(self.shortest_path_length[b]),
            "stream_step": int(self.step_count[b]),
        }

    def step(self, reached: np.ndarray, stepped: np.ndarray | None = None) -> StreamStep:
        """Count one step of the streams selected by the bool mask ``stepped`` (all when None);
        ``reached`` (B,) says whose agents reached their goal. The caller must call begin_task for
        every stream whose task ended."""
        if stepped is None:
            stepped = np.ones(len(self.goal), dtype=bool)
        self.step_count += stepped
        self.task_step += stepped
        success = stepped & reached
        timeout = stepped & ~success & (self.task_step >= self.task_max_steps)
        if self.max_steps is None:
            truncated = np.zeros_like(success)
        else:
            truncated = stepped & (self.step_count >= self.max_steps)
        return StreamStep(task_success=success, task_timeout=timeout, truncated=truncated)
