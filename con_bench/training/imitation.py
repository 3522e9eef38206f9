"""``con-bench train``: imitation training of StateLinFormer and the GRU control (stateful or
stateless) and SPOC.

StateLinFormer (and the GRU, the same way) trains on segments of long cross-episode trajectories.
Each of the ``batch_size`` rows of a batch works through its own queue of trajectories, one
``segment_len`` segment per optimizer step. The two memory modes (``memory_mode``) differ only in
the memory a segment starts from:

- ``stateful``: the detached final state of a row's segment b is the initial state of its segment
  b+1 (the paper's M_T^(b) -> M_0^(b+1)), across optimizer steps; a row's state is re-initialised
  only when the row moves on to a new trajectory;
- ``stateless``: every segment starts from the zero state.

The SPOC baseline trains on windows of at most ``window`` (100) steps inside single tasks.

Loss: cross-entropy of the label action given the behaviour history (behaviour previous actions).
AdamW, linear learning-rate decay to zero, gradient clipping. Under ``torchrun`` each process takes
its share of the trajectories and DistributedDataParallel keeps the weights in sync; ``latest.pt``
holds every process's carried memory, and a resumed process takes back its own.

``train`` reads as the run goes: ``setup`` (processes, data, model, optimizer), ``resume_from_latest``,
then a ``train_step`` on each step's segments from ``batches``; ``RunLog`` writes a metrics.csv row every
``log_every`` steps, and ``save_checkpoints`` writes model.pt, agent.py and latest.pt every
``checkpoint_every`` steps and at the end.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from con_bench.errors import InvalidInput
from con_bench.evaluation.cpu_kernels import platform_description
from con_bench.files import (
    bytes_sha256,
    claim_output_folder,
    file_sha256,
    holding_output_folder,
    naming,
    read_json,
    save_atomic,
    write_bytes_atomic,
    write_json_atomic,
)
from con_bench.models.encoders import EncoderConfig, encoder_for
from con_bench.models.frames import prepare_images
from con_bench.models.gru import GruState
from con_bench.models.odometry import poses_along
from con_bench.models.policy import MODELS, build_model, checkpoint_payload, flush_denormals
from con_bench.models.rwkv7 import RWKV7State
from con_bench.training.datasets import (
    ARRAYS,
    EPISODIC_ARRAYS,
    frame_shape,
    has_episodic_labels,
    has_perception_labels,
    load_trajectory,
    manifest_sha256,
    read_manifest,
)
from con_bench.training.features import load_features, read_features_manifest

RecurrentState = RWKV7State | GruState  # what a recurrent model carries between segments


@dataclass
class TrainConfig:
    # A dataset folder, or a list of them (DAgger's rounds: one per round) of one env and frame size
    data: str | list[str] = ""
    out: str = ""
    model: str = "statelinformer"
    # "stateful" or "stateless": whether a segment starts from the previous one's memory; "": the model's
    # own (stateful where it carries memory, stateless for SPOC), filled in when the config is made.
    memory_mode: str = ""
    preset: str = "small"
    # Chosen on the val split for the reference agents (docs/results.md): the paper's lr 1e-4 at batch
    # 4 plateaued early on CPU-sized budgets; 1e-3 at batch 16 beat 3e-3 at batch 16.
    segment_len: int = 64
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.01
    epochs: int = 10
    max_frames: int | None = None  # stop after this many labelled frames (all processes together)
    # The feature folder of each ``data`` folder, in the same order (con-bench encode): train on their
    # frozen backbone's features instead of pixels; the model's image encoder is then that backbone
    # with a trained head. "": pixels.
    features: str | list[str] = ""
    # The loss on each task's first ``task_start_steps`` steps weighs ``task_start_weight`` times the
    # rest: there the way to a goal met in an earlier task is what memory gives (1.0: all steps alike).
    task_start_weight: float = 1.0
    task_start_steps: int = 0
    # The loss on steps where the label differs from the action of the explorer wiped at every task start
    # (the dataset's episodic_label_actions: generate --episodic-labels) weighs this many times the rest:
    # those are the decisions that memory of earlier tasks makes (1.0: all steps alike).
    memory_label_weight: float = 1.0
    # Weight of the map loss, added to the policy's: at every step, for every goal whose object has been
    # in view at some step of the trajectory so far, a second head on the memory predicts the first action
    # of a shortest path to it (the dataset's perception targets: generate --perception-labels). The
    # labels rarely need more than a segment's memory; this asks the memory to hold where things are.
    # 0: no map head. StateLinFormer only; the head acts only where an agent is given map_guidance.
    map_loss_weight: float = 0.0
    # False: the model is not fed its previous action (StateLinFormer's previous_action_input), so it
    # cannot learn to repeat the behaviour policy's last move instead of reading the frames.
    previous_action_input: bool = True
    # True: the model is fed the agent's dead-reckoned pose (StateLinFormer's pose_input), the cell offset
    # and heading since the stream began that con_bench.models.odometry tracks from the agent's own
    # actions and frames. ConMaze only (whole cells and quarter turns), trained on pixels.
    pose_input: bool = False
    # True: imitate the episodic explorer (the dataset's episodic_label_actions, generate --episodic-labels:
    # the explorer wiped at every task start) instead of the dataset's labels, whose perfect recall of the
    # whole trajectory asks for memory a model may not have; what is left to learn is finding the goal.
    episodic_labels: bool = False
    # A pretrained image encoder (con-bench pretrain-encoder's encoder.pt): the model's CNN trunk starts
    # from it and stays frozen; only the projection above it trains. "": the CNN trains from zero.
    image_encoder: str = ""
    grad_clip: float = 1.0
    seed: int = 0
    checkpoint_every: int = 200  # optimizer steps
    log_every: int = 10
    device: str = "auto"

    def __post_init__(self) -> None:
        if not self.memory_mode and self.model in ADAPTERS:
            self.memory_mode = ADAPTERS[self.model].memory_modes[0]

    def check(self) -> None:
        if self.model not in ADAPTERS:
            raise InvalidInput(f"unknown model {self.model!r}; choose from {sorted(ADAPTERS)}")
        adapter = ADAPTERS[self.model]
        if self.memory_mode not in adapter.memory_modes:
            raise InvalidInput(
                f"memory mode {self.memory_mode!r} is not available for {self.model}{adapter.memory_mode_note}; "
                f"use {adapter.memory_modes}"
            )
        for name in ("segment_len", "batch_size", "epochs", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise InvalidInput(f"lr must be > 0, got {self.lr}")
        if not self.memory_label_weight > 0:
            raise InvalidInput(f"memory_label_weight must be > 0, got {self.memory_label_weight}")
        if not self.map_loss_weight >= 0:
            raise InvalidInput(f"map_loss_weight must be >= 0, got {self.map_loss_weight}")
        if self.map_loss_weight and self.model != "statelinformer":
            raise InvalidInput(f"map_loss_weight trains StateLinFormer's map head; {self.model} has none")
        if not isinstance(self.previous_action_input, bool):
            raise InvalidInput(f"previous_action_input must be true or false, got {self.previous_action_input!r}")
        if not self.previous_action_input and self.model != "statelinformer":
            raise InvalidInput(f"previous_action_input=False is a StateLinFormer switch; {self.model} has none")
        if not isinstance(self.episodic_labels, bool):
            raise InvalidInput(f"episodic_labels must be true or false, got {self.episodic_labels!r}")
        if self.episodic_labels and self.memory_label_weight != 1.0:
            raise InvalidInput(
                "memory_label_weight weighs the steps where the labels differ from the episodic explorer's; "
                "with episodic_labels the labels are the episodic explorer's: give one"
            )
        if not isinstance(self.pose_input, bool):
            raise InvalidInput(f"pose_input must be true or false, got {self.pose_input!r}")
        if self.pose_input and self.model != "statelinformer":
            raise InvalidInput(f"pose_input is a StateLinFormer switch; {self.model} has none")
        if self.pose_input and folders(self.features):
            raise InvalidInput(
                "pose_input dead-reckons from the frames themselves (a forward move that leaves the view as it was "
                "hit a wall), so it trains on pixels: drop features"
            )
        if self.image_encoder and folders(self.features):
            raise InvalidInput(
                "image_encoder (a pretrained CNN trunk) and features (a frozen backbone's cache) are two encoders: "
                "give one"
            )
        MODELS[self.model][2](self.preset)  # an unknown preset for this model: named before any data is read
        if not self.task_start_weight > 0 or self.task_start_steps < 0:
            raise InvalidInput(
                f"task_start_weight must be > 0 and task_start_steps >= 0, got {self.task_start_weight} "
                f"and {self.task_start_steps}"
            )

    @classmethod
    def from_file(cls, path: str | Path, **overrides) -> TrainConfig:
        data = read_json(path, "a train config file")
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise InvalidInput(f"config file {path}: unknown keys {sorted(unknown)}")
        return cls(**{**data, **{k: v for k, v in overrides.items() if v is not None}})


# -- what each row trains on ------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    trajectory: int  # index into the manifest's trajectory list
    start: int
    end: int
    new_trajectory: bool  # the first segment of its trajectory in this row: start from zero memory


def segment_plan(
    lengths: list[int], batch_size: int, segment_len: int, epoch: int, seed: int, rank: int = 0, world: int = 1
) -> list[list[Segment]]:
    """Per batch row, the segments it trains on this epoch, in order. Trajectories are shuffled per
    epoch, split across processes, and dealt to the least-loaded row; a row reads each trajectory
    start to end in consecutive segments."""
    order = np.random.default_rng([seed, epoch]).permutation(len(lengths))[rank::world]
    rows: list[list[Segment]] = [[] for _ in range(batch_size)]
    for trajectory in order:
        row = min(range(batch_size), key=lambda r: len(rows[r]))
        length = lengths[trajectory]
        rows[row] += [
            Segment(int(trajectory), start, min(start + segment_len, length), start == 0)
            for start in range(0, length, segment_len)
        ]
    return rows


def window_plan(
    task_index_per_trajectory: list[np.ndarray],
    batch_size: int,
    window: int,
    epoch: int,
    seed: int,
    rank: int = 0,
    world: int = 1,
    group: int = 16,
) -> list[list[Segment]]:
    """SPOC: windows of at most ``window`` steps inside single tasks. Trajectories are shuffled per
    epoch, split across processes and read ``group`` at a time (a trajectory is costly to decompress,
    so only a few are held in memory); a group's windows are shuffled, then bucketed by length so the
    windows of one step are about as long as each other (a batch is padded to its longest window),
    and the steps are shuffled. Windows left over from a group's last, incomplete step join the next."""
    rng = np.random.default_rng([seed, epoch])
    order = rng.permutation(len(task_index_per_trajectory))[rank::world]
    rows: list[list[Segment]] = [[] for _ in range(batch_size)]
    pool: list[Segment] = []
    for first in range(0, len(order), group):
        for trajectory in order[first : first + group]:
            task_index = task_index_per_trajectory[trajectory]
            boundaries = np.flatnonzero(np.diff(task_index)) + 1
            for task_start, task_end in zip(np.r_[0, boundaries], np.r_[boundaries, len(task_index)]):
                for start in range(task_start, task_end, window):
                    pool.append(Segment(int(trajectory), int(start), int(min(start + window, task_end)), True))
        pool = [pool[i] for i in rng.permutation(len(pool))]
        pool.sort(key=lambda w: w.end - w.start)  # stable: equally long windows stay shuffled
        last_group = first + group >= len(order)
        n_steps = math.ceil(len(pool) / batch_size) if last_group else len(pool) // batch_size
        steps = [pool[i * batch_size : (i + 1) * batch_size] for i in range(n_steps)]
        pool = pool[n_steps * batch_size :]
        for i in rng.permutation(len(steps)):
            for row, w in enumerate(steps[i]):
                rows[row].append(w)
    return rows


