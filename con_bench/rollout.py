"""Turn CON streams into task records: one record per goal the agent was given."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import gymnasium as gym


@dataclass(frozen=True)
class TaskRecord:
    task_index: int
    goal: int
    goal_text: str
    start_step: int  # stream step at which the task's goal was revealed
    steps: int  # actions taken on the task, i.e. its path length in actions (the cap for a timeout)
    success: bool
    timeout: bool
    shortest_path_length: int  # optimal actions from the task's start pose
    cut_off: bool = False  # the stream ended before the task did

    def to_dict(self) -> dict:
        return asdict(self)


class TaskRecorder:
    """Follows one stream's (observation, info) pairs and emits a record whenever a task ends."""

    def __init__(self, observation: dict, info: dict):
        self.records: list[TaskRecord] = []
        self._start(observation, info)

    def _start(self, observation: dict, info: dict) -> None:
        self._task = {
            "task_index": int(info["task_index"]),
            "goal": int(observation["goal"]),
            "goal_text": str(info["goal_text"]),
            "start_step": int(info["stream_step"]),
            "shortest_path_length": int(info["shortest_path_length"]),
        }

    def update(self, observation: dict, info: dict, stream_over: bool) -> None:
        ended = bool(info["task_success"] or info["task_timeout"])
        if ended or stream_over:
            self.records.append(
                TaskRecord(
                    **self._task,
                    steps=int(info["stream_step"]) - self._task["start_step"],
                    success=bool(info["task_success"]),
                    timeout=bool(info["task_timeout"]),
                    cut_off=not ended,
                )
            )
            self._start(observation, info)


def run_stream(env: gym.Env, agent, seed: int, on_step: Callable[[], None] | None = None) -> list[TaskRecord]:
    """Reset ``env`` with ``seed``, step ``agent`` (``reset()`` / ``act(observation, info)``) until
    the stream ends, and return one record per task; an unfinished last task is marked ``cut_off``.
    ``env`` must have a finite ``max_steps``."""
    observation, info = env.reset(seed=seed)
    agent.reset()
    recorder = TaskRecorder(observation, info)
    while True:
        observation, _, terminated, truncated, info = env.step(agent.act(observation, info))
        recorder.update(observation, info, terminated or truncated)
        if on_step is not None:
            on_step()
        if terminated or truncated:
            return recorder.records
