"""Imitation datasets: cross-episode CON trajectories, as in the paper's data protocol.

One trajectory is one long CON stream on a ``train``-split scene, stepped by the behaviour policy
(the exploring expert with a per-trajectory memory keep ratio and decaying random-action noise) and
labelled at every step by a label policy looking at the same state:

- ``explorer``: the exploring expert with perfect recall of everything seen along this stream and no
  noise — the best a memory agent can learn from the same history;
- ``oracle``: the privileged full-map planner, as in the paper authors' maze data.

On disk (format version 1): ``manifest.json`` plus one shard per trajectory, ``traj_<index>.npz``
(numpy's zip of arrays, deflate-compressed: lossless, frames at the env's own resolution) with its
record ``traj_<index>.json``, holding

| array | shape, dtype | meaning |
|---|---|---|
| ``images`` | (T, H, W, 3) uint8 | observation at step t, before acting |
| ``goals`` | (T,) int16 | goal id at step t |
| ``behaviour_actions`` | (T,) int8 | action the env was stepped with at step t |
| ``label_actions`` | (T,) int8 | the label policy's action at step t (the training target) |
| ``task_index`` | (T,) int32 | index of the task in progress at step t (boundaries where it changes) |
| ``task_success`` | (T,) bool | the task succeeded on step t's action |
| ``task_timeout`` | (T,) bool | the task timed out on step t's action |

With ``--perception-labels`` (``GenerateSettings.perception_labels``) each shard also holds the dense
perception targets of ``con_bench.envs.perception`` at every step: ``goal_visible`` (T, G) bool,
``goal_steps`` (T, G) int16, ``goal_action`` (T, G) int8 and ``forward_blocked`` (T,) bool, for G
goal ids; the manifest's ``arrays`` lists them, and readers of the base arrays read either kind.
With ``--episodic-labels`` a shard also holds ``episodic_label_actions`` (T,) int8: the action of the
same explorer wiped at every task start, at the same states; where it differs from ``label_actions``
the label takes memory of earlier tasks.

The manifest records the env and its settings, the label policy, the shards' deflate level
(``compress_level``; absent: 6, numpy's ``savez_compressed``, as for every dataset made before the
field existed), whether all requested trajectories are there (``complete``), and per shard its
seed, length, the behaviour knobs drawn for it and its SHA-256; each shard's record is also written
beside it (``traj_<index>.json``) as soon as the shard is done. Generation is resumable (shards whose
record matches are kept) and parallel over trajectories; within a trajectory, frames are compressed
on a writer thread while the rest of it records. A batched DAgger behaviour agent drives a group of
trajectories at once (``behaviour_batch_size``, in the manifest), one act_batch call per step.

Readers check what they read: ``read_manifest`` the manifest's fields and that every shard is there
and ends as a zip file does (O(1) per shard: a copy cut short lacks its zip directory), and
``load_trajectory`` the shard's SHA-256 against the manifest's (a hash costs a few percent of the
decompression that follows). A damaged shard is an error naming it and the command that repairs it.
"""

from __future__ import annotations

import functools
import io
import json
import queue
import threading
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import con_bench  # noqa: F401  (registers the envs)
from con_bench.agent import load_agent
from con_bench.envs.experts import ExploringExpert, OracleExpert
from con_bench.envs.perception import PERCEPTION_TARGETS, PerceptionLabeller
from con_bench.envs.splits import Protocol, split_seeds
from con_bench.envs.task_stream import public_info
from con_bench.errors import InvalidInput
from con_bench.files import (
    FileFormatError,
    bytes_sha256,
    check_output_folder,
    claim_output_folder,
    file_sha256,
    holding_output_folder,
    read_json,
    write_bytes_atomic,
    write_json_atomic,
)
from con_bench.parallel.backends import make_backend
from con_bench.parallel.base import ParallelFields
from con_bench.streams.runner import run_streams

DATASET_FORMAT = "con-bench-dataset"
DATASET_FORMAT_VERSION = 1
LABEL_POLICIES = ("explorer", "oracle")
ARRAYS = ("images", "goals", "behaviour_actions", "label_actions", "task_index", "task_success", "task_timeout")
# Written after ARRAYS with GenerateSettings.perception_labels; the manifest's "arrays" lists what a dataset holds.
PERCEPTION_ARRAYS = PERCEPTION_TARGETS
EPISODIC_ARRAYS = ("episodic_label_actions",)  # written last, with GenerateSettings.episodic_labels
# numpy's savez_compressed level: every dataset made before compress_level existed, and ConMaze's default,
# so ConMaze shards (and the manifest hash the shipped checkpoints cite) stay byte for byte what they were.
LEGACY_COMPRESS_LEVEL = 6
# Elsewhere (ConRoom's 394x224 frames) level 6 took about as long as recording: level 1 compresses 3.5x
# faster for 1.3-1.6x the bytes (benchmarks/generate_speed.py). ConMaze's 64x64 frames cost little either way.
FAST_COMPRESS_LEVEL = 1
LEGACY_LEVEL_ENVS = ("ConMaze-v0",)
STREAM_CHUNK_BYTES = 4 << 20  # frames handed to the writer thread at a time (in a few reused buffers)


class DatasetError(FileFormatError):
    """A dataset folder, manifest or shard is missing, malformed or another run's; the message names it."""