def plan_steps(adapter: ModelAdapter, epoch: int, world: int) -> int:
    """Optimizer steps in an epoch: the longest row of any process (they must step together)."""
    return max(len(row) for rank in range(world) for row in adapter.plan(epoch, rank, world))


def steps_for_budget(adapter: ModelAdapter, epochs: int, world: int, max_frames: int) -> int:
    """Optimizer steps until ``max_frames`` labelled frames (all processes together) have been trained
    on. Padding does not count: a trajectory's short last segment, and SPOC's windows in tasks shorter
    than the window, hold fewer real steps than ``batch_size * segment_len``."""
    frames, steps = 0, 0
    for epoch in range(epochs):
        plans = [adapter.plan(epoch, rank, world) for rank in range(world)]
        for position in range(max(len(row) for plan in plans for row in plan)):
            frames += sum(
                row[position].end - row[position].start for plan in plans for row in plan if position < len(row)
            )
            steps += 1
            if frames >= max_frames:
                return steps
    return steps


def carry_state(previous: RecurrentState, segments: list[Segment | None], memory_mode: str) -> RecurrentState:
    """The memory each row's next segment starts from (see the module docstring)."""
    if memory_mode == "stateless":
        return previous.reset_rows(torch.ones(len(segments), dtype=torch.bool))
    fresh = torch.tensor([s is None or s.new_trajectory for s in segments])
    return previous.reset_rows(fresh)


