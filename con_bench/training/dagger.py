"""``con-bench dagger``: on-policy rounds (DAgger) for the imitation-trained reference models.

A model trained on the expert's trajectories meets, when it acts, states the expert never visited
(its own detours and dead ends) and has no label for them: errors compound. Each DAgger round rolls
out the current model on fresh ``train`` scenes, has the label policy (the exploring expert with
perfect recall, privileged) label every state the model visits, adds that data to what it trained
on, and trains again:

    round 0: train on the base dataset                         -> OUT/round_0/model
    round r: generate OUT/round_r/data, driven by round r-1's agent (new train scenes),
             encode it (when training on features)              -> OUT/round_r/features
             train on the base dataset and rounds 1..r's data  -> OUT/round_r/model

Each round trains afresh with the same recipe (``TrainConfig``) on all the data so far, as DAgger
aggregates. Every stage writes into its own folder with its own resumable command (generate, encode,
train), and a stage that finished writes ``done.json`` there, so the same ``con-bench dagger``
command after a kill skips what is done and resumes the stage in progress. ``OUT/dagger.json`` lists
the rounds finished, for the model card.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import con_bench
from con_bench.errors import InvalidInput
from con_bench.files import (
    check_output_folder,
    claim_output_folder,
    holding_output_folder,
    read_json,
    write_json_atomic,
)
from con_bench.training.datasets import GenerateSettings, check_expert_mix, generate, read_manifest
from con_bench.training.features import EncodeSettings, encode, read_features_manifest
from con_bench.training.imitation import TrainConfig, train

DONE = "done.json"


@dataclass(frozen=True)
class DaggerSettings:
    out_dir: Path
    recipe: TrainConfig  # data and features: the base dataset (and its feature folder); out is set per round
    rounds: int = 2  # DAgger rounds after round 0
    n_envs: int = 100  # trajectories each round records
    traj_len: int = 2000
    workers: int = 1  # generate's processes
    behaviour_batch_size: int = 16  # trajectories a batched model drives at once (GenerateSettings)
    # Ross et al.'s beta_i = p**(i-1), with the base data as their first, all-expert round: round r's
    # rollouts execute the label policy's action with probability expert_mix**r (0: the model's own).
    expert_mix: float = 0.0

    def __post_init__(self):
        numbers = (self.n_envs, self.traj_len, self.workers, self.behaviour_batch_size)
        if self.rounds < 0 or min(numbers) < 1:
            raise InvalidInput(
                f"rounds must be >= 0 and n_envs, traj_len, workers and behaviour_batch_size >= 1 "
                f"(got {self.rounds}, {', '.join(map(str, numbers))})"
            )
        check_expert_mix(self.expert_mix)
        if not isinstance(self.recipe.data, str) or not self.recipe.data:
            raise InvalidInput("the recipe's data must be the one base dataset (DAgger adds the rounds' data to it)")


def _done(folder: Path) -> dict | None:
    path = folder / DONE
    return read_json(path, "stage record") if path.is_file() else None


def _finish(folder: Path, what: dict) -> None:
    write_json_atomic(folder / DONE, what)


def _train_round(recipe: TrainConfig, data: list[str], features: list[str], out: Path, show: bool) -> dict:
    if (done := _done(out)) is not None:
        return done
    config = replace(recipe, data=data, features=features or "", out=str(out))
    summary = train(config, resume=(out / "latest.pt").is_file(), show_progress=show)
    _finish(out, {"data": data, "features": features, **summary})
    return _done(out)


def _generate_round(settings: DaggerSettings, base: dict, r: int, agent: Path, show: bool) -> Path:
    out = settings.out_dir / f"round_{r}" / "data"
    if _done(out) is None:
        # New train scenes each round, after the base dataset's (a record's index is its scene's place in
        # the train split): the model meets scenes it was not trained on.
        offset = max(t["index"] for t in base["trajectories"]) + 1 + (r - 1) * settings.n_envs
        kwargs = base["env_kwargs"]
        generate(
            GenerateSettings(
                base["env_id"],
                out,
                n_envs=settings.n_envs,
                traj_len=settings.traj_len,
                label_policy=base["label_policy"],
                seed_offset=offset,
                workers=settings.workers,
                image_size=tuple(kwargs["image_size"]) if "image_size" in kwargs else None,
                task_max_steps=kwargs.get("task_max_steps"),
                behaviour_agent=agent,
                behaviour_batch_size=settings.behaviour_batch_size,
                expert_mix=round_expert_mix(settings, r),
                # the map loss trains on every dataset's perception targets, the rounds' too
                perception_labels=bool(settings.recipe.map_loss_weight),
            ),
            show_progress=show,
        )
        _finish(out, {"behaviour_agent": str(agent)})
    return out


def round_expert_mix(settings: DaggerSettings, r: int) -> float:
    """The probability that a step of round ``r``'s rollouts executes the label policy's action."""
    return float(settings.expert_mix**r)


def _encode_round(settings: DaggerSettings, data: Path, base_features: Path, r: int, show: bool) -> Path:
    out = settings.out_dir / f"round_{r}" / "features"
    if _done(out) is None:
        described = read_features_manifest(base_features, settings.recipe.data)["encoder"]
        encode(EncodeSettings(data, out, described["backbone"], tuple(described["input_size"])), show_progress=show)
        _finish(out, {"data": str(data)})
    return out


def _lock_folder(settings: DaggerSettings, *args, **kwargs) -> Path:
    return settings.out_dir


@holding_output_folder(_lock_folder)
def dagger(settings: DaggerSettings, show_progress: bool = True) -> dict:
    """Run (or resume) every round; returns the rounds' summaries (also in OUT/dagger.json)."""
    out = check_output_folder(settings.out_dir)
    recipe = settings.recipe
    base = read_manifest(recipe.data)
    base_features = Path(recipe.features) if recipe.features else None
    if base_features is not None:
        read_features_manifest(base_features, recipe.data)  # refused now, not after round 0's training
    header = {
        "format": "con-bench-dagger",
        "recipe": asdict(replace(recipe, out="")),
        "n_envs": settings.n_envs,
        "traj_len": settings.traj_len,
        **({"expert_mix": settings.expert_mix} if settings.expert_mix else {}),  # absent: plain rounds, as before
    }
    log_path = out / "dagger.json"
    if log_path.is_file():
        claim_output_folder(log_path, read_json(log_path, "DAgger log"), header, "DAgger rounds", ("rounds",))
    out.mkdir(parents=True, exist_ok=True)
    rounds = []
    data, features = [str(recipe.data)], [str(base_features)] if base_features else []

    def log() -> None:
        write_json_atomic(log_path, {**header, "con_bench_version": con_bench.__version__, "rounds": rounds})

    summary = _train_round(recipe, data, features, out / "round_0" / "model", show_progress)
    rounds.append({"round": 0, "model": str(out / "round_0" / "model"), "frames": summary["frames"]})
    log()
    for r in range(1, settings.rounds + 1):
        agent = out / f"round_{r - 1}" / "model" / "agent.py"
        round_data = _generate_round(settings, base, r, agent, show_progress)
        data.append(str(round_data))
        if base_features is not None:
            features.append(str(_encode_round(settings, round_data, base_features, r, show_progress)))
        manifest = read_manifest(round_data)
        summary = _train_round(recipe, list(data), list(features), out / f"round_{r}" / "model", show_progress)
        rounds.append(
            {
                "round": r,
                "behaviour_agent": str(agent),
                "data": str(round_data),
                "trajectories": len(manifest["trajectories"]),
                "label_agreement": sum(t["label_agreement"] for t in manifest["trajectories"])
                / max(1, len(manifest["trajectories"])),
                "model": str(out / f"round_{r}" / "model"),
                "frames": summary["frames"],
                **({"expert_mix": round_expert_mix(settings, r)} if settings.expert_mix else {}),
            }
        )
        log()
    return json.loads(log_path.read_text())


__all__ = ["DaggerSettings", "dagger"]