@dataclass(frozen=True)
class GenerateSettings(ParallelFields):
    """One dataset; checked when made. ``workers``, ``backend`` and ``ray_address`` (keywords) say where
    trajectories are made (``ParallelFields``: one Ray task each; shards come back to this process, which
    writes them)."""

    env_id: str
    out_dir: Path
    n_envs: int
    traj_len: int = 2000
    label_policy: str = "explorer"
    seed_offset: int = 0
    image_size: int | tuple[int, int] | None = None  # the env's default when None
    task_max_steps: int | None = None  # the env's default when None
    # Deflate level of the shards, 0 (stored) to 9 (smallest); None: default_compress_level(env_id).
    compress_level: int | None = None
    # DAgger: an agent file (a trained model's agent.py) that drives the env instead of the exploring
    # expert, acting on the public observation and info as in evaluation; the label policy still
    # labels every state it visits. None: the expert behaviour policy of the paper's data protocol.
    behaviour_agent: Path | None = None
    # A batched behaviour agent (one with act_batch) drives this many trajectories at once, in lockstep,
    # as the evaluator batches streams: groups cut from the seed list in order, so a trajectory's group
    # never depends on --workers or on resuming (its batch can change the model's float rounding).
    behaviour_batch_size: int = 16
    # Also record the dense perception targets of every frame (con_bench.envs.perception), for
    # pretraining an image encoder on the simulator's own labels. Off by default, so a default dataset's
    # shards (and the manifest hash the shipped checkpoints cite) stay what they were.
    perception_labels: bool = False
    # Also record, at every step, the action of the exploring expert that forgets its map at every task
    # start (``episodic_label_actions``): where it differs from the label, the label needs memory of
    # earlier tasks (train --memory-label-weight weighs those steps). Needs the explorer label policy.
    episodic_labels: bool = False
    # DAgger's expert mixing (Ross et al.'s beta): at each step of a behaviour agent's rollout the env is
    # stepped with the label policy's action instead of the agent's with this probability (drawn per
    # trajectory from its scene seed), and the agent is told the action executed (its ``executed``
    # method), so its own trajectories stay close to states the labels lead through. 0: the agent's own.
    expert_mix: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.label_policy not in LABEL_POLICIES:
            raise InvalidInput(f"label policy must be one of {LABEL_POLICIES}, got {self.label_policy!r}")
        if self.episodic_labels and self.label_policy != "explorer":
            raise InvalidInput("episodic labels compare with the explorer's labels: use label policy 'explorer'")
        if self.traj_len < 1:
            raise InvalidInput(f"traj_len must be >= 1, got {self.traj_len}")
        size = self.behaviour_batch_size
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise InvalidInput(f"behaviour_batch_size must be an integer >= 1, got {size!r}")
        if self.compress_level is not None:
            check_compress_level(self.compress_level)
        check_expert_mix(self.expert_mix)
        if self.expert_mix and self.behaviour_agent is None:
            raise InvalidInput(
                "expert_mix mixes the label policy into a behaviour agent's rollouts: give a behaviour agent "
                "(without one the exploring expert drives every step)"
            )
        split_seeds("train", self.n_envs, self.seed_offset)  # too many for the split: named now


