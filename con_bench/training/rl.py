"""``con-bench train-rl``: stable-baselines3 PPO and recurrent PPO (LSTM) on a con-bench env.

Training streams run on ``train``-split scenes only (every new stream takes the next train seed), in
``con_bench.training.vec_env``'s native vector env. The reward is the env's: +1 when a task's goal is reached,
nothing else. ``step_penalty`` (default 0) subtracts a constant every step, a documented shaping that
pushes towards short paths; the results say which was used. Both policies are SB3's
``MultiInputPolicy`` (a CNN over the image, the goal one-hot, concatenated); recurrent PPO
(sb3-contrib) adds an LSTM, the memory-based RL baseline.

The output folder holds ``latest.zip`` (the model, replaced atomically every ``checkpoint_every``
timesteps and at the end: ``--resume`` continues from it), ``policy.pt`` (the policy alone, without
the optimiser state: what an agent loads, a third of the size), ``metrics.csv`` (one row per rollout:
timesteps, tasks ended, success rate, mean steps of the tasks that ended, wall seconds),
``learning_curve.png``, ``config.json``, ``agent.py`` (an agent file over ``policy.pt``, its hash
pinned, rewritten with every checkpoint) and TensorBoard logs under ``tb/`` where tensorboard is
installed. SB3 trains whole rollouts, so a run ends at ``timesteps`` rounded up to a multiple of
``n_steps * n_envs``; the progress bar counts to that.
"""

from __future__ import annotations

import csv
import io
import itertools
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from con_bench.agent import check_checkpoint_fits, check_checkpoint_sha256
from con_bench.agent.sampling import StreamSampler, stream_seeds
from con_bench.envs.splits import SPLITS
from con_bench.errors import InvalidInput, missing_package
from con_bench.files import (
    FileFormatError,
    check_output_folder,
    claim_output_folder,
    file_sha256,
    holding_output_folder,
    naming,
    read_json,
    save_atomic,
    write_bytes_atomic,
    write_json_atomic,
)
from con_bench.training.vec_env import TaskStatisticsCallback, make_vec_env

ALGORITHMS = ("ppo", "recurrent-ppo")
POLICY_FILE = "policy.pt"
AGENT_FILE = "agent.py"
METRICS_FIELDS = ("timesteps", "tasks", "success_rate", "mean_task_steps", "wall_seconds")