# -- what differs between model families ------------------------------------------------------------
class ModelAdapter:
    """What the training loop needs to know about one model family: which segments each batch row
    reads, how a batch goes through the model, and the memory (if any) carried between steps. A new
    model is its module in ``con_bench/models/``, its name in ``models.MODEL_KINDS``, its classes in
    ``policy.MODELS`` and its adapter in ``ADAPTERS`` (an existing one where it carries memory the same
    way: the GRU trains with ``RecurrentAdapter``); tests/test_layout.py checks the three agree."""

    memory_modes: tuple[str, ...] = ()
    memory_mode_note = ""  # why a memory mode is missing, for the error message

    def __init__(self, config: TrainConfig, lengths: list[int], load_task_index):
        self.config = config
        self.lengths = lengths

    def plan(self, epoch: int, rank: int, world: int) -> list[list[Segment]]:
        raise NotImplementedError

    def forward(self, model, batch: dict, segments: list[Segment | None]) -> torch.Tensor:
        raise NotImplementedError

    def start(self, core, device) -> None:
        """Before the first step (and again at every epoch): the context of a fresh row."""

    def memory(self):
        """The context carried between optimizer steps, as saved in ``latest.pt``."""
        return None

    def load_memory(self, saved, device) -> None:
        pass


class RecurrentAdapter(ModelAdapter):
    """StateLinFormer and the GRU: rows read whole trajectories segment after segment; the recurrent
    state (RWKV's, the GRU's) is carried between a row's segments (stateful) or zeroed for each one
    (stateless)."""

    memory_modes = ("stateful", "stateless")
    map_logits: torch.Tensor | None = None  # the map head's, of the last forward (map_loss_weight > 0)

    def plan(self, epoch, rank, world):
        c = self.config
        return segment_plan(self.lengths, c.batch_size, c.segment_len, epoch, c.seed, rank, world)

    def start(self, core, device):
        self.state = core.initial_state(self.config.batch_size, device)

    def forward(self, model, batch, segments):
        state = carry_state(self.state, segments, self.config.memory_mode)
        inputs = (batch["images"], batch["goals"], batch["previous"], state)
        pose = {"poses": batch["poses"]} if self.config.pose_input else {}
        if self.config.map_loss_weight:
            logits, final, self.map_logits = model(*inputs, with_map=True, **pose)
        else:
            logits, final = model(*inputs, **pose)
        self.state = final.detach()
        return logits

    def memory(self):
        return tuple(getattr(self.state, f.name).cpu() for f in fields(self.state))

    def load_memory(self, saved, device):
        self.state = type(self.state)(*(t.to(device) for t in saved))


class WindowAdapter(ModelAdapter):
    """SPOC: windows of at most ``segment_len`` steps inside single tasks, no memory between them."""

    memory_modes = ("stateless",)
    memory_mode_note = " (SPOC has no recurrent memory: it trains on windows inside single tasks)"

    def __init__(self, config, lengths, load_task_index):
        super().__init__(config, lengths, load_task_index)
        from con_bench.models.spoc import preset

        window = preset(config.preset).window
        if config.segment_len > window:
            raise InvalidInput(f"SPOC windows hold at most {window} steps; got --segment-len {config.segment_len}")
        self.task_indices = load_task_index()  # window boundaries need only the task index

    def plan(self, epoch, rank, world):
        c = self.config
        # One group of trajectories per batch row: with the rows' leftovers that fits the store's cache.
        return window_plan(self.task_indices, c.batch_size, c.segment_len, epoch, c.seed, rank, world, c.batch_size)

    def forward(self, model, batch, segments):
        return model(batch["images"], batch["goals"], batch["previous"], batch["task_steps"], batch["mask"])


ADAPTERS: dict[str, type[ModelAdapter]] = {  # keys: models.MODEL_KINDS
    "statelinformer": RecurrentAdapter,
    "spoc": WindowAdapter,
    "gru": RecurrentAdapter,
}


# -- data -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Source:
    """One trajectory the trainer reads: its dataset folder and manifest record, and where its cached
    features are (a feature folder and its shard record; None: the trainer reads pixels)."""

    data_dir: Path
    record: dict
    features: tuple[Path, dict] | None = None


def dataset_sources(directory: Path, records: list[dict], features: Path | None = None) -> list[Source]:
    """The trajectories ``records`` of the dataset at ``directory``, with their shards of the feature
    folder ``features`` when given."""
    shards = {}
    if features is not None:
        shards = {r["index"]: r for r in read_features_manifest(features, directory)["shards"]}
    return [Source(Path(directory), r, (Path(features), shards[r["index"]]) if features else None) for r in records]


class TrajectoryStore:
    """Loads trajectories on demand and keeps the few that batch rows are reading: the least recently
    read goes first, so a cache of one trajectory per row (plus a spare) never drops one still being
    read. Where the model downscales its frames, they are kept as ``frames.prepare_images`` makes
    them (ConRoom's 394x224 become 128x73 float32: 224 MB per 2000-step trajectory instead of 530 MB,
    each frame prepared once rather than once per batch it is in). A trajectory with cached features
    (``Source.features``) has its frames' backbone features as its "images", (T, dim) float16: 15 MB
    per ConRoom trajectory."""

    def __init__(
        self,
        sources: list[Source],
        capacity: int,
        input_size: tuple[int, int] | None = None,
        extra_arrays: tuple[str, ...] = (),
        poses: bool = False,
        episodic_labels: bool = False,
    ):
        self.sources, self.capacity, self.poses = sources, capacity, poses
        self.episodic_labels = episodic_labels
        self.arrays = ARRAYS + tuple(extra_arrays)  # what each trajectory is read with
        self.prepare = None
        if input_size is not None and any(source.features is None for source in sources):
            threads = max(1, torch.get_num_threads())  # the downscale's numpy work releases the GIL
            pool = ThreadPoolExecutor(threads, thread_name_prefix="prepare-frames") if threads > 1 else None

            def prepare_part(frames: np.ndarray) -> np.ndarray:
                return prepare_images(torch.from_numpy(frames), input_size).numpy()

            def prepare(frames: np.ndarray) -> np.ndarray:
                if pool is None:
                    return prepare_part(frames)
                return np.concatenate(list(pool.map(prepare_part, np.array_split(frames, threads))))

            self.prepare = prepare
        self._cache: dict[int, dict] = {}

    def get(self, index: int) -> dict:
        if index in self._cache:
            self._cache[index] = self._cache.pop(index)  # now the most recently read
        else:
            if len(self._cache) >= self.capacity:
                self._cache.pop(next(iter(self._cache)))
            source = self.sources[index]
            if source.features is None:
                data = load_trajectory(source.data_dir, source.record, arrays=self.arrays, prepare_images=self.prepare)
            else:
                data = load_trajectory(source.data_dir, source.record, tuple(a for a in self.arrays if a != "images"))
                data["images"] = load_features(*source.features)
            previous = np.empty(len(data["behaviour_actions"]), dtype=np.int64)
            previous[1:] = data["behaviour_actions"][:-1]
            previous[0] = -1  # replaced by the model's "no previous action" id
            data["previous_actions"] = previous
            if self.episodic_labels:  # the labels the model imitates, wherever a batch reads them
                data["label_actions"] = data.pop("episodic_label_actions")
            if self.poses:  # TrainConfig.check and check_pose_input keep these the rendered frames
                data["poses"] = poses_along(previous, data["images"])
            data["task_steps"] = task_steps(data["task_index"])
            if "goal_visible" in data and "goal_action" in data:
                data["map_targets"] = map_targets(data["goal_visible"], data["goal_action"])
            self._cache[index] = data
        return self._cache[index]