def check_expert_mix(value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise InvalidInput(f"expert_mix must be a probability from 0 to 1, got {value!r}")


class ExpertMix:
    """Which action a step of one trajectory executes: the label policy's with probability
    ``probability``, else the behaviour agent's. Its draws come from the trajectory's scene seed alone,
    so they do not depend on how trajectories are grouped, spread over workers or resumed."""

    def __init__(self, probability: float, seed: int):
        self.probability = float(probability)
        self.rng = np.random.default_rng([seed, 11])

    def __call__(self, agent_action: int, label_action: int) -> int:
        return int(label_action) if self.rng.random() < self.probability else int(agent_action)


def default_compress_level(env_id: str) -> int:
    return LEGACY_COMPRESS_LEVEL if env_id in LEGACY_LEVEL_ENVS else FAST_COMPRESS_LEVEL


def compress_level(settings: GenerateSettings) -> int:
    """The deflate level ``settings`` write shards at."""
    level = settings.compress_level
    return default_compress_level(settings.env_id) if level is None else level


def check_compress_level(level) -> None:
    if type(level) is not int or not 0 <= level <= 9:
        raise InvalidInput(f"compress level must be an integer from 0 (stored) to 9 (smallest), got {level!r}")


def _env_kwargs(settings: GenerateSettings) -> dict:
    kwargs = {"max_steps": None, "privileged": True}
    if settings.image_size is not None:
        kwargs["image_size"] = settings.image_size
    if settings.task_max_steps is not None:
        kwargs["task_max_steps"] = settings.task_max_steps
    return kwargs


def generate_trajectory(
    settings: GenerateSettings, index: int, seed: int, behaviour: AgentBehaviour | None = None
) -> tuple[bytes, dict]:
    """One trajectory as compressed .npz bytes, and its manifest record."""
    writer = ShardWriter(compress_level(settings))
    try:
        arrays, behaviour = record_trajectory(settings, seed, writer, behaviour)
        data = writer.finish(arrays)
    finally:
        writer.stop()
    return data, shard_record(index, seed, settings.traj_len, arrays, behaviour, data)


def generate_group(settings: GenerateSettings, group: list[tuple[int, int]]) -> list[tuple[bytes, dict]]:
    """The trajectories of ``group`` ((index, seed) pairs) driven by the behaviour agent: in lockstep
    through one act_batch call per step when it is batched, one after another when it is not."""
    behaviour = AgentBehaviour(settings.behaviour_agent, settings.env_id, settings.task_max_steps, settings.expert_mix)
    if not behaviour.batched or len(group) == 1:
        return [generate_trajectory(settings, index, seed, behaviour) for index, seed in group]
    writers = [ShardWriter(compress_level(settings)) for _ in group]
    try:
        every_arrays = record_group(settings, [seed for _, seed in group], writers, behaviour)
        shards = []
        for (index, seed), writer, arrays in zip(group, writers, every_arrays):
            data = writer.finish(arrays)
            shards.append((data, shard_record(index, seed, settings.traj_len, arrays, behaviour, data)))
        return shards
    finally:
        for writer in writers:
            writer.stop()


def shard_record(index: int, seed: int, length: int, arrays: dict, behaviour, data: bytes) -> dict:
    """The manifest record of trajectory ``index``: what it holds, how it was recorded, its hash.
    ``behaviour``: the exploring expert that drove it, or an ``AgentBehaviour``."""
    return {
        "index": index,
        "file": f"traj_{index:06d}.npz",
        "seed": seed,
        "length": length,
        "tasks": int(arrays["task_index"][-1]) + 1,
        "successes": int(arrays["task_success"].sum()),
        "behaviour": behaviour.describe()
        if isinstance(behaviour, AgentBehaviour)
        else {
            "keep_ratio": behaviour.keep_ratio,
            "noise_start": behaviour.noise_start,
            "noise_end": behaviour.noise_end,
            "noise_decay_steps": behaviour.noise_decay_steps,
        },
        "label_agreement": float((arrays["label_actions"] == arrays["behaviour_actions"]).mean()),
        "sha256": bytes_sha256(data),
    }


class _Recording:
    """One trajectory's arrays as its steps come: the frame, goal and task of each step, the label
    policy's action at the same state (the label sees the same history as the behaviour), and the
    episodic explorer's action and the perception targets when asked. With a ``writer`` the frames go
    to it as they come, and the arrays hold no ``images``."""

    def __init__(self, settings: GenerateSettings, seed: int, env: gym.Env, writer: ShardWriter | None):
        self.label = ExploringExpert(keep_ratio=1.0) if settings.label_policy == "explorer" else OracleExpert()
        self.label.reset(seed=seed)
        t_len = settings.traj_len
        h, w = env.observation_space["image"].shape[:2]
        arrays = {
            "goals": np.empty(t_len, dtype=np.int16),
            "behaviour_actions": np.empty(t_len, dtype=np.int8),
            "label_actions": np.empty(t_len, dtype=np.int8),
            "task_index": np.empty(t_len, dtype=np.int32),
            "task_success": np.empty(t_len, dtype=bool),
            "task_timeout": np.empty(t_len, dtype=bool),
        }
        self.episodic = None
        if settings.episodic_labels:
            self.episodic = ExploringExpert(keep_ratio=1.0)
            self.episodic.reset(seed=seed)
            arrays["episodic_label_actions"] = np.empty(t_len, dtype=np.int8)
        self.labeller = None
        if settings.perception_labels:
            num_goals = env.observation_space["goal"].n
            self.labeller = PerceptionLabeller(num_goals, env.unwrapped.action_names.index("move_forward"))
            arrays["goal_visible"] = np.empty((t_len, num_goals), dtype=bool)
            arrays["goal_steps"] = np.empty((t_len, num_goals), dtype=np.int16)
            arrays["goal_action"] = np.empty((t_len, num_goals), dtype=np.int8)
            arrays["forward_blocked"] = np.empty(t_len, dtype=bool)
        if writer is None:
            arrays = {"images": np.empty((t_len, h, w, 3), dtype=np.uint8), **arrays}
            self.put_image = arrays["images"].__setitem__
        else:
            self.put_image = writer.start((t_len, h, w, 3))
        self.arrays = arrays

    def observe(self, t: int, observation: dict, info: dict) -> None:
        """Step ``t``'s state, before the behaviour acts on it."""
        arrays = self.arrays
        self.put_image(t, observation["image"])
        arrays["goals"][t] = observation["goal"]
        arrays["task_index"][t] = info["task_index"]
        if self.labeller is not None:
            visible, steps, goal_action, blocked = self.labeller(info["privileged"])
            arrays["goal_visible"][t], arrays["goal_steps"][t], arrays["goal_action"][t] = visible, steps, goal_action
            arrays["forward_blocked"][t] = blocked
        arrays["label_actions"][t] = self.label.act(observation, info)
        if self.episodic is not None:
            if info["task_step"] == 0:
                self.episodic.forget()
            arrays["episodic_label_actions"][t] = self.episodic.act(observation, info)

    def acted(self, t: int, action: int) -> None:
        self.arrays["behaviour_actions"][t] = action

    def stepped(self, t: int, info: dict) -> None:
        """What step ``t``'s action did (the info the step returned)."""
        self.arrays["task_success"][t] = info["task_success"]
        self.arrays["task_timeout"][t] = info["task_timeout"]


def record_trajectory(
    settings: GenerateSettings, seed: int, writer: ShardWriter | None = None, behaviour: AgentBehaviour | None = None
) -> tuple[dict[str, np.ndarray], ExploringExpert | AgentBehaviour]:
    """Run the behaviour policy for ``settings.traj_len`` steps of the scene ``seed``, with the
    label policy's action at every step: the trajectory's arrays, and the behaviour policy. With a
    ``writer``, the frames go to it as they are recorded instead, and the arrays hold no ``images``.
    ``behaviour``: an agent already loaded for ``settings.behaviour_agent`` (loaded here when None)."""
    env = gym.make(settings.env_id, **_env_kwargs(settings))
    if settings.behaviour_agent is None:
        rng = np.random.default_rng([seed, 7])  # the behaviour knobs depend on the scene seed only
        behaviour = ExploringExpert.behaviour(rng)
        behaviour.reset(seed=seed)
    else:
        behaviour = behaviour or AgentBehaviour(
            settings.behaviour_agent, settings.env_id, settings.task_max_steps, settings.expert_mix
        )
        behaviour.reset([seed])
    recording = _Recording(settings, seed, env, writer)
    mix = ExpertMix(settings.expert_mix, seed) if settings.expert_mix else None

    def act(t: int, observation: dict, info: dict) -> int:
        recording.observe(t, observation, info)
        action = behaviour.act(observation, info)
        if mix is not None:
            action = mix(action, recording.arrays["label_actions"][t])
            behaviour.executed([action])
        recording.acted(t, action)
        return action

    run_streams(env, [seed], act, steps=settings.traj_len, on_step=lambda t, _, __, info: recording.stepped(t, info))
    env.close()
    return recording.arrays, behaviour


def record_group(
    settings: GenerateSettings, seeds: list[int], writers: list[ShardWriter | None], behaviour: AgentBehaviour
) -> list[dict[str, np.ndarray]]:
    """The trajectories of ``seeds``, driven together by one batched agent: one env per scene, stepped
    in lockstep, and one ``act_batch`` call per step for all of them (a model acting on a batch costs
    little more than on one stream). The arrays of each, as ``record_trajectory`` returns them."""
    envs = [functools.partial(gym.make, settings.env_id, **_env_kwargs(settings)) for _ in seeds]
    env = gym.vector.SyncVectorEnv(envs)
    behaviour.reset(seeds)
    recordings = [_Recording(settings, s, env.envs[i], w) for i, (s, w) in enumerate(zip(seeds, writers))]
    mixes = [ExpertMix(settings.expert_mix, s) for s in seeds] if settings.expert_mix else None

    def act(t: int, observations: dict, infos: list[dict]) -> np.ndarray:
        for i, recording in enumerate(recordings):
            recording.observe(t, {key: value[i] for key, value in observations.items()}, infos[i])
        actions = behaviour.act_batch(observations, infos)
        if mixes is not None:
            actions = np.array(
                [mix(a, r.arrays["label_actions"][t]) for mix, a, r in zip(mixes, actions, recordings)], dtype=np.int64
            )
            behaviour.executed(actions)
        for recording, action in zip(recordings, actions):
            recording.acted(t, int(action))
        return actions

    def after(t: int, _, __, infos: list[dict]) -> None:
        for recording, info in zip(recordings, infos):
            recording.stepped(t, info)

    run_streams(env, seeds, act, steps=settings.traj_len, on_step=after)
    env.close()
    return [recording.arrays for recording in recordings]


class AgentBehaviour:
    """A DAgger round's behaviour policy: the agent file's agent, loaded in this process, seeded per
    scene as the evaluator seeds it (``agent_seed``), shown the public observation and info only.
    A batched agent (``act_batch``) can drive several scenes at once (``record_group``)."""

    def __init__(self, agent_path: Path, env_id: str, task_max_steps: int | None, expert_mix: float = 0.0):
        from con_bench.evaluation.evaluator import agent_spec

        protocol = Protocol(env_id, "train", 1, None, task_max_steps, 0)  # None: the official task cap
        self.loaded = load_agent(agent_path, agent_spec(env_id, protocol))
        if self.loaded.privileged:
            raise InvalidInput(
                f"agent file {agent_path} reads privileged info: a DAgger round rolls out a learned agent"
            )
        if expert_mix and not callable(getattr(self.loaded.agent, "executed", None)):
            raise InvalidInput(
                f"agent file {agent_path}: its agent has no executed(actions) method, so with expert_mix it would "
                "not know which action was executed (docs/agents.md, the optional methods)"
            )

    @property
    def batched(self) -> bool:
        return self.loaded.batched

    def describe(self) -> dict:
        return {"agent": self.loaded.name, "agent_sha256": self.loaded.sha256}

    def reset(self, seeds: list[int]) -> None:
        self.loaded.reset(seeds)  # the evaluator's derived seeds (con_bench.agent.seeding.agent_seed)

    def act(self, observation: dict, info: dict) -> int:
        if self.loaded.batched:
            batched = {k: np.asarray(v)[None] for k, v in observation.items()}
            return int(self.act_batch(batched, [info])[0])
        return int(self.loaded.agent.act(observation, public_info(info, False)))

    def act_batch(self, observations: dict, infos: list[dict]) -> np.ndarray:
        public = [public_info(info, False) for info in infos]
        return np.asarray(self.loaded.agent.act_batch(observations, public))

    def executed(self, actions) -> None:
        """Tell the agent the actions its streams were stepped with (expert mixing overrode some)."""
        self.loaded.agent.executed(np.asarray(actions, dtype=np.int64))


class ShardWriter:
    """A trajectory's .npz as ``np.savez_compressed`` writes it (the same members in the same order:
    the same bytes at the same level, as deflate's output does not depend on how its input is cut),
    with the frames compressed on a thread while the trajectory records (zlib and crc32 release the
    GIL, so the two overlap where a second core is free).

    The frames pass through a few buffers of ``chunk_bytes``, reused, rather than one (T, H, W, 3)
    array: a fresh 530 MB array (2000 ConRoom frames) cost ~1 ms per frame in page faults as it was
    first written, about a sixth of the recording, and recording waits for a buffer when compression lags.

    ``start(shape)`` -> ``put(t, image)`` for t = 0, 1, ...; ``finish(arrays)``: the shard's bytes with
    the other arrays; ``stop()``: end the thread (idempotent; after an error too)."""

    BUFFERS = 3  # one filling, one compressing, one spare

    def __init__(self, level: int, chunk_bytes: int = STREAM_CHUNK_BYTES):
        check_compress_level(level)
        self.level, self.chunk_bytes, self.error = level, chunk_bytes, None
        self.thread: threading.Thread | None = None

    def start(self, shape: tuple[int, ...]) -> Callable[[int, np.ndarray], None]:
        """Begin the images member for frames of ``shape`` (T, H, W, 3): the function to put them with."""
        self.shape, self.count = tuple(int(n) for n in shape), 0  # Python ints: the header holds their repr
        self.buffer = io.BytesIO()
        self.zip = zipfile.ZipFile(
            self.buffer, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=self.level, allowZip64=True
        )
        self.member = self.zip.open("images.npy", "w", force_zip64=True)  # numpy forces zip64 too (gh-10776)
        header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint8)), "fortran_order": False}
        np.lib.format.write_array_header_1_0(self.member, {**header, "shape": self.shape})
        frame = self.shape[1:]
        rows = max(1, self.chunk_bytes // int(np.prod(frame)))
        self.free: queue.SimpleQueue = queue.SimpleQueue()
        for _ in range(self.BUFFERS):
            self.free.put(np.empty((rows, *frame), dtype=np.uint8))
        self.todo: queue.SimpleQueue = queue.SimpleQueue()
        self.current, self.filled = None, 0
        self.thread = threading.Thread(target=self._compress, name="shard-writer", daemon=True)
        self.thread.start()
        return self.put

    def put(self, t: int, image: np.ndarray) -> None:
        if t != self.count:
            raise InvalidInput(f"ShardWriter.put: frame {t} out of order (expected frame {self.count})")
        if self.current is None:
            self.current = self.free.get()  # waits while all buffers are being compressed
        self.current[self.filled] = image
        self.filled += 1
        self.count += 1
        if self.filled == len(self.current):
            self._hand_over()

    def _hand_over(self) -> None:
        if self.filled:
            self.todo.put((self.current, self.filled))
        self.current, self.filled = None, 0

    def _compress(self) -> None:
        while (item := self.todo.get()) is not None:
            frames, n = item
            if self.error is None:
                try:
                    self.member.write(frames[:n].data)
                except BaseException as error:  # re-raised by finish, in the recording thread
                    self.error = error
            self.free.put(frames)  # even after an error: the recording thread never waits forever

    def stop(self) -> None:
        if self.thread is not None and self.thread.is_alive():
            self.todo.put(None)
            self.thread.join()

    def finish(self, arrays: dict[str, np.ndarray]) -> bytes:
        self._hand_over()
        self.stop()
        if self.error is not None:
            raise self.error
        if self.count != self.shape[0]:
            raise InvalidInput(f"ShardWriter.finish: {self.count} frames put, the header says {self.shape[0]}")
        self.member.close()
        for name in [*ARRAYS[1:], *(a for a in (*PERCEPTION_ARRAYS, *EPISODIC_ARRAYS) if a in arrays)]:
            with self.zip.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(arrays[name]))
        self.zip.close()
        return self.buffer.getvalue()


