"""stable-baselines3 over con-bench: an SB3 ``VecEnv`` on the env's native batched form.

SB3 steps its own ``VecEnv``. ``DummyVecEnv`` over ``gym.make`` steps one ConMaze at a time and
throws away the batched numpy core; ``make_vec_env("ConMaze-v0", n_envs)`` here steps all streams in
one call and follows SB3's conventions exactly: dict observations as arrays, ``dones`` =
terminated or truncated, a stream that ends is reset in the same step, with its last observation in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``. The CON stream never
terminates: truncation at ``max_steps`` is the only episode end. With the same seeds it gives the
same observations, rewards and dones as ``DummyVecEnv`` (a test checks it). Envs without a native
batched form (ConRoom-v0) get SB3's ``DummyVecEnv``. Either way ``make_vec_env`` wraps it in SB3's
``VecMonitor``, as SB3's own ``make_vec_env`` adds a ``Monitor``, so episode statistics reach
``ep_info_buffer``; ``TaskStatisticsCallback`` logs the statistics of tasks, which end far more often.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers.vector import DictInfoToList
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor

import con_bench  # noqa: F401  (registers the envs)
from con_bench.errors import InvalidInput
from con_bench.streams.runner import plain_infos
from con_bench.training.task_statistics import TaskTracker


class NativeVecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a con-bench vector env (``gym.make_vec(..., "vector_entry_point")``)."""

    def __init__(self, env_id: str, n_envs: int, scene_seeds: Iterator[int] | None = None, **env_kwargs):
        """``scene_seeds``: where every new stream's scene comes from (training on the ``train`` split);
        without it, the first reset takes SB3's seeds and later scenes come from each stream's generator."""
        self.scene_seeds = scene_seeds
        native = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
        self.envs = DictInfoToList(native)
        self.native = native.unwrapped
        if not callable(getattr(self.native, "reset_streams", None)):
            raise InvalidInput(f"{env_id}'s vector env cannot reset a stream in the step that ends it")
        super().__init__(n_envs, self.envs.single_observation_space, self.envs.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> dict[str, np.ndarray]:
        if self.scene_seeds is not None:
            seeds = [next(self.scene_seeds) for _ in range(self.num_envs)]
        else:
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        observations, infos = self.envs.reset(seed=seeds)
        self.reset_infos = plain_infos(infos)
        self._reset_seeds()
        self._reset_options()
        return _copy(observations)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)

    def step_wait(self):
        observations, rewards, terminated, truncated, infos = self.envs.step(self._actions)
        dones = terminated | truncated
        stream_infos = plain_infos(infos)
        observations = _copy(observations)
        ended = np.flatnonzero(dones)
        if len(ended):
            for i in ended:
                stream_infos[i]["terminal_observation"] = {k: v[i].copy() for k, v in observations.items()}
                stream_infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            seeds = None if self.scene_seeds is None else [next(self.scene_seeds) for _ in ended]
            fresh, _ = self.native.reset_streams(ended, seeds)
            for key, value in fresh.items():
                observations[key][ended] = value[ended]
        return observations, rewards.astype(np.float32), dones, stream_infos

    def close(self) -> None:
        self.envs.close()

    # The rest of VecEnv's interface: attributes and methods of the underlying env.
    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.native, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.native, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        method = getattr(self.native, method_name)
        return [method(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return list(self.native.core.images(np.arange(self.num_envs)))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def _copy(observations: dict) -> dict[str, np.ndarray]:
    return {key: np.array(value) for key, value in observations.items()}


def make_vec_env(
    env_id: str, n_envs: int = 4, seed: int | None = None, scene_seeds: Iterator[int] | None = None, **env_kwargs
) -> VecEnv:
    """An SB3 VecEnv of ``n_envs`` streams of ``env_id`` in a ``VecMonitor``: the native batched one
    where the env has it, else ``DummyVecEnv``; ``seed`` seeds stream i with ``seed + i`` at the first
    reset; ``scene_seeds`` (native only) gives every new stream its scene."""
    if n_envs < 1:
        raise InvalidInput(f"n_envs must be >= 1, got {n_envs}")
    if gym.spec(env_id).vector_entry_point is not None:
        vec: VecEnv = NativeVecEnv(env_id, n_envs, scene_seeds, **env_kwargs)
    else:
        vec = DummyVecEnv([lambda: gym.make(env_id, **env_kwargs) for _ in range(n_envs)])
    if seed is not None:
        vec.seed(seed)
    return VecMonitor(vec)


class TaskStatisticsCallback(BaseCallback):
    """Logs, at the end of every rollout, the tasks that ended in it to SB3's logger: ``tasks/finished``,
    ``tasks/success_rate`` and ``tasks/mean_steps`` (shown beside ``rollout/ep_rew_mean``; in
    TensorBoard with ``tensorboard_log``). A task cut off by the end of its stream is not counted; the
    first task of each env after a resumed run counts from the resume."""

    def _on_training_start(self) -> None:
        self.tracker = TaskTracker(self.model.n_envs)
        self.rollout_tasks: list[dict] = []

    def _on_step(self) -> bool:
        for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
            task = self.tracker.step(i, info)
            if task is not None:
                self.rollout_tasks.append(task)
            if done:  # SB3 resets a stream in the step that ends it, and shows no reset info
                self.tracker.begin(i)
        return True

    def _on_rollout_end(self) -> None:
        tasks = self.rollout_tasks
        self.logger.record("tasks/finished", len(tasks))
        if tasks:
            self.logger.record("tasks/success_rate", float(np.mean([t["success"] for t in tasks])))
            self.logger.record("tasks/mean_steps", float(np.mean([t["l"] for t in tasks])))
        self.rollout_tasks = []
