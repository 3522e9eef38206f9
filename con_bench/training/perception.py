"""``con-bench pretrain-encoder``: an image encoder pretrained on the simulator's own dense labels.

The reference models' CNN learns to see from the imitation loss alone, one action label per frame,
and on ConRoom it barely does. Here the same CNN is trained first, on single frames, to predict what
the env's ground truth says they show (``con_bench.envs.perception``): which goal categories are in
view and, for those in view, the first action of a shortest path to them (a bearing) and the steps to
reach them (a distance), and whether a forward move is blocked. Its convolutional trunk is then
frozen in the sequence model (``train --image-encoder``), which trains only the projection above it.

Frames come from a dataset made with ``con-bench generate --perception-labels``: every
``frame_stride``-th frame of each trajectory, at most ``max_frames`` in all, downscaled as the model
downscales them and kept as uint8 (the rounding, at most half a grey level, is the only difference from
what the frozen trunk sees later). The last ``val_trajectories`` trajectories (other scenes) are held
out; their figures are logged and written into the encoder file.

A run folder holds ``config.json``, ``metrics.csv`` (train loss, val figures), ``latest.pt`` (resumable:
the same command takes the run up where it stopped) and, when done, ``encoder.pt``: the CNN's
``EncoderConfig``, its state dict and its val figures, which ``train --image-encoder`` loads.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from con_bench.envs.perception import PERCEPTION_TARGETS
from con_bench.errors import InvalidInput
from con_bench.files import check_output_folder, holding_output_folder, read_json, write_bytes_atomic, write_json_atomic
from con_bench.models.encoders import EncoderConfig, ImageEncoder, encoder_for, encoder_from_dict
from con_bench.models.frames import prepare_images
from con_bench.training.datasets import (
    DatasetError,
    frame_shape,
    has_perception_labels,
    load_trajectory,
    manifest_sha256,
    read_manifest,
)

ENCODER_FILE_FORMAT = "con-bench-perception-encoder"
MAX_VISIBLE_WEIGHT = 20.0


@dataclass(frozen=True)
class PretrainConfig:
    data: str
    out: str
    channels: tuple[int, ...] = EncoderConfig.channels  # the reference models' CNN ("small" presets)
    patch: int = EncoderConfig.patch
    feature_dim: int = 256  # the pretraining projection's width (the sequence model trains its own)
    steps: int = 3000
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 0.01
    frame_stride: int = 4  # neighbouring frames look alike: every k-th frame of each trajectory
    max_frames: int = 100_000
    val_trajectories: int = 2
    log_every: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("patch", "feature_dim", "steps", "batch_size", "frame_stride", "max_frames", "log_every"):
            if type(getattr(self, name)) is not int or getattr(self, name) < 1:
                raise InvalidInput(f"pretrain {name} must be an integer >= 1, got {getattr(self, name)!r}")
        if type(self.val_trajectories) is not int or self.val_trajectories < 1:
            raise InvalidInput(f"pretrain val_trajectories must be an integer >= 1, got {self.val_trajectories!r}")
        if not self.lr > 0:
            raise InvalidInput(f"pretrain lr must be > 0, got {self.lr!r}")
        if not self.channels or any(type(c) is not int or c < 1 for c in self.channels):
            raise InvalidInput(f"pretrain channels must be positive integers, got {self.channels!r}")
        if not self.data or not self.out:
            raise InvalidInput("pretrain needs a dataset folder (data) and a run folder (out)")


class PerceptionModel(nn.Module):
    """The CNN with one head per target: goals in view (G logits), first action per goal (G x A
    logits), log steps per goal (G), forward blocked (1)."""

    def __init__(self, encoder: EncoderConfig, feature_dim: int):
        super().__init__()
        self.image = ImageEncoder(encoder, feature_dim)
        goals, actions = encoder.num_goals, encoder.num_actions
        self.goals, self.actions = goals, actions
        self.heads = nn.Linear(feature_dim, goals + goals * actions + goals + 1)

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        out = self.heads(F.relu(self.image(images)))
        g, a = self.goals, self.actions
        return {
            "visible": out[:, :g],
            "action": out[:, g : g + g * a].reshape(-1, g, a),
            "log_steps": out[:, g + g * a : g + g * a + g],
            "blocked": out[:, -1],
        }


def losses(
    predicted: dict[str, torch.Tensor], target: dict[str, torch.Tensor], visible_weight: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """Each target's loss; action and steps only where the goal is in view (and has a path).
    ``visible_weight``: (G,) weight of a goal's in-view frames (each goal is in view in few frames)."""
    visible = target["goal_visible"]
    out = {
        "visible": F.binary_cross_entropy_with_logits(predicted["visible"], visible.float(), pos_weight=visible_weight),
        "blocked": F.binary_cross_entropy_with_logits(predicted["blocked"], target["forward_blocked"].float()),
    }
    seen = visible & (target["goal_action"] >= 0) & (target["goal_steps"] >= 0)
    if seen.any():
        out["action"] = F.cross_entropy(predicted["action"][seen], target["goal_action"][seen].long())
        steps = torch.log1p(target["goal_steps"][seen].float())
        out["steps"] = F.smooth_l1_loss(predicted["log_steps"][seen], steps)
    else:
        zero = predicted["visible"].sum() * 0
        out["action"] = out["steps"] = zero
    return out