def _worker(args: tuple[GenerateSettings, list[tuple[int, int]]]) -> list[tuple[bytes, dict]]:
    settings, group = args
    if settings.behaviour_agent is None:
        return [generate_trajectory(settings, index, seed) for index, seed in group]
    return generate_group(settings, group)


def _groups(settings: GenerateSettings, seeds: list[int]) -> list[list[tuple[int, int]]]:
    """Units of work, as (index, seed) pairs: one trajectory each, or a behaviour agent's lockstep
    groups of ``behaviour_batch_size``, cut from the full seed list in order."""
    pairs = [(i + settings.seed_offset, s) for i, s in enumerate(seeds)]
    size = 1 if settings.behaviour_agent is None else settings.behaviour_batch_size
    return [pairs[i : i + size] for i in range(0, len(pairs), size)]


def _header(settings: GenerateSettings) -> dict:
    level, agent = compress_level(settings), settings.behaviour_agent
    return {
        "format": DATASET_FORMAT,
        "format_version": DATASET_FORMAT_VERSION,
        "con_bench_version": con_bench.__version__,
        "env_id": settings.env_id,
        "env_kwargs": {k: v for k, v in _env_kwargs(settings).items() if k != "privileged"},
        "split": "train",
        "label_policy": settings.label_policy,
        "traj_len": settings.traj_len,
        "arrays": list(dataset_arrays(settings.perception_labels, settings.episodic_labels)),
        # Recorded only when not the legacy level, so a default ConMaze manifest is what it always was.
        **({} if level == LEGACY_COMPRESS_LEVEL else {"compress_level": level}),
        # Recorded only for a DAgger round's data: the agent whose visits it labels, and how many
        # trajectories it drove at once (absent: one at a time, as before the batch existed).
        **({} if agent is None else {"behaviour_agent_sha256": file_sha256(agent)}),
        **(
            {}
            if agent is None or settings.behaviour_batch_size == 1
            else {"behaviour_batch_size": settings.behaviour_batch_size}
        ),
        # Recorded only when the label policy's actions were mixed into the agent's rollouts.
        **({"expert_mix": float(settings.expert_mix)} if settings.expert_mix else {}),
    }