def task_steps(task_index: np.ndarray) -> np.ndarray:
    """Steps since the current task began, as the env reports ``info["task_step"]``."""
    starts = np.r_[0, np.flatnonzero(np.diff(task_index)) + 1]
    lengths = np.diff(np.r_[starts, len(task_index)])
    return np.arange(len(task_index)) - np.repeat(starts, lengths)


def map_targets(goal_visible: np.ndarray, goal_action: np.ndarray) -> np.ndarray:
    """(T, G) int64: the map loss's target at each step for each goal, the first action of a shortest
    path to it, where its object has been in view at this step or an earlier one of the trajectory and
    it can be reached; -1 elsewhere (no loss)."""
    seen = np.logical_or.accumulate(goal_visible.astype(bool), axis=0)
    return np.where(seen & (goal_action >= 0), goal_action, -1).astype(np.int64)


def collate(store: TrajectoryStore, segments: list[Segment | None], no_action: int) -> dict:
    """Batch tensors (B, T, ...), T the longest segment's length, and a mask of real (not padding) steps."""
    first = next(s for s in segments if s is not None)
    length = max(s.end - s.start for s in segments if s is not None)
    sample = store.get(first.trajectory)["images"]
    batch = len(segments)
    images = np.zeros((batch, length, *sample.shape[1:]), dtype=sample.dtype)
    goals = np.zeros((batch, length), dtype=np.int64)
    previous = np.full((batch, length), no_action, dtype=np.int64)
    labels = np.zeros((batch, length), dtype=np.int64)
    task_steps = np.zeros((batch, length), dtype=np.int64)
    memory_steps = np.zeros((batch, length), dtype=bool)  # the label is not the episodic explorer's
    mask = np.zeros((batch, length), dtype=bool)
    with_map = "map_targets" in store.get(first.trajectory)
    with_poses = "poses" in store.get(first.trajectory)
    poses = np.zeros((batch, length, 3), dtype=np.int64)  # padding: the origin, masked out of the loss
    if with_map:
        map_targets = np.full((batch, length, store.get(first.trajectory)["map_targets"].shape[1]), -1, dtype=np.int64)
    for row, seg in enumerate(segments):
        if seg is None:
            continue
        data, n = store.get(seg.trajectory), seg.end - seg.start
        images[row, :n] = data["images"][seg.start : seg.end]
        goals[row, :n] = data["goals"][seg.start : seg.end]
        previous[row, :n] = data["previous_actions"][seg.start : seg.end]
        labels[row, :n] = data["label_actions"][seg.start : seg.end]
        task_steps[row, :n] = data["task_steps"][seg.start : seg.end]
        if "episodic_label_actions" in data:
            memory_steps[row, :n] = labels[row, :n] != data["episodic_label_actions"][seg.start : seg.end]
        if with_map:
            map_targets[row, :n] = data["map_targets"][seg.start : seg.end]
        if with_poses:
            poses[row, :n] = data["poses"][seg.start : seg.end]
        mask[row, :n] = True
    previous[previous < 0] = no_action
    arrays = dict(
        images=images,
        goals=goals,
        previous=previous,
        labels=labels,
        task_steps=task_steps,
        memory_steps=memory_steps,
        mask=mask,
    )
    if with_map:
        arrays["map_targets"] = map_targets
    if with_poses:
        arrays["poses"] = poses
    return {k: torch.from_numpy(v) for k, v in arrays.items()}


# -- one run: setup, resume, the step, the log, the save ---------------------------------------------
@dataclass
class Run:
    """What a run trains with, and how far it has got: ``step`` and ``frames`` count the whole run (all
    processes together); ``epoch`` and ``position`` are this process's place in its plan, the next step's."""

    config: TrainConfig
    rank: int
    world: int
    device: torch.device
    out: Path
    env_id: str
    data_hash: str  # the dataset's manifest SHA-256: a resumed run must read the same data
    store: TrajectoryStore
    adapter: ModelAdapter
    core: torch.nn.Module  # the model itself: what is saved and loaded
    model: torch.nn.Module  # the model the step runs: ``core``, or its DistributedDataParallel wrapper
    optimizer: torch.optim.Optimizer
    schedule: torch.optim.lr_scheduler.LambdaLR
    steps_per_epoch: list[int]
    total_steps: int
    step: int = 0
    epoch: int = 0
    position: int = 0
    frames: int = 0
    elapsed: float = 0.0
    # The last step's map loss summed over its (step, goal) pairs, those predicted right, and their count
    # (map_loss_weight > 0), for the log.
    map_stats: tuple[float, int, int] = (0.0, 0, 0)
    # What the steps ran on, in order (training_platform): a resume elsewhere appends; model.pt records it,
    # since the weights are the same bits only where the kernels, threads and device are.
    platforms: list[str] = field(default_factory=list)


def check_pose_input(config: TrainConfig, manifest: dict) -> None:
    """Dead reckoning holds on ConMaze's grid only: ConRoom's moves are continuous and can slide."""
    if config.pose_input and not manifest["env_id"].startswith("ConMaze"):
        raise InvalidInput(
            f"pose_input dead-reckons on ConMaze's grid of cells and quarter turns; the dataset is {manifest['env_id']}"
        )


def setup(config: TrainConfig) -> Run:
    """Processes, device, dataset, model and optimizer of a run at step 0. Writes nothing: a resume that
    is refused must leave ``--out`` as it was."""
    config.check()
    flush_denormals()
    rank, world = _distributed()
    device = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if config.device == "auto" else config.device
    )
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", rank % torch.cuda.device_count())
    torch.manual_seed(config.seed)
    manifest, encoder, sources, data_hash = training_data(config)
    extra = (EPISODIC_ARRAYS if config.memory_label_weight != 1.0 or config.episodic_labels else ()) + (
        ("goal_visible", "goal_action") if config.map_loss_weight else ()
    )
    check_pose_input(config, manifest)
    store = TrajectoryStore(
        sources,
        capacity=config.batch_size + 2,
        input_size=encoder.input_size,
        extra_arrays=extra,
        poses=config.pose_input,
        episodic_labels=config.episodic_labels,
    )
    adapter = ADAPTERS[config.model](
        config,
        [source.record["length"] for source in sources],
        lambda: [load_trajectory(s.data_dir, s.record, ("task_index",))["task_index"] for s in sources],
    )
    switches = {"map_head": True} if config.map_loss_weight else {}
    if not config.previous_action_input:
        switches["previous_action_input"] = False
    if config.pose_input:
        switches["pose_input"] = True
    core = build_model(config.model, config.preset, encoder, **switches)
    if config.image_encoder:
        freeze_pretrained_trunk(core, config.image_encoder)
    core = core.to(device)
    model = core
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            core, device_ids=[device.index] if device.type == "cuda" else None
        )
    steps_per_epoch = [plan_steps(adapter, e, world) for e in range(config.epochs)]
    total_steps = sum(steps_per_epoch)
    if config.max_frames is not None:
        total_steps = steps_for_budget(adapter, config.epochs, world, config.max_frames)
    trained = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trained, lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: max(0.0, 1.0 - s / max(1, total_steps)))
    adapter.start(core, device)
    return Run(
        config=config,
        rank=rank,
        world=world,
        device=device,
        out=Path(config.out),
        env_id=manifest["env_id"],
        data_hash=data_hash,
        store=store,
        adapter=adapter,
        core=core,
        model=model,
        optimizer=optimizer,
        schedule=schedule,
        steps_per_epoch=steps_per_epoch,
        total_steps=total_steps,
        platforms=[training_platform(device, world)],
    )