@torch.no_grad()
def figures(model: PerceptionModel, images: np.ndarray, targets: dict[str, np.ndarray], batch: int = 512) -> dict:
    """Held-out figures: balanced accuracy of "in view", action accuracy and steps error (in steps,
    median absolute) where in view, accuracy of "blocked"; the same against a constant guess, for scale."""
    model.eval()
    outs = [model(torch.from_numpy(images[i : i + batch])) for i in range(0, len(images), batch)]
    model.train()
    visible_logit = torch.cat([o["visible"] for o in outs]).numpy()
    action = torch.cat([o["action"] for o in outs]).argmax(-1).numpy()
    steps = np.expm1(torch.cat([o["log_steps"] for o in outs]).numpy())
    blocked = torch.cat([o["blocked"] for o in outs]).numpy() > 0
    visible = targets["goal_visible"]
    said = visible_logit > 0
    recall = float((said & visible).sum() / max(1, visible.sum()))
    specificity = float((~said & ~visible).sum() / max(1, (~visible).sum()))
    seen = visible & (targets["goal_action"] >= 0)
    true_action = targets["goal_action"][seen]
    majority = np.bincount(true_action).argmax() if len(true_action) else 0
    return {
        "frames": int(len(images)),
        "visible_share": float(visible.mean()),
        "visible_balanced_accuracy": (recall + specificity) / 2,
        "action_accuracy": float((action[seen] == true_action).mean()) if seen.any() else float("nan"),
        "action_majority_accuracy": float((true_action == majority).mean()) if seen.any() else float("nan"),
        "steps_median_abs_error": float(np.median(np.abs(steps[seen] - targets["goal_steps"][seen])))
        if seen.any()
        else float("nan"),
        "blocked_accuracy": float((blocked == targets["forward_blocked"]).mean()),
        "blocked_majority_accuracy": float(
            max(targets["forward_blocked"].mean(), 1 - targets["forward_blocked"].mean())
        ),
    }


def load_frames(directory: Path, manifest: dict, records: list[dict], encoder: EncoderConfig, config: PretrainConfig):
    """Every ``frame_stride``-th frame of ``records``' trajectories (at most ``max_frames``), downscaled
    and rounded to uint8, with their targets."""
    budget = config.max_frames
    images, targets = [], {name: [] for name in PERCEPTION_TARGETS}

    def prepare(chunk: np.ndarray) -> np.ndarray:
        small = prepare_images(torch.from_numpy(chunk), encoder.input_size).numpy()
        return np.rint(small * 255).astype(np.uint8)

    for record in records:
        if budget <= 0:
            break
        data = load_trajectory(directory, record, ("images", *PERCEPTION_TARGETS), prepare_images=prepare)
        keep = np.arange(0, len(data["images"]), config.frame_stride)[:budget]
        budget -= len(keep)
        images.append(data["images"][keep])
        for name in PERCEPTION_TARGETS:
            targets[name].append(data[name][keep])
    return np.concatenate(images), {name: np.concatenate(parts) for name, parts in targets.items()}


def _encoder_config(manifest: dict, data: Path, config: PretrainConfig) -> EncoderConfig:
    import gymnasium as gym

    import con_bench  # noqa: F401  (registers the envs)

    env = gym.make(manifest["env_id"], **manifest["env_kwargs"])
    encoder = encoder_for(
        frame_shape(data, manifest["trajectories"][0]), env.observation_space["goal"].n, env.action_space.n
    )
    env.close()
    return EncoderConfig(**{**asdict(encoder), "channels": tuple(config.channels), "patch": config.patch})