def dataset_arrays(perception_labels: bool, episodic_labels: bool = False) -> tuple[str, ...]:
    """The arrays of each shard, in the order they are written."""
    return ARRAYS + (PERCEPTION_ARRAYS if perception_labels else ()) + (EPISODIC_ARRAYS if episodic_labels else ())


def has_perception_labels(manifest: dict) -> bool:
    """Whether a dataset's shards hold the perception targets (datasets made before them do not)."""
    return all(name in manifest.get("arrays", ()) for name in PERCEPTION_ARRAYS)


def has_episodic_labels(manifest: dict) -> bool:
    """Whether a dataset's shards hold the episodic explorer's labels (generate --episodic-labels)."""
    return all(name in manifest.get("arrays", ()) for name in EPISODIC_ARRAYS)


def stored_compress_level(manifest: dict) -> int:
    """The deflate level a dataset's shards were written at (read_manifest checks the field)."""
    return manifest.get("compress_level", LEGACY_COMPRESS_LEVEL)


RECORD_FIELDS = {"index": int, "file": str, "seed": int, "length": int, "sha256": str}


def read_manifest(directory: str | Path, check_shards: bool = True) -> dict:
    """The manifest of the dataset in ``directory``, checked: a DatasetError naming the file and the
    problem otherwise. ``check_shards``: also that every shard is there and not cut short."""
    directory = Path(directory)
    if not directory.exists():
        raise DatasetError(f"dataset folder {directory} does not exist")
    if not directory.is_dir():
        raise DatasetError(f"dataset folder {directory} is not a folder (give the folder holding manifest.json)")
    path = directory / "manifest.json"
    if not path.exists():
        raise DatasetError(f"{directory} is not a con-bench dataset: no dataset manifest at {path}")
    manifest = read_json(path, "dataset manifest", DatasetError)
    if not isinstance(manifest, dict) or manifest.get("format") != DATASET_FORMAT:
        raise DatasetError(f"{path} is not a con-bench dataset manifest (field 'format')")
    if manifest.get("format_version") != DATASET_FORMAT_VERSION:
        raise DatasetError(
            f"dataset manifest {path}: unsupported format_version {manifest.get('format_version')!r} "
            f"(this con-bench reads version {DATASET_FORMAT_VERSION})"
        )
    for field, kind in (("env_id", str), ("env_kwargs", dict), ("traj_len", int), ("trajectories", list)):
        if not isinstance(manifest.get(field), kind):
            raise DatasetError(f"dataset manifest {path}: field '{field}' is missing or not a {kind.__name__}")
    if "compress_level" in manifest:
        try:
            check_compress_level(manifest["compress_level"])
        except ValueError as error:
            raise DatasetError(f"dataset manifest {path}: field 'compress_level': {error}") from None
    for i, record in enumerate(manifest["trajectories"]):
        fields = record if isinstance(record, dict) else {}
        bad = [f for f, kind in RECORD_FIELDS.items() if not isinstance(fields.get(f), kind)]
        if bad or Path(record["file"]).name != record["file"] or not record["file"].endswith(".npz"):
            raise DatasetError(f"dataset manifest {path}: trajectories[{i}] is malformed ({', '.join(bad) or 'file'})")
    if check_shards:
        for record in manifest["trajectories"]:
            shard = directory / record["file"]
            if not shard.is_file():
                raise DatasetError(f"dataset shard {shard} is missing; {repair_hint(directory, manifest)}")
            if not zipfile.is_zipfile(shard):
                raise DatasetError(
                    f"dataset shard {shard} is damaged (cut short, or not an .npz); {repair_hint(directory, manifest)}"
                )
    return manifest


