"""Stepping CON streams: the one loop every command runs, and the task record it emits.

``run_streams`` steps one env, or a vector env's streams in lockstep, until a stream ends (or for a
given number of steps), and returns one ``TaskRecord`` per task of each stream. What differs between
its users is passed in: the evaluator gives an ``act`` that shows the agent public info only and
guards each call (time limit, action check), the dataset writer an ``act`` that also asks the label
policy and stores the observation, and an ``on_step`` hook that stores what the step did; the memory
analysis reads the agent's memory in its ``act``. Results files hold the records as ``to_dict()``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers.vector import DictInfoToList

from con_bench.errors import InvalidInput


@dataclass(frozen=True)
class TaskRecord:
    env_seed: int  # the stream's scene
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


TASK_FIELDS = tuple(field.name for field in fields(TaskRecord))


class TaskRecorder:
    """Follows one stream's (observation, info) pairs and emits a record whenever a task ends."""

    def __init__(self, env_seed: int, observation: dict, info: dict):
        self.env_seed = int(env_seed)
        self.records: list[TaskRecord] = []
        self._start(observation, info)

    def _start(self, observation: dict, info: dict) -> None:
        self._task = {
            "env_seed": self.env_seed,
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

    def finish(self, info: dict) -> None:
        """End the stream here, before the env ended it: the open task, if it took a step, is cut off."""
        steps = int(info["stream_step"]) - self._task["start_step"]
        if steps > 0:
            self.records.append(TaskRecord(**self._task, steps=steps, success=False, timeout=False, cut_off=True))


def plain_infos(infos: list[dict]) -> list[dict]:
    """Per-env infos (Gymnasium's ``DictInfoToList``) with numpy scalars as Python ones, as the single
    env returns them: agents and task records get the same values either way."""
    return [{k: v.item() if isinstance(v, np.generic) else v for k, v in info.items()} for info in infos]


def _one_stream(observations: dict, i: int) -> dict:
    return {key: value[i] for key, value in observations.items()}


# act(step, observations, infos) -> action(s); on_step(step, actions, observations, infos), with
# the observations and infos the step returned.
# For one env: an observation dict, an info dict, one action. For a vector env: the batched
# observation dict, a list of one info dict per stream, an array of actions.
Act = Callable[[int, dict, Any], Any]
OnStep = Callable[[int, Any, dict, Any], None]


def run_streams(
    env: gym.Env | gym.vector.VectorEnv,
    seeds: Sequence[int],
    act: Act,
    steps: int | None = None,
    on_step: OnStep | None = None,
) -> list[list[TaskRecord]]:
    """Reset ``env`` with ``seeds`` (one seed for a single env, one per stream for a vector env) and
    step it with ``act`` until a stream truncates or ``steps`` steps are done; the task records of
    each stream, an unfinished last task marked ``cut_off``. With ``steps=None`` the env must end its
    streams itself (a finite ``max_steps``). Vector streams run in lockstep and stop together at the
    first stream's end (an evaluation protocol gives them all the same length)."""
    seeds = [int(s) for s in seeds]
    vector = isinstance(env, gym.vector.VectorEnv)
    if not vector and len(seeds) != 1:
        raise InvalidInput(f"a single env runs one stream; got {len(seeds)} seeds")
    if vector:
        env = DictInfoToList(env)
        observations, infos = env.reset(seed=seeds)
        infos = plain_infos(infos)
        recorders = [TaskRecorder(s, _one_stream(observations, i), infos[i]) for i, s in enumerate(seeds)]
    else:
        observations, infos = env.reset(seed=seeds[0])
        recorders = [TaskRecorder(seeds[0], observations, infos)]
    step, over = 0, False
    while not over and (steps is None or step < steps):
        actions = act(step, observations, infos)
        observations, _, terminated, truncated, infos = env.step(actions)
        step += 1
        if vector:
            over = bool(terminated.any() or truncated.any())
            infos = plain_infos(infos)
            ended = over or step == steps  # the last step asked for ends the records like a truncation
            for i, recorder in enumerate(recorders):
                recorder.update(_one_stream(observations, i), infos[i], ended)
        else:
            over = bool(terminated or truncated)
            recorders[0].update(observations, infos, over or step == steps)
        if on_step is not None:
            on_step(step - 1, actions, observations, infos)
    return [recorder.records for recorder in recorders]


def run_stream(env: gym.Env, agent, seed: int, on_step: Callable[[], None] | None = None) -> list[TaskRecord]:
    """One stream of ``agent`` (``reset()`` / ``act(observation, info)``) on ``env`` from ``seed``,
    to the end of the env's ``max_steps``: the records of its tasks.

    A helper for experts and tests, not the evaluator: it calls ``reset()`` with no seed (the agent
    keeps the seeding it was built with, as the experts' seeded draws need) and passes the env's info
    unfiltered, with no guard. For an evaluation's records (derived seed, public info, guards) use
    ``con_bench.evaluate_agent``."""
    agent.reset()
    hook = None if on_step is None else (lambda *_: on_step())
    return run_streams(env, [seed], lambda step, observation, info: agent.act(observation, info), on_step=hook)[0]
