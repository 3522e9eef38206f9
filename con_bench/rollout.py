"""Run an agent through one CON stream and record every task it was given."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import gymnasium as gym


@dataclass(frozen=True)
class TaskRecord:
    task_index: int
    goal: int
    goal_text: str
    start_step: int  # stream step at which the task's goal was revealed
    steps: int  # actions taken on this task (the cap for a timeout)
    success: bool
    timeout: bool
    shortest_path_length: int  # optimal actions from the task's start pose
    cut_off: bool = False  # the stream ended before the task did

    def to_dict(self) -> dict:
        return asdict(self)


def run_stream(
    env: gym.Env,
    agent,
    seed: int,
    on_step: Callable[[], None] | None = None,
) -> list[TaskRecord]:
    """Reset ``env`` with ``seed``, step ``agent`` until the stream truncates, and return one record
    per task, the unfinished last one marked ``cut_off``. ``env`` must have a finite ``max_steps``."""
    observation, info = env.reset(seed=seed)
    agent.reset()
    records: list[TaskRecord] = []
    task = _task_start(observation, info)
    while True:
        action = agent.act(observation, info)
        observation, _, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step()
        ended = info["task_success"] or info["task_timeout"]
        if ended or terminated or truncated:
            steps = info["stream_step"] - task["start_step"]
            records.append(
                TaskRecord(
                    **task,
                    steps=steps,
                    success=bool(info["task_success"]),
                    timeout=bool(info["task_timeout"]),
                    cut_off=not ended,
                )
            )
            task = _task_start(observation, info)
        if terminated or truncated:
            return records


def _task_start(observation: dict, info: dict) -> dict:
    return {
        "task_index": int(info["task_index"]),
        "goal": int(observation["goal"]),
        "goal_text": str(info["goal_text"]),
        "start_step": int(info["stream_step"]),
        "shortest_path_length": int(info["shortest_path_length"]),
    }