def repair_hint(directory: Path, manifest: dict | None = None) -> str:
    """How to write a dataset's damaged or missing shards again: generate resumes, keeping the shards
    that match their records and making the others again."""
    try:
        manifest = manifest or read_manifest(directory, check_shards=False)
        indexes = [r["index"] for r in manifest["trajectories"]]
        first, count = min(indexes), max(indexes) - min(indexes) + 1
        if "task_max_steps" in manifest["env_kwargs"]:  # set through the Python API only: no flag for it
            raise KeyError("task_max_steps")
        size = manifest["env_kwargs"].get("image_size")
        size = "" if size is None else f" --image-size {size if isinstance(size, int) else 'x'.join(map(str, size))}"
        level = stored_compress_level(manifest)
        level = "" if level == default_compress_level(manifest["env_id"]) else f" --compress-level {level}"
        level += " --perception-labels" if has_perception_labels(manifest) else ""
        level += " --episodic-labels" if has_episodic_labels(manifest) else ""
        command = (
            f"con-bench generate --env {manifest['env_id']} --n-envs {count} --seed-offset {first} "
            f"--traj-len {manifest['traj_len']} --label-policy {manifest.get('label_policy')}{size}{level} "
            f"--out {directory}"
        )
    except (DatasetError, KeyError, TypeError, ValueError):
        command = f"the con-bench generate command (or generate() call) that made it, with --out {directory},"
    return f"re-generate that trajectory: run {command} again (it resumes, keeping the intact shards)"