# A resumed latest.pt written before runs recorded their platform: where its steps ran is not known.
PLATFORM_NOT_RECORDED = "not recorded"


def training_platform(device: torch.device, world: int) -> str:
    """What a retrain to the same bits must match: the platform (torch's kernel levels included) and the
    threads or GPU that ran the steps."""
    if device.type == "cuda":
        compute = torch.cuda.get_device_name(device)
    else:
        threads = torch.get_num_threads()
        compute = f"{threads} CPU thread{'s' if threads > 1 else ''}"
    return f"{platform_description()}; {compute}" + (f", {world} processes" if world > 1 else "")


def freeze_pretrained_trunk(model: torch.nn.Module, path: str | Path) -> None:
    """Load a pretrained encoder file's CNN trunk into ``model``'s image encoder and freeze it. The
    trunk must be the model's own (widths, patch, input size): a ValueError naming both otherwise."""
    from con_bench.training.perception import read_encoder_file

    saved = read_encoder_file(path)
    mine, theirs = model.encoder.config, saved["encoder"]
    shape = ("channels", "patch", "input_size")
    if any(getattr(mine, k) != getattr(theirs, k) for k in shape):
        raise InvalidInput(
            f"image encoder {path} is a CNN of {', '.join(f'{k} {getattr(theirs, k)}' for k in shape)}; "
            f"this model's is {', '.join(f'{k} {getattr(mine, k)}' for k in shape)} "
            "(pretrain it with this model's widths and frames)"
        )
    trunk = {k[len("conv.") :]: v for k, v in saved["image_encoder"].items() if k.startswith("conv.")}
    model.encoder.image.conv.load_state_dict(trunk)
    model.encoder.image.conv.requires_grad_(False)


def folders(value: str | list[str]) -> list[Path]:
    """``TrainConfig.data`` or ``.features`` as a list of folders."""
    return [Path(v) for v in ([value] if isinstance(value, str | Path) else value) if str(v)]


def training_data(config: TrainConfig) -> tuple[dict, EncoderConfig, list[Source], str]:
    """The first dataset's manifest, the step encoder the data calls for, every trajectory of every
    dataset (with its cached features), and the data's hash (one dataset's manifest SHA-256; of
    several, the SHA-256 of theirs in order): a resumed run must read the same data."""
    data_dirs, feature_dirs = folders(config.data), folders(config.features)
    if not data_dirs:
        raise InvalidInput("no dataset given (--data)")
    if feature_dirs and len(feature_dirs) != len(data_dirs):
        raise InvalidInput(
            f"--features needs one feature folder per --data dataset, in the same order "
            f"(got {len(feature_dirs)} for {len(data_dirs)})"
        )
    manifests = [read_manifest(d) for d in data_dirs]
    first = manifests[0]
    for directory, manifest in zip(data_dirs[1:], manifests[1:]):
        if (manifest["env_id"], manifest["env_kwargs"]) != (first["env_id"], first["env_kwargs"]):
            raise InvalidInput(
                f"dataset {directory} is of {manifest['env_id']} {manifest['env_kwargs']}, {data_dirs[0]} of "
                f"{first['env_id']} {first['env_kwargs']}: one run trains on one env's frames"
            )
    if config.map_loss_weight:
        for directory, manifest in zip(data_dirs, manifests):
            if not has_perception_labels(manifest):
                raise InvalidInput(
                    f"map_loss_weight needs the perception targets (which goals are in view, the way to each), "
                    f"which dataset {directory} lacks: make it with con-bench generate --perception-labels"
                )
    if config.memory_label_weight != 1.0 or config.episodic_labels:
        switch = "episodic_labels" if config.episodic_labels else "memory_label_weight"
        for directory, manifest in zip(data_dirs, manifests):
            if not has_episodic_labels(manifest):
                raise InvalidInput(
                    f"{switch} needs the episodic explorer's labels, which dataset {directory} lacks: "
                    "make it with con-bench generate --episodic-labels"
                )
    sources = [
        source
        for i, (directory, manifest) in enumerate(zip(data_dirs, manifests))
        for source in dataset_sources(directory, manifest["trajectories"], feature_dirs[i] if feature_dirs else None)
    ]
    if not sources:
        raise InvalidInput(f"dataset {data_dirs[0]} holds no trajectories")
    encoder = _encoder(first, frame_shape(data_dirs[0], first["trajectories"][0]))
    if feature_dirs:
        described = [read_features_manifest(f, d)["encoder"] for f, d in zip(feature_dirs, data_dirs)]
        if any(d != described[0] for d in described):
            raise InvalidInput(
                f"the feature folders {', '.join(map(str, feature_dirs))} hold different encoders' features"
            )
        encoder = replace(encoder, backbone=described[0]["backbone"], input_size=tuple(described[0]["input_size"]))
    hashes = [manifest_sha256(d) for d in data_dirs]
    data_hash = hashes[0] if len(hashes) == 1 else bytes_sha256(" ".join(hashes).encode())
    return first, encoder, sources, data_hash


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (torch.distributed.get_rank(), world) if world > 1 else (0, 1)


def _encoder(manifest: dict, frame: tuple[int, int, int]) -> EncoderConfig:
    """The step encoder for the dataset's env: image size from the data; goal and action counts from the
    env's spaces, which only a built env tells."""
    import gymnasium as gym

    import con_bench  # noqa: F401

    env = gym.make(manifest["env_id"], **manifest["env_kwargs"])
    encoder = encoder_for(frame, env.observation_space["goal"].n, env.action_space.n)
    env.close()
    return encoder


def resume_from_latest(run: Run) -> None:
    """Take up ``latest.pt`` (when there is one): weights, optimizer, schedule, progress, and this
    process's own data position and carried memory."""
    latest = run.out / "latest.pt"
    saved = _read_latest(latest, run.rank, run.world, run.device)
    if saved is None:
        return
    _check_latest_fits(run, latest, saved)
    own = saved["ranks"][run.rank] if saved.get("world_size") is not None else saved
    run.core.load_state_dict(saved["model"])
    run.optimizer.load_state_dict(saved["optimizer"])
    run.schedule.load_state_dict(saved["schedule"])
    run.step, run.frames, run.elapsed = (saved[k] for k in ("step", "frames", "elapsed"))
    run.epoch, run.position = own["epoch"], own["position"]
    run.adapter.load_memory(own["memory"], run.device)
    recorded, now = saved.get("platforms") or [PLATFORM_NOT_RECORDED], run.platforms[-1]
    run.platforms = recorded if recorded[-1] == now else [*recorded, now]