@holding_output_folder(lambda config, *args, **kwargs: Path(config.out))
def pretrain(config: PretrainConfig, show_progress: bool = True) -> dict:
    """Train (or resume) the run in ``config.out``; returns the encoder file's figures."""
    from con_bench.progress import progress_bar

    data, out = Path(config.data), check_output_folder(Path(config.out))
    manifest = read_manifest(data)
    if not has_perception_labels(manifest):
        raise DatasetError(
            f"dataset {data} holds no perception targets: make it with con-bench generate --perception-labels"
        )
    records = manifest["trajectories"]
    if len(records) <= config.val_trajectories:
        raise InvalidInput(
            f"dataset {data} has {len(records)} trajectories; pretraining holds out {config.val_trajectories} "
            "for val and needs at least one more"
        )
    saved_config = {
        **asdict(config),
        "channels": list(config.channels),
        "dataset_manifest_sha256": manifest_sha256(data),
    }
    _claim(out, saved_config)

    torch.manual_seed(config.seed)
    encoder = _encoder_config(manifest, data, config)
    model = PerceptionModel(encoder, config.feature_dim)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    train_images, train_targets = load_frames(data, manifest, records[: -config.val_trajectories], encoder, config)
    val_images, val_targets = load_frames(data, manifest, records[-config.val_trajectories :], encoder, config)
    # In-view frames weigh as much as the rest for each goal (capped: a goal almost never seen stays rare).
    share = train_targets["goal_visible"].mean(axis=0)
    visible_weight = torch.from_numpy(np.clip((1 - share) / np.maximum(share, 1e-6), 1.0, MAX_VISIBLE_WEIGHT)).float()
    rng = np.random.default_rng(config.seed)
    latest = out / "latest.pt"
    step, rows = _resume(latest, model, optimizer, rng)
    bar = progress_bar(
        total=config.steps, initial=step, desc="pretrain-encoder", unit="step", disable=not show_progress
    )
    started, running = time.monotonic() - (rows[-1]["seconds"] if rows else 0.0), []  # seconds add up over resumes
    while step < config.steps:
        pick = rng.integers(0, len(train_images), config.batch_size)
        target = {name: torch.from_numpy(train_targets[name][pick]) for name in PERCEPTION_TARGETS}
        images = torch.from_numpy(train_images[pick]).float() / 255.0
        parts = losses(model(images), target, visible_weight)
        loss = sum(parts.values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        for group in optimizer.param_groups:  # cosine decay, a function of the step alone (resumes exactly)
            group["lr"] = config.lr * 0.5 * (1 + np.cos(np.pi * step / config.steps))
        optimizer.step()
        step += 1
        running.append({k: float(v.detach()) for k, v in parts.items()})
        bar.update(1)
        if step % config.log_every == 0 or step == config.steps:
            row = {"step": step, **{f"train_{k}": float(np.mean([r[k] for r in running])) for k in running[0]}}
            row.update({f"val_{k}": v for k, v in figures(model, val_images, val_targets).items()})
            row["seconds"] = round(time.monotonic() - started, 1)
            rows.append(row)
            running = []
            bar.set_postfix(
                visible=f"{row['val_visible_balanced_accuracy']:.3f}", action=f"{row['val_action_accuracy']:.3f}"
            )
            _save(latest, model, optimizer, rng, step, rows)
            _write_metrics(out / "metrics.csv", rows)
    bar.close()
    result = rows[-1] if rows else {}
    encoder_file = {
        "format": ENCODER_FILE_FORMAT,
        "encoder": asdict(encoder),
        "image_encoder": model.image.state_dict(),
        "dataset_manifest_sha256": saved_config["dataset_manifest_sha256"],
        "env_id": manifest["env_id"],
        "val": {k[4:]: v for k, v in result.items() if k.startswith("val_")},
    }
    _write_torch(out / "encoder.pt", encoder_file)
    return encoder_file["val"]


def _claim(out: Path, saved_config: dict) -> None:
    """Start the run folder, or check that it holds this run (the same settings and data)."""
    out.mkdir(parents=True, exist_ok=True)
    if (out / "config.json").exists():
        before = read_json(out / "config.json", "pretrain config", ValueError)
        if {k: v for k, v in before.items() if k != "out"} != {k: v for k, v in saved_config.items() if k != "out"}:
            raise InvalidInput(f"{out} holds a pretraining run of other settings or data; use another --out")
    write_json_atomic(out / "config.json", saved_config)


def _resume(latest: Path, model, optimizer, rng) -> tuple[int, list]:
    """Take up ``latest.pt`` when there is one: (step, metrics rows so far); (0, []) otherwise."""
    if not latest.exists():
        return 0, []
    try:
        saved = torch.load(latest, map_location="cpu", weights_only=False)
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(saved["torch_rng"])
        return saved["step"], saved["rows"]
    except Exception as error:  # a cut-short or foreign file: torch raises many kinds
        raise InvalidInput(f"{latest} is damaged ({error}); delete it to start the run over") from None


def _save(path: Path, model, optimizer, rng, step: int, rows: list) -> None:
    _write_torch(
        path,
        {
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "step": step,
            "rows": rows,
        },
    )


def _write_torch(path: Path, data: dict) -> None:
    buffer = io.BytesIO()
    torch.save(data, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def _write_metrics(path: Path, rows: list[dict]) -> None:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[-1]))
    writer.writeheader()
    writer.writerows(rows)
    write_bytes_atomic(path, text.getvalue().encode())


def read_encoder_file(path: str | Path) -> dict:
    """A ``pretrain-encoder`` result (``encoder.pt``), checked: a ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f"image encoder file {path} does not exist (con-bench pretrain-encoder writes encoder.pt)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many kinds for a file that is not its own
        raise InvalidInput(f"image encoder file {path} is unreadable ({error})") from None
    if not isinstance(data, dict) or data.get("format") != ENCODER_FILE_FORMAT:
        raise InvalidInput(
            f"{path} is not a con-bench pretrained image encoder (con-bench pretrain-encoder's encoder.pt)"
        )
    data["encoder"] = encoder_from_dict(data["encoder"])
    return data