def manifest_sha256(directory: str | Path) -> str:
    return file_sha256(Path(directory) / "manifest.json")


@holding_output_folder(lambda settings, *args, **kwargs: settings.out_dir)
def generate(settings: GenerateSettings, show_progress: bool = True) -> dict:
    """Write (or complete) a dataset; returns the manifest."""
    from con_bench.progress import progress_bar

    on_ray = settings.backend == "ray"
    seeds = split_seeds("train", settings.n_envs, settings.seed_offset)
    out = check_output_folder(settings.out_dir)
    header = _header(settings)
    if settings.expert_mix:  # an agent that cannot be told the executed actions: refused before anything is written
        AgentBehaviour(settings.behaviour_agent, settings.env_id, settings.task_max_steps, settings.expert_mix)
    if (out / "manifest.json").exists():
        existing = read_manifest(out, check_shards=False)  # damaged shards are what a re-run repairs
        # A newer con-bench may complete a dataset; the level is checked below, with its own advice.
        claim_output_folder(
            out / "manifest.json", existing, header, "a dataset", ("con_bench_version", "compress_level"), DatasetError
        )
        if stored_compress_level(existing) != compress_level(settings):  # one level per dataset: shards reproduce
            raise DatasetError(
                f"{out} holds a dataset compressed at another level ({stored_compress_level(existing)}); "
                f"pass --compress-level {stored_compress_level(existing)} to complete it, or use another --out"
            )
    out.mkdir(parents=True, exist_ok=True)
    # Each shard's record sits beside it (traj_<index>.json, written after the shard), so progress
    # costs O(1) per trajectory; the manifest is assembled from the records that match their shards.
    records = {}
    for path in sorted(out.glob("traj_*.json")):
        try:
            record = json.loads(path.read_text())
            shard = out / record["file"]
            if record["seed"] in seeds and file_sha256(shard) == record["sha256"]:
                records[record["seed"]] = record
        except (OSError, KeyError, TypeError, ValueError):  # ValueError: JSON and UTF-8 errors
            continue  # torn or foreign: that trajectory is generated again
    write_json_atomic(out / "manifest.json", _manifest(header, records, len(seeds)))
    # A group with one trajectory missing runs again whole (its lockstep is part of what it records);
    # the shards it already has are kept as they are.
    todo = [(settings, g) for g in _groups(settings, seeds) if any(s not in records for _, s in g)]

    def add(shards: list[tuple[bytes, dict]]) -> None:
        for data, record in shards:
            if record["seed"] in records:
                continue
            write_bytes_atomic(out / record["file"], data)
            write_json_atomic(out / record["file"].replace(".npz", ".json"), record)
            records[record["seed"]] = record
            bar.update(1)

    bar = progress_bar(
        total=len(seeds),
        initial=len(records),
        unit="traj",
        desc=f"generating {settings.env_id}",
        disable=not show_progress,
    )
    try:
        if not on_ray and (settings.workers == 1 or len(todo) <= 1):
            for job in todo:
                add(_worker(job))
        elif todo:
            # Each shard is written here as soon as it is done (the manifest orders them), so a stop
            # (SIGTERM, Ctrl-C: the backend ends its workers) keeps every finished one.
            backend = make_backend(settings)
            with backend.dispatch(_worker, todo) as running:
                while running.pending:
                    for shards in running.done():
                        add(shards)
    finally:
        bar.close()
        manifest = _manifest(header, records, len(seeds))
        write_json_atomic(out / "manifest.json", manifest)
    return manifest


def _manifest(header: dict, records: dict[int, dict], wanted: int) -> dict:
    trajectories = sorted(records.values(), key=lambda r: r["index"])
    return {**header, "complete": len(trajectories) == wanted, "trajectories": trajectories}