def _read_latest(latest: Path, rank: int, world: int, device) -> dict | None:
    """``latest.pt`` as rank 0 reads it, handed to every process (a process on another machine has no
    copy: only rank 0 writes the checkpoints); None when there is none. A damaged file is a ValueError
    naming it, the same on every process."""
    length = torch.tensor([-1], dtype=torch.int64, device=device)
    data = b""
    if rank == 0 and latest.exists():
        try:
            data = latest.read_bytes()
            length[0] = len(data)
        except OSError as error:
            length[0] = -2
            reason = error.strerror or str(error)
    if world > 1:
        torch.distributed.broadcast(length, src=0)
        if int(length) > 0:
            buffer = torch.empty(int(length), dtype=torch.uint8, device=device)
            if rank == 0:
                buffer.copy_(torch.frombuffer(bytearray(data), dtype=torch.uint8))
            torch.distributed.broadcast(buffer, src=0)
            data = buffer.cpu().numpy().tobytes()
    if int(length) == -1:
        return None
    recover = "run again without --resume to start over in this --out (its files are replaced), or give a new --out"
    if int(length) == -2:
        raise InvalidInput(f"{latest} cannot be read ({reason if rank == 0 else 'on rank 0'}); {recover}")
    try:
        saved = torch.load(io.BytesIO(data), map_location=device, weights_only=False)
    except Exception as error:  # noqa: BLE001 - a damaged file fails in many ways (zip, pickle, EOF, seek)
        reason = str(error).split(". ")[0]
        raise InvalidInput(
            f"{latest} is damaged (truncated or not a checkpoint: {type(error).__name__}: {reason}); {recover}"
        ) from None
    missing = [k for k in _LATEST_KEYS if k not in saved] if isinstance(saved, dict) else list(_LATEST_KEYS)
    if missing:
        raise InvalidInput(f"{latest} is not a con-bench train checkpoint (it lacks {', '.join(missing)}); {recover}")
    return saved


_LATEST_KEYS = (
    *("config", "data_manifest_sha256", "model", "optimizer", "schedule"),
    *("step", "epoch", "position", "frames", "elapsed", "memory"),
)


def _comparable(config: dict) -> dict:
    """A config as a resume compares it: one dataset given as a folder or as a one-folder list is the
    same data (``con-bench train`` records the one, ``con-bench dagger`` the other)."""
    config = {**config, **{key: [str(f) for f in folders(config[key])] for key in ("data", "features")}}
    for switch in ("pose_input", "episodic_labels"):  # runs made before a switch existed record no such key
        if not config.get(switch, False):
            config.pop(switch, None)
    return config


def _check_latest_fits(run: Run, latest: Path, saved: dict) -> None:
    """Refuse a ``latest.pt`` of another run: config, dataset, architecture or number of processes."""
    config, world = _comparable(asdict(run.config)), run.world
    # A field added since the run began holds its default there, as the run trained with it.
    saved_config = _comparable({**asdict(TrainConfig()), **saved["config"]})
    claim_output_folder(
        latest,
        {**saved_config, "data_manifest_sha256": saved["data_manifest_sha256"]},
        {**config, "data_manifest_sha256": run.data_hash},
        "a run",
        # A run folder may move (a finished run copied in as a DAgger round 0): where it lives is no setting.
        may_change=("out",),
        advice="start a new --out",
    )
    if saved.get("model_config", run.core.config.to_dict()) != run.core.config.to_dict():
        raise InvalidInput(
            f"{latest} holds a model of another architecture than this con-bench builds; start a new --out"
        )
    saved_world = saved.get("world_size")
    if saved_world is None and world > 1:
        raise InvalidInput(
            f"{latest} was written before con-bench saved every process's carried memory (it holds rank 0's "
            f"only) and cannot resume a run of {_processes(world)}; start a new --out"
        )
    if saved_world is not None and saved_world != world:
        raise InvalidInput(
            f"{latest} was written by a run of {_processes(saved_world)} and this run has {_processes(world)}: "
            f"each process carries the memory of its own trajectories, so resume with {_processes(saved_world)} "
            "in all (torchrun's --nnodes times --nproc-per-node) or start a new --out"
        )


def _processes(n: int) -> str:
    return f"{n} process" if n == 1 else f"{n} processes"


def batches(run: Run):
    """Each optimizer step's segments, one per batch row (None: the row has run out), and whether this
    process has run out altogether. Advances ``run.epoch`` and ``run.position`` as it goes, so while a
    step runs they already name the next one, which is what ``latest.pt`` must hold."""
    config = run.config
    while run.step < run.total_steps and run.epoch < config.epochs:
        plan = run.adapter.plan(run.epoch, run.rank, run.world)
        while run.position < run.steps_per_epoch[run.epoch] and run.step < run.total_steps:
            segments = [row[run.position] if run.position < len(row) else None for row in plan]
            run.position += 1
            if all(s is None for s in segments):
                # Still a step (DDP's all-reduce needs every process), on any segment, with nothing to learn.
                yield [next(s for row in plan for s in row)] + [None] * (config.batch_size - 1), True
            else:
                yield segments, False
        if run.position >= run.steps_per_epoch[run.epoch]:
            run.epoch, run.position = run.epoch + 1, 0
            run.adapter.start(run.core, run.device)  # a new epoch deals new trajectories to every row


def loss_weights(
    config: TrainConfig, task_steps: torch.Tensor, mask: torch.Tensor, memory_steps: torch.Tensor | None = None
) -> torch.Tensor:
    """(B, T): each labelled step's weight in the loss (0 on padding)."""
    weights = mask.to(torch.float32)
    if config.task_start_weight != 1.0 and config.task_start_steps > 0:
        weights = weights * torch.where(task_steps < config.task_start_steps, config.task_start_weight, 1.0)
    if config.memory_label_weight != 1.0 and memory_steps is not None:
        weights = weights * torch.where(memory_steps, config.memory_label_weight, 1.0)
    return weights


def map_head_loss(map_logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, int, int]:
    """The map loss (mean cross-entropy over the (step, goal) pairs with a target, on real steps), the
    pairs it predicts right, and how many pairs there are. ``map_logits`` (B, T, G, A), ``targets`` (B, T, G)."""
    targets = targets.masked_fill(~mask[..., None], -1)
    flat_logits, flat_targets = map_logits.reshape(-1, map_logits.shape[-1]), targets.reshape(-1)
    count = int((flat_targets >= 0).sum())
    loss = F.cross_entropy(flat_logits, flat_targets, ignore_index=-1, reduction="sum") / max(1, count)
    correct = int(((flat_logits.argmax(-1) == flat_targets) & (flat_targets >= 0)).sum())
    return loss, correct, count


