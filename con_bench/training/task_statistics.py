"""Statistics per task, reported the way Gymnasium's ``RecordEpisodeStatistics`` reports episodes.

A CON stream is one long episode of many tasks (it truncates at ``max_steps``, 5000 by default, and
never terminates), so episode statistics arrive once a stream: with 8 envs, the first after 40,000
steps. The unit a CON researcher counts is the task, and these report every one as it ends:

- ``RecordTaskStatistics`` (one env) and ``RecordTaskStatisticsVector`` (a vector env): on the step
  that ends a task (its goal reached, or its step cap), ``info["task"]`` holds ``l`` (the task's steps),
  ``t`` (its wall seconds), ``success``, ``index`` (the task's index in its stream) and ``spl``; a vector
  env's are arrays, with the mask ``info["_task"]``, as the vector ``RecordEpisodeStatistics`` does.
  The last ``buffer_length`` tasks are kept in ``length_queue``, ``success_queue`` and ``time_queue``.
  A task cut off by the end of its stream is not reported: the scorer excludes it too.
- ``TaskStatisticsCallback`` (``con_bench.training.vec_env``) logs task success rate and steps to
  stable-baselines3's logger, through the same ``TaskTracker``.
"""

from __future__ import annotations

import time
from collections import deque

import gymnasium as gym
import numpy as np

from con_bench.errors import InvalidInput
from con_bench.evaluation.scoring import task_spl


class TaskTracker:
    """Per stream, the task under way: its index, shortest path, steps and start time.

    The info of the step that ends a task already describes the next one (``task_step`` 0, the next
    ``task_index``), so what the ended task took is known only from what is tracked here."""

    def __init__(self, num_streams: int):
        self.steps = np.zeros(num_streams, dtype=np.int64)
        self.index = np.zeros(num_streams, dtype=np.int64)
        self.shortest = np.full(num_streams, -1, dtype=np.int64)  # -1: not seen (SB3 hides reset infos)
        self.started = np.full(num_streams, time.perf_counter())

    def begin(self, i: int, info: dict | None = None) -> None:
        """Stream ``i``'s task starts now, as ``info`` describes it (None: the first task of a stream
        whose reset info is not shown, index 0, shortest path unknown)."""
        self.steps[i] = 0
        self.index[i] = 0 if info is None else int(info["task_index"])
        self.shortest[i] = -1 if info is None else int(info["shortest_path_length"])
        self.started[i] = time.perf_counter()

    def step(self, i: int, info: dict) -> dict | None:
        """Count a step of stream ``i`` with the info it returned; the task it ended, if it ended one."""
        self.steps[i] += 1
        if not (info["task_success"] or info["task_timeout"]):
            return None
        success, steps, shortest = bool(info["task_success"]), int(self.steps[i]), int(self.shortest[i])
        task = {
            "l": steps,
            "t": round(time.perf_counter() - float(self.started[i]), 6),
            "success": success,
            "index": int(self.index[i]),
            "spl": task_spl(success, shortest, steps) if shortest >= 0 else float("nan"),
        }
        self.begin(i, info)
        return task


class _Queues:
    def _make_queues(self, buffer_length: int) -> None:
        self.length_queue: deque[int] = deque(maxlen=buffer_length)
        self.success_queue: deque[bool] = deque(maxlen=buffer_length)
        self.time_queue: deque[float] = deque(maxlen=buffer_length)

    def _queue(self, task: dict) -> None:
        self.length_queue.append(task["l"])
        self.success_queue.append(task["success"])
        self.time_queue.append(task["t"])


class RecordTaskStatistics(gym.Wrapper, _Queues):
    """Adds ``info["task"]`` on every step that ends a task of a con-bench env (see the module's text)."""

    def __init__(self, env: gym.Env, buffer_length: int = 100):
        gym.Wrapper.__init__(self, env)
        self._make_queues(buffer_length)
        self._tracker = TaskTracker(1)

    def reset(self, *, seed=None, options=None):
        observation, info = self.env.reset(seed=seed, options=options)
        self._tracker.begin(0, info)
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        task = self._tracker.step(0, info)
        if task is not None:
            info = {**info, "task": task}
            self._queue(task)
        return observation, reward, terminated, truncated, info


TASK_KEYS = ("task_index", "task_success", "task_timeout", "shortest_path_length")


class RecordTaskStatisticsVector(gym.vector.VectorWrapper, _Queues):
    """Adds ``infos["task"]`` (arrays) and ``infos["_task"]`` (the streams whose task ended) to a
    con-bench vector env with next-step autoreset (Gymnasium's sync and async vector envs and the
    native ConMaze one): the step after a stream ends returns its new stream's first observation."""

    def __init__(self, env: gym.vector.VectorEnv, buffer_length: int = 100):
        gym.vector.VectorWrapper.__init__(self, env)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        if mode != gym.vector.AutoresetMode.NEXT_STEP:
            raise InvalidInput(f"RecordTaskStatisticsVector needs next-step autoreset, not {mode}")
        self._make_queues(buffer_length)
        self._tracker = TaskTracker(self.num_envs)
        self._restarting = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        observations, infos = self.env.reset(seed=seed, options=options)
        for i in range(self.num_envs):
            self._tracker.begin(i, _stream_info(infos, i))
        self._restarting[:] = False
        return observations, infos

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        n = self.num_envs
        ended = np.zeros(n, dtype=bool)
        columns = {
            "l": np.zeros(n, dtype=np.int64),
            "t": np.zeros(n),
            "success": np.zeros(n, dtype=bool),
            "index": np.zeros(n, dtype=np.int64),
            "spl": np.zeros(n),
        }
        for i in range(self.num_envs):
            info = _stream_info(infos, i)
            if self._restarting[i]:  # this step reset the stream: its first task starts here
                self._tracker.begin(i, info)
                continue
            task = self._tracker.step(i, info)
            if task is not None:
                ended[i] = True
                for key, value in task.items():
                    columns[key][i] = value
                self._queue(task)
        self._restarting = np.logical_or(terminations, truncations)
        if ended.any():
            infos = {**infos, "task": columns, "_task": ended}
        return observations, rewards, terminations, truncations, infos


def _stream_info(infos: dict, i: int) -> dict:
    return {key: infos[key][i] for key in TASK_KEYS}


__all__ = ["RecordTaskStatistics", "RecordTaskStatisticsVector", "TaskTracker"]