def load_trajectory(
    directory: str | Path,
    record: dict,
    arrays: tuple[str, ...] = ARRAYS,
    prepare_images: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """The named arrays of one shard (npz members are decompressed only when named), once its bytes
    are checked against the manifest's SHA-256. ``prepare_images`` maps a chunk of frames (n, H, W, 3)
    to what is kept of them (n, ...): the frames are decompressed a chunk at a time into one reused
    buffer, so a trajectory kept smaller (ConRoom's, downscaled for the model) is never held whole at
    full size (2000 of its frames are 530 MB: allocating and filling them took longer than inflating)."""
    directory = Path(directory)
    path = directory / record["file"]
    try:
        data = path.read_bytes()
    except OSError as error:
        raise DatasetError(f"dataset shard {path} is unreadable ({error.strerror}); {repair_hint(directory)}") from None
    if "sha256" in record and bytes_sha256(data) != record["sha256"]:
        raise DatasetError(
            f"dataset shard {path} is damaged: its SHA-256 is not the manifest's (a copy cut short, or changed); "
            f"{repair_hint(directory)}"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            loaded = {}
            for name in arrays:
                if name == "images":
                    loaded[name] = _read_frames(_open_member(archive, "images.npy", data), prepare_images)
                    continue
                with archive.open(f"{name}.npy") as member:
                    loaded[name] = np.lib.format.read_array(member, allow_pickle=False)
            return loaded
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
        raise DatasetError(f"dataset shard {path} is unreadable ({error}); {repair_hint(directory)}") from None


FRAMES_PER_CHUNK = 64

try:  # ISA-L inflated a ConRoom shard's frames ~3x faster than zlib here (the same bytes out)
    from isal import isal_zlib
except ImportError:  # a plain install reads the shards with zlib
    isal_zlib = None


def _open_member(archive: zipfile.ZipFile, name: str, data: bytes):
    """A readable stream of one member of the zip ``archive`` made of ``data``: inflated by ISA-L where
    that is installed (the shard's SHA-256, checked before, already stands for zip's CRC-32), else zipfile's own."""
    info = archive.getinfo(name)
    if isal_zlib is None or info.compress_type != zipfile.ZIP_DEFLATED:
        return archive.open(info)
    local = memoryview(data)[info.header_offset : info.header_offset + 30]
    if bytes(local[:4]) != b"PK\x03\x04":
        raise zipfile.BadZipFile(f"{name}: no local file header where the directory says")
    start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")
    return _RawInflater(memoryview(data)[start : start + info.compress_size])


class _RawInflater:
    """``read``/``readinto`` over raw deflate bytes, inflating no more than each call asks for."""

    def __init__(self, compressed: memoryview):
        self.inflater, self.pending = isal_zlib.decompressobj(-15), compressed

    def readinto(self, view) -> int:
        view = memoryview(view).cast("B")
        filled = 0
        while filled < len(view) and not self.inflater.eof:
            # Called even with no input left: the inflater may hold output it had no room for.
            out = self.inflater.decompress(self.pending, len(view) - filled)
            self.pending = self.inflater.unconsumed_tail
            if not out:
                break  # the stream is cut short: the caller names it
            view[filled : filled + len(out)] = out
            filled += len(out)
        return filled

    def read(self, size: int) -> bytes:
        buffer = bytearray(size)
        return bytes(buffer[: self.readinto(buffer)])


def _read_frames(member, prepare: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
    shape = _frames_header(member)
    if shape[0] == 0:
        return np.empty(shape, dtype=np.uint8)
    if prepare is None:
        frames = np.empty(shape, dtype=np.uint8)
        for start in range(0, shape[0], FRAMES_PER_CHUNK):
            _read_exactly(member, memoryview(frames[start : start + FRAMES_PER_CHUNK]).cast("B"))
        return frames
    chunk = np.empty((min(FRAMES_PER_CHUNK, shape[0]), *shape[1:]), dtype=np.uint8)
    prepared = None
    for start in range(0, shape[0], FRAMES_PER_CHUNK):
        part = chunk[: min(FRAMES_PER_CHUNK, shape[0] - start)]
        _read_exactly(member, memoryview(part).cast("B"))
        out = prepare(part)
        if prepared is None:
            prepared = np.empty((shape[0], *out.shape[1:]), dtype=out.dtype)
        prepared[start : start + len(part)] = out
    return prepared


def _frames_header(member) -> tuple[int, ...]:
    version = np.lib.format.read_magic(member)
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran_order, dtype = read_header(member)
    if dtype != np.uint8 or fortran_order or len(shape) != 4 or shape[-1] != 3:
        raise InvalidInput(
            f"images.npy holds {dtype} {shape}{' (Fortran order)' if fortran_order else ''}, not (T, H, W, 3) uint8"
        )
    return tuple(int(n) for n in shape)


def _read_exactly(member, view: memoryview) -> None:
    filled = 0
    while filled < len(view):
        n = member.readinto(view[filled:])
        if not n:
            raise EOFError(f"images.npy ends {len(view) - filled} bytes early")
        filled += n


def frame_shape(directory: str | Path, record: dict) -> tuple[int, int, int]:
    """(H, W, 3) of a shard's frames, from its images header alone (nothing is decompressed but that)."""
    path = Path(directory) / record["file"]
    try:
        with zipfile.ZipFile(path) as archive, archive.open("images.npy") as member:
            return _frames_header(member)[1:]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as error:
        raise DatasetError(f"dataset shard {path} is unreadable ({error}); {repair_hint(Path(directory))}") from None