def train_step(run: Run, segments: list[Segment | None], idle: bool) -> tuple[float, int, int]:
    """One optimizer step; returns the batch's mean loss, correct labels and labelled frames (this
    process's). An idle step's mask is all zero: its loss and gradients are zero."""
    batch = {k: v.to(run.device) for k, v in collate(run.store, segments, run.core.encoder.no_action).items()}
    logits = run.adapter.forward(run.model, batch, segments)
    mask = torch.zeros_like(batch["mask"]) if idle else batch["mask"]
    token_loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), batch["labels"].reshape(-1), reduction="none")
    weights = loss_weights(run.config, batch["task_steps"], mask, batch["memory_steps"]).reshape(-1)
    loss = (token_loss * weights).sum() / weights.sum().clamp(min=1)
    objective = loss
    if run.config.map_loss_weight:
        map_loss, map_correct, map_count = map_head_loss(run.adapter.map_logits, batch["map_targets"], mask)
        objective = loss + run.config.map_loss_weight * map_loss
        run.map_stats = (float(map_loss.detach()) * map_count, map_correct, map_count)
    run.optimizer.zero_grad(set_to_none=True)
    objective.backward()
    torch.nn.utils.clip_grad_norm_(run.model.parameters(), run.config.grad_clip)
    run.optimizer.step()
    run.schedule.step()
    run.step += 1
    n_tokens = int(mask.sum())
    counts = torch.tensor([n_tokens], device=run.device)
    if run.world > 1:
        torch.distributed.all_reduce(counts)
    run.frames += int(counts)
    correct = int(((logits.argmax(-1) == batch["labels"]) & mask).sum())
    return float(loss.detach()), correct, n_tokens


class RunLog:
    """What a run reports: rank 0 writes config.json, a metrics.csv row (and TensorBoard scalars, when
    TensorBoard is installed) every ``log_every`` steps, averaged over the steps since the last row; the
    progress bar shows the last row's loss and speed. The time between rows adds up to ``run.elapsed``."""

    COLUMNS = ["step", "epoch", "frames", "loss", "accuracy", "lr", "frames_per_second", "elapsed_seconds"]
    MAP_COLUMNS = ["map_loss", "map_accuracy"]  # after them, in a run with the map loss (loss: the policy's)

    def __init__(self, run: Run, resume: bool, show_progress: bool):
        from con_bench.progress import progress_bar

        self.path = run.out / "metrics.csv"
        self.with_map = bool(run.config.map_loss_weight)
        self.columns = self.COLUMNS + (self.MAP_COLUMNS if self.with_map else [])
        self.writer = None
        if run.rank == 0:
            run.out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(run.out / "config.json", asdict(run.config))
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(run.out / "tensorboard")
            except Exception:  # noqa: BLE001 - TensorBoard is optional
                self.writer = None
            if not resume or not self.path.exists():
                with open(self.path, "w", newline="") as f:
                    csv.writer(f).writerow(self.columns)
            else:
                self._drop_rows_after(run.step)
        self.bar = progress_bar(
            total=run.total_steps,
            initial=run.step,
            unit="step",
            desc=f"{run.config.model} {run.config.memory_mode}",
            disable=not show_progress or run.rank != 0,
        )
        self._start_window()

    def _drop_rows_after(self, step: int) -> None:
        """A resumed run appends to the rows it wrote before, once the rows logged after the checkpoint
        it resumes from are gone: those steps run again, and each step must have one row."""
        with open(self.path, newline="") as f:
            rows = list(csv.reader(f))
        kept = [rows[0]] + [row for row in rows[1:] if row and int(row[0]) <= step]
        if len(kept) < len(rows):
            text = io.StringIO()
            csv.writer(text).writerows(kept)
            write_bytes_atomic(self.path, text.getvalue().encode())

    def _start_window(self) -> None:
        self.loss, self.correct, self.tokens, self.started = 0.0, 0, 0, time.perf_counter()
        self.map_loss, self.map_correct, self.map_pairs = 0.0, 0, 0

    def step(self, run: Run, loss: float, correct: int, tokens: int) -> None:
        """After each optimizer step, with what ``train_step`` returned."""
        self.loss += loss * tokens
        self.correct += correct
        self.tokens += tokens
        if self.with_map:
            map_loss, map_correct, map_pairs = run.map_stats
            self.map_loss, self.map_correct, self.map_pairs = (
                self.map_loss + map_loss,
                self.map_correct + map_correct,
                self.map_pairs + map_pairs,
            )
        if run.step % run.config.log_every == 0 or run.step == run.total_steps:
            seconds = time.perf_counter() - self.started
            run.elapsed += seconds
            row = [
                run.step,
                run.epoch,
                run.frames,
                self.loss / max(1, self.tokens),
                self.correct / max(1, self.tokens),
                run.schedule.get_last_lr()[0],
                self.tokens * run.world / max(seconds, 1e-9),
                round(run.elapsed, 3),
            ]
            if self.with_map:
                row += [self.map_loss / max(1, self.map_pairs), self.map_correct / max(1, self.map_pairs)]
            if run.rank == 0:
                with naming(self.path), open(self.path, "a", newline="") as f:
                    csv.writer(f).writerow(row)
                if self.writer is not None:
                    for name, value in zip(self.COLUMNS[3:7], row[3:7]):
                        self.writer.add_scalar(name, value, run.frames)
            self.bar.set_postfix(loss=f"{row[3]:.3f}", fps=f"{row[6]:.0f}")
            self._start_window()
        self.bar.update(1)


def save_checkpoints(run: Run) -> None:
    """model.pt (the policy), agent.py and latest.pt (the training state), each replaced atomically.
    Every process must call it: it gathers every process's memory; rank 0 writes."""
    ranks = _every_rank(run.adapter.memory(), run.epoch, run.position, run.world, run.device)
    if run.rank != 0:
        return
    config = run.config
    meta = dict(
        memory_mode=config.memory_mode,
        steps=run.step,
        frames=run.frames,
        data_manifest_sha256=run.data_hash,
        env_id=run.env_id,
        train_config=asdict(config),
        training_platforms=run.platforms,
    )
    policy = checkpoint_payload(run.core, **meta)
    # suffix="": torch.save names the archive inside the file after the file's name less its last extension,
    # so the temporary ".model.pt.<random>" gives ".model.pt" every time: a run's model.pt is the same bytes
    # (and agent.py pins the same SHA-256) whenever the run is repeated.
    save_atomic(run.out / "model.pt", lambda tmp: torch.save(policy, tmp), suffix="")
    write_agent_file(run.out, f"{config.model}-{config.memory_mode}")
    state = {
        "config": asdict(config),
        "data_manifest_sha256": run.data_hash,
        "model": run.core.state_dict(),
        "model_config": run.core.config.to_dict(),
        "optimizer": run.optimizer.state_dict(),
        "schedule": run.schedule.state_dict(),
        "step": run.step,
        "epoch": run.epoch,
        "position": run.position,
        "frames": run.frames,
        "elapsed": run.elapsed,
        "memory": ranks[0]["memory"],  # rank 0's also under the key single-process readers take (stored once)
        "world_size": run.world,
        "ranks": ranks,  # per process: its carried memory and data position
        "platforms": run.platforms,
    }
    save_atomic(run.out / "latest.pt", lambda tmp: torch.save(state, tmp), suffix="")