@dataclass(frozen=True)
class RLSettings:
    algo: str
    out_dir: Path
    env_id: str = "ConMaze-v0"
    timesteps: int = 1_000_000
    n_envs: int = 16
    seed: int = 0
    step_penalty: float = 0.0
    stream_steps: int = 5000  # max_steps of a training stream (the official stream length)
    n_steps: int = 128  # rollout length per env between updates
    n_epochs: int = 4  # passes over each rollout
    learning_rate: float = 2.5e-4
    checkpoint_every: int = 50_000
    device: str = "cpu"

    def check(self) -> None:
        if self.algo not in ALGORITHMS:
            raise InvalidInput(f"algo must be one of {ALGORITHMS}, got {self.algo!r}")
        for name in ("timesteps", "n_envs", "stream_steps", "n_steps", "n_epochs", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.step_penalty < 0:
            raise InvalidInput(f"step_penalty must be >= 0, got {self.step_penalty}")


class StepPenalty(VecEnvWrapper):
    """Reward shaping: ``reward - penalty`` on every step (the env's +1 per reached goal stays)."""

    def __init__(self, venv, penalty: float):
        super().__init__(venv)
        self.penalty = float(penalty)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        return observations, rewards - self.penalty, dones, infos


def train_scene_seeds(seed: int, start: int = 0):
    """Every train-split scene once, in an order fixed by ``seed``, then again; from position ``start``."""
    train = SPLITS["train"]
    order = np.random.default_rng(seed).permutation(len(train))
    return itertools.islice(itertools.cycle(int(train[i]) for i in order), start, None)


def scenes_started(settings: RLSettings, timesteps: int) -> int:
    """How many scenes a run's streams had begun by ``timesteps``: the streams step in lockstep and
    are all ``stream_steps`` long, so this is exact. A resumed run starts its streams on the next ones."""
    return settings.n_envs * (1 + (timesteps // settings.n_envs) // settings.stream_steps)


def make_training_env(settings: RLSettings, timesteps_done: int = 0):
    start = scenes_started(settings, timesteps_done) if timesteps_done else 0
    env = make_vec_env(
        settings.env_id,
        settings.n_envs,
        scene_seeds=train_scene_seeds(settings.seed, start),
        max_steps=settings.stream_steps,
    )
    return StepPenalty(env, settings.step_penalty) if settings.step_penalty else env


def _algorithm(algo: str):
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO, "MultiInputPolicy"
    try:
        from sb3_contrib import RecurrentPPO
    except ModuleNotFoundError:
        raise missing_package("recurrent-ppo", "sb3-contrib", "rl") from None
    return RecurrentPPO, "MultiInputLstmPolicy"


class _Progress(TaskStatisticsCallback):
    """Progress bar, per-rollout task metrics (metrics.csv, and SB3's logger) and atomic periodic checkpoints."""

    def __init__(self, out: Path, total: int, checkpoint_every: int, show: bool, settings: RLSettings):
        super().__init__()
        self.out, self.total, self.checkpoint_every, self.show = out, total, checkpoint_every, show
        self.settings = settings
        self.last_checkpoint = 0
        self.started = time.perf_counter()
        rows = read_metrics(out)  # wall time counts on from the run being resumed
        self.wall_before = float(rows[-1]["wall_seconds"]) if rows else 0.0

    def _on_training_start(self) -> None:
        from con_bench.progress import progress_bar

        super()._on_training_start()
        self.bar = progress_bar(
            total=self.total, initial=self.model.num_timesteps, unit="step", desc="train-rl", disable=not self.show
        )
        self.last_checkpoint = self.model.num_timesteps

    def _on_step(self) -> bool:
        super()._on_step()
        self.bar.update(min(self.model.num_timesteps, self.total) - self.bar.n)
        if self.model.num_timesteps - self.last_checkpoint >= self.checkpoint_every:
            save_checkpoint(self.model, self.out, self.settings)
            self.last_checkpoint = self.model.num_timesteps
        return True

    def _on_rollout_end(self) -> None:
        tasks = self.rollout_tasks
        successes, steps = sum(t["success"] for t in tasks), sum(t["l"] for t in tasks)
        row = {
            "timesteps": self.model.num_timesteps,
            "tasks": len(tasks),
            "success_rate": round(successes / len(tasks), 6) if tasks else "",
            "mean_task_steps": round(steps / len(tasks), 3) if tasks else "",
            "wall_seconds": round(self.wall_before + time.perf_counter() - self.started, 3),
        }
        path = self.out / "metrics.csv"
        new = not path.exists()
        with naming(path), open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRICS_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        self.bar.set_postfix(sr=row["success_rate"], tasks=len(tasks))
        super()._on_rollout_end()

    def _on_training_end(self) -> None:
        self.bar.close()


def save_checkpoint(model, out: Path, settings: RLSettings | None = None) -> None:
    """``latest.zip`` (the whole model, to resume from) and ``policy.pt`` (the policy, to act with),
    each replaced atomically; with ``settings``, also the ``agent.py`` that pins this ``policy.pt``."""
    # SB3 adds ".zip" to a path without it; torch names policy.pt's archive after the temporary file
    # minus its last suffix, so the temporary name must end in the random part for stable bytes.
    save_atomic(out / "latest.zip", model.save, suffix=".zip")
    save_atomic(out / POLICY_FILE, model.policy.save, suffix="")
    if settings is not None:
        write_agent_file(out, settings)


RL_AGENT_FILE = '''"""{name}, trained by con-bench train-rl; loads {policy} beside this file.

con-bench evaluate {directory}/{agent} --env {env_id}
"""

from pathlib import Path

from con_bench.training.rl import RLAgent

CHECKPOINT = Path(__file__).with_name("{policy}")
CHECKPOINT_SHA256 = "{sha256}"  # pins the weights: results name this file's hash


def make_agent(spec):
    return RLAgent(CHECKPOINT, "{algo}", "{name}", spec=spec, sha256=CHECKPOINT_SHA256)
'''


def write_agent_file(out: Path, settings: RLSettings) -> Path:
    """``agent.py`` beside the run's ``policy.pt``, as ``con-bench train`` writes one beside its
    ``model.pt``: the same layout, the checkpoint's SHA-256 pinned."""
    text = RL_AGENT_FILE.format(
        name=settings.algo,
        algo=settings.algo,
        directory=out,
        agent=AGENT_FILE,
        policy=POLICY_FILE,
        env_id=settings.env_id,
        sha256=file_sha256(out / POLICY_FILE),
    )
    write_bytes_atomic(out / AGENT_FILE, text.encode())
    return out / AGENT_FILE


def final_timesteps(settings: RLSettings, done: int) -> int:
    """Where a run that has ``done`` timesteps ends: SB3 collects whole rollouts of
    ``n_steps * n_envs`` until it reaches ``settings.timesteps``."""
    rollout = settings.n_steps * settings.n_envs
    return done + max(0, -(-(settings.timesteps - done) // rollout)) * rollout


@holding_output_folder(lambda settings, *args, **kwargs: settings.out_dir)
def train_rl(settings: RLSettings, resume: bool = False, show_progress: bool = True) -> dict:
    """Train (or continue) an RL baseline; returns a summary. Raises ValueError on bad settings."""
    settings.check()
    out = check_output_folder(settings.out_dir)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(settings).items()}
    latest = out / "latest.zip"
    if (out / "config.json").exists():
        previous = read_json(out / "config.json", "train-rl config")
        if not isinstance(previous, dict):
            raise FileFormatError(f"train-rl config {out / 'config.json'} is not a train-rl config (not a JSON object)")
        # A resumed run may train for more timesteps, and its folder may be reached by another path.
        claim_output_folder(out / "config.json", previous, config, "a run", ("timesteps", "out_dir"))
        if not resume:
            raise InvalidInput(f"{out} holds a run already: pass --resume to continue it, or use another --out")
    elif resume:
        raise InvalidInput(f"nothing to resume in {out} (no config.json)")
    algorithm, policy_name = _algorithm(settings.algo)
    try:
        import tensorboard  # noqa: F401

        tensorboard_log = str(out / "tb")
    except ModuleNotFoundError:
        tensorboard_log = None
    # Everything that can refuse the run is checked before anything is written.
    model = load_latest(algorithm, latest, settings, tensorboard_log) if resume and latest.exists() else None
    read_metrics(out)  # a damaged metrics.csv is refused now, not after training
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", config)
    if model is not None:
        env = make_training_env(settings, model.num_timesteps)  # on scenes the run has not met yet
        model.set_env(env)
        drop_metrics_after(out, model.num_timesteps)  # rollouts after the checkpoint are trained again
    else:
        env = make_training_env(settings)
        model = algorithm(
            policy_name,
            env,
            n_steps=settings.n_steps,
            batch_size=min(256, settings.n_steps * settings.n_envs),
            n_epochs=settings.n_epochs,
            learning_rate=settings.learning_rate,
            ent_coef=0.01,
            seed=settings.seed,
            device=settings.device,
            tensorboard_log=tensorboard_log,
            verbose=0,
        )
    remaining = settings.timesteps - model.num_timesteps
    if remaining > 0:
        total = final_timesteps(settings, model.num_timesteps)
        callback = _Progress(out, total, settings.checkpoint_every, show_progress, settings)
        model.learn(remaining, callback=callback, reset_num_timesteps=False)
    save_checkpoint(model, out, settings)
    env.close()
    write_json_atomic(out / "summary.json", run_summary(out, model.num_timesteps))
    curve = plot_learning_curve(out)
    return {
        "timesteps": model.num_timesteps,
        "model": str(latest),
        "policy": str(out / POLICY_FILE),
        "agent": str(out / AGENT_FILE),
        "curve": str(curve) if curve else None,
    }


def load_latest(algorithm, latest: Path, settings: RLSettings, tensorboard_log: str | None):
    """The model of ``latest.zip`` to resume; a damaged one is a FileFormatError naming it."""
    try:
        return algorithm.load(latest, device=settings.device, tensorboard_log=tensorboard_log)
    except Exception as error:  # noqa: BLE001 - zipfile, pickle, torch and SB3 each raise their own
        raise FileFormatError(
            f"checkpoint {latest} is damaged and cannot be resumed ({type(error).__name__}: {error}); "
            f"delete it to train from the start in {latest.parent}, or use another --out"
        ) from None


def read_metrics(out: Path) -> list[dict]:
    """metrics.csv's rows; a file that is not one train-rl wrote is a FileFormatError naming it."""
    path = Path(out) / "metrics.csv"
    if not path.exists():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        for row in rows:
            int(row["timesteps"]), float(row["wall_seconds"])
    except (UnicodeDecodeError, KeyError, TypeError, ValueError, csv.Error):
        raise FileFormatError(
            f"{path} is not a train-rl metrics file (columns {', '.join(METRICS_FIELDS)}); "
            "it is the log of the run in that folder: use another --out, or delete the folder to start over"
        ) from None
    return rows


def drop_metrics_after(out: Path, timesteps: int) -> None:
    rows = read_metrics(out)
    kept = [r for r in rows if int(r["timesteps"]) <= timesteps]
    if len(kept) == len(rows):
        return
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=METRICS_FIELDS)
    writer.writeheader()
    writer.writerows(kept)
    write_bytes_atomic(Path(out) / "metrics.csv", text.getvalue().encode())


def run_summary(out: Path, timesteps: int, final_fraction: float = 0.05) -> dict:
    """What a shipped checkpoint's card says of its run: the settings, timesteps, wall time (summed
    over resumes) and the training-stream success rate and task length over the last
    ``final_fraction`` of the timesteps."""
    from importlib.metadata import PackageNotFoundError, version

    rows = [r for r in read_metrics(out) if int(r["timesteps"]) <= timesteps]
    tail = [r for r in rows if int(r["timesteps"]) > timesteps * (1 - final_fraction) and int(r["tasks"])]
    tasks = sum(int(r["tasks"]) for r in tail)
    final = None
    if tasks:
        final = {
            "from_timestep": int(timesteps * (1 - final_fraction)),
            "tasks": tasks,
            "success_rate": round(sum(float(r["success_rate"]) * int(r["tasks"]) for r in tail) / tasks, 4),
            "mean_task_steps": round(sum(float(r["mean_task_steps"]) * int(r["tasks"]) for r in tail) / tasks, 1),
        }
    packages = {}
    for package in ("stable-baselines3", "sb3-contrib", "torch", "gymnasium"):
        try:
            packages[package] = version(package)
        except PackageNotFoundError:  # recorded as missing
            packages[package] = None
    return {
        "config": read_json(Path(out) / "config.json", "train-rl config"),
        "timesteps": int(timesteps),
        "wall_seconds": float(rows[-1]["wall_seconds"]) if rows else None,
        "training_streams_final": final,
        "packages": packages,
    }


def binned_task_metrics(rows: list[dict], bins: int = 40) -> list[tuple[int, float, float]]:
    """(timesteps at the bin's end, success rate, mean task steps) over ~``bins`` equal stretches of
    the run, each weighted by the tasks that ended in it: a rollout ends only a few tasks, too few to
    plot on its own."""
    rows = [r for r in rows if int(r["tasks"])]
    if not rows:
        return []
    width = max(1, -(-int(rows[-1]["timesteps"]) // bins))  # ceil: no leftover sliver of a bin
    grouped: dict[int, list[dict]] = {}
    for row in rows:
        grouped.setdefault((int(row["timesteps"]) - 1) // width, []).append(row)
    points = []
    for _, group in sorted(grouped.items()):
        tasks = sum(int(r["tasks"]) for r in group)
        success = sum(float(r["success_rate"]) * int(r["tasks"]) for r in group) / tasks
        steps = sum(float(r["mean_task_steps"]) * int(r["tasks"]) for r in group) / tasks
        points.append((int(group[-1]["timesteps"]), success, steps))
    return points


def plot_learning_curves(runs: dict[str, Path], path: Path) -> Path | None:
    """Training-stream success rate and task length against timesteps, one line per run (label: folder)."""
    curves = {label: binned_task_metrics(read_metrics(out)) for label, out in runs.items()}
    if not any(curves.values()):
        return None
    from con_bench.evaluation.plots import pyplot, save_figure

    fig, (sr, length) = pyplot().subplots(1, 2, figsize=(10, 3.6))
    for label, points in curves.items():
        steps, success, task_steps = zip(*points) if points else ((), (), ())
        sr.plot(steps, success, label=label)
        length.plot(steps, task_steps, label=label)
    sr.set(xlabel="timesteps", ylabel="task success rate", ylim=(0, 1), title="training streams")
    length.set(xlabel="timesteps", ylabel="mean steps of the tasks that ended", title="training streams")
    if len(runs) > 1:
        sr.legend()
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_learning_curve(out: Path) -> Path | None:
    return plot_learning_curves({Path(out).name: Path(out)}, Path(out) / "learning_curve.png")


def check_fits(policy, spec, checkpoint) -> None:
    """Refuse, before any step, a checkpoint trained on another env's spaces than ``spec``'s."""
    image = policy.observation_space.spaces.get("image")
    goal = policy.observation_space.spaces.get("goal")
    check_checkpoint_fits(
        checkpoint,
        spec,
        actions=getattr(policy.action_space, "n", -1),
        goals=getattr(goal, "n", -1),
        # SB3 trains on channel-first images (VecTransposeImage) and transposes at inference.
        image_shape=image.shape if image is not None else (),
        image_dtype=image.dtype if image is not None else None,
    )


class RLAgent:
    """An agent (``con-bench evaluate``) over a train-rl checkpoint: actions are sampled from the
    policy, each stream with its own generator seeded from the seed ``reset`` receives; the LSTM of
    recurrent PPO keeps its state for the whole stream (one stream is one episode)."""

    def __init__(self, checkpoint: str | Path, algo: str, name: str, spec=None, sha256: str | None = None):
        if sha256 is not None:
            check_checkpoint_sha256(checkpoint, sha256)
        algorithm, policy_name = _algorithm(algo)
        if Path(checkpoint).suffix == ".zip":  # a whole model (latest.zip)
            self.policy = algorithm.load(checkpoint, device="cpu").policy
        else:  # the policy alone (policy.pt)
            self.policy = algorithm.policy_aliases[policy_name].load(str(checkpoint), device="cpu")
        self.policy.set_training_mode(False)
        if spec is not None:
            check_fits(self.policy, spec, checkpoint)
        self.recurrent = algo == "recurrent-ppo"
        self.name = name
        self.reset()

    def reset(self, seeds: list[int] | None = None) -> None:
        self.sampler = StreamSampler(stream_seeds(seeds=seeds))
        self.lstm_states = None  # zeros for the batch at the first step: a fresh stream's memory

    def act_batch(self, observations: dict, infos: list[dict]) -> np.ndarray:
        import torch

        policy = self.policy
        tensors, _ = policy.obs_to_tensor(observations)
        if self.recurrent and self.lstm_states is None:
            lstm = policy.lstm_actor
            zeros = torch.zeros(lstm.num_layers, len(infos), lstm.hidden_size)
            self.lstm_states = (zeros, zeros.clone())
        with torch.no_grad():
            if self.recurrent:
                starts = torch.zeros(len(infos))  # a stream never restarts: it is one episode
                distribution, self.lstm_states = policy.get_distribution(tensors, self.lstm_states, starts)
            else:
                distribution = policy.get_distribution(tensors)
        return self.sampler.sample(distribution.distribution.probs.cpu()).numpy()

    def forget(self, streams: list[int]) -> None:
        """Wipe the LSTM state of ``streams`` back to a fresh stream's (con_bench.evaluation.forgetting); PPO has
        no memory to wipe. The streams' random draws carry on."""
        if self.lstm_states is None or not len(streams):
            return
        rows = list(streams)
        self.lstm_states = tuple(state.clone() for state in self.lstm_states)
        for state in self.lstm_states:
            state[:, rows] = 0.0

    def act(self, observation: dict, info: dict) -> int:
        batched = {k: np.asarray(v)[None] for k, v in observation.items()}
        return int(self.act_batch(batched, [info])[0])