def _every_rank(memory, epoch: int, position: int, world: int, device) -> list[dict]:
    """Every process's carried memory and data position, in rank order; every process must call it.
    A process's rows read its own trajectories, so its memory is its own and cannot stand in for another's."""
    if world == 1:
        return [{"memory": memory, "epoch": epoch, "position": position}]

    def gather(tensor: torch.Tensor) -> list[torch.Tensor]:
        # Tensors on the process's device, not objects: NCCL gathers only CUDA tensors.
        parts = [torch.empty_like(tensor) for _ in range(world)]
        torch.distributed.all_gather(parts, tensor.contiguous())
        return [p.cpu() for p in parts]

    positions = gather(torch.tensor([epoch, position], device=device))
    memories = [None] * world if memory is None else list(zip(*(gather(t.to(device)) for t in memory)))
    return [{"memory": m, "epoch": int(p[0]), "position": int(p[1])} for m, p in zip(memories, positions)]


def _lock_folder(config: TrainConfig, *args, **kwargs) -> str | None:
    """The folder whose lock the run holds: rank 0's; the other processes of a run share its folder."""
    return config.out or None if os.environ.get("RANK", "0") == "0" else None


@holding_output_folder(_lock_folder)
def train(config: TrainConfig, resume: bool = False, show_progress: bool = True) -> dict:
    """Train; returns a summary. Writes metrics.csv, training_curve.png, latest.pt (resumable
    training state) and model.pt (the policy checkpoint agents load) under ``config.out``."""
    run = setup(config)
    if resume:
        resume_from_latest(run)
    log = RunLog(run, resume, show_progress)
    run.model.train()
    for segments, idle in batches(run):
        log.step(run, *train_step(run, segments, idle))
        if run.step % config.checkpoint_every == 0:
            save_checkpoints(run)
    log.bar.close()
    save_checkpoints(run)
    summary = {"steps": run.step, "frames": run.frames, "out": str(run.out)}
    if run.world > 1:
        summary["in_sync"] = _check_in_sync(run.core, run.out, run.rank, run.world)
        # Every rank leaves its last collective before any tears the group down: a gloo process whose
        # peer has already closed the connection can abort at exit ("terminate called ...").
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
    if run.rank == 0:
        plot_training_curve(log.path, run.out / "training_curve.png", f"{config.model} ({config.memory_mode})")
        if log.writer is not None:
            log.writer.close()
    return summary


AGENT_FILE = '''"""{name}, trained by con-bench train; loads model.pt beside this file.

con-bench evaluate {directory}/agent.py --env {env_id}
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).with_name("model.pt")
CHECKPOINT_SHA256 = "{sha256}"  # pins the weights: results name this file's hash


def make_agent(spec):
    return make_agent_from_checkpoint(CHECKPOINT, spec, name="{name}", sha256=CHECKPOINT_SHA256)
'''


def write_agent_file(directory: Path, name: str) -> Path:
    checkpoint = directory / "model.pt"
    payload = torch.load(checkpoint, map_location="cpu", weights_only=True)
    text = AGENT_FILE.format(
        name=name,
        directory=directory,
        env_id=payload.get("env_id", "ConMaze-v0"),
        sha256=file_sha256(checkpoint),
    )
    write_bytes_atomic(directory / "agent.py", text.encode())
    return directory / "agent.py"


def _check_in_sync(model: torch.nn.Module, out: Path, rank: int, world: int) -> bool:
    """All processes must end with identical weights; rank 0 records every rank's checksum."""
    flat = torch.cat([p.detach().double().flatten().cpu() for p in model.parameters()])
    checksum = torch.tensor([flat.sum().item(), (flat * torch.arange(len(flat), dtype=torch.float64)).sum().item()])
    gathered = [torch.zeros(2, dtype=torch.float64) for _ in range(world)]
    torch.distributed.all_gather(gathered, checksum.to(torch.float64))
    in_sync = all(torch.equal(g, gathered[0]) for g in gathered)
    if rank == 0:
        (out / "ddp_sync.json").write_text(
            json.dumps({"world": world, "checksums": [g.tolist() for g in gathered], "in_sync": in_sync})
        )
    return in_sync


def plot_training_curve(metrics_csv: Path, png: Path, title: str) -> None:
    plot_training_curves({title: metrics_csv}, png)


def running_mean(values: list[float], window: int) -> list[float]:
    """The mean of each value and the ``window - 1`` before it (fewer at the start)."""
    sums = np.cumsum([0.0, *values])
    return [float(sums[i + 1] - sums[max(0, i + 1 - window)]) / min(i + 1, window) for i in range(len(values))]


def plot_training_curves(runs: dict[str, Path], png: Path, smooth_rows: int = 10) -> None:
    """Loss and label accuracy against training frames, one line per run (label -> its metrics.csv),
    each a running mean over ``smooth_rows`` rows: a batch's rows all start their trajectories together,
    so the raw figures swing with the position in the trajectory (the first steps of a stream are the
    hardest to predict) and hide the trend."""
    from con_bench.evaluation.plots import pyplot, save_figure

    curves = {}
    for label, metrics_csv in runs.items():
        with open(metrics_csv) as f:
            rows = list(csv.DictReader(f))
        if rows:
            curves[label] = rows
    if not curves:
        return
    fig, (loss, accuracy) = pyplot().subplots(1, 2, figsize=(10, 3.6), dpi=110)
    for label, rows in curves.items():
        frames = [int(r["frames"]) for r in rows]
        loss.plot(frames, running_mean([float(r["loss"]) for r in rows], smooth_rows), label=label)
        accuracy.plot(frames, running_mean([float(r["accuracy"]) for r in rows], smooth_rows), label=label)
    frames_axis = f"training frames (running mean of {smooth_rows} log rows)"
    loss.set(xlabel=frames_axis, ylabel="cross-entropy", title="training loss")
    accuracy.set(xlabel=frames_axis, ylabel="label accuracy", title="label accuracy on the training batches")
    for ax in (loss, accuracy):
        ax.grid(alpha=0.3)
        ax.legend()
        # Frame counts printed in full (800000) run into each other under the default ticks.
        ax.xaxis.set_major_formatter(lambda frames, _: f"{frames / 1e6:g}M")
    fig.tight_layout()
    save_figure(fig, png)
