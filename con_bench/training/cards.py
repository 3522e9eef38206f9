"""``con-bench card``: ship a trained run as a reference agent, its model card written from the run folder.

From ``RUN`` (a ``con-bench train`` folder, or a ``con-bench dagger`` round's ``model`` folder) it
writes, under ``--agents-dir`` (default ``agents``):

- ``checkpoints/NAME.pt``: the run's ``model.pt``, byte for byte;
- ``checkpoints/NAME.metrics.csv``: the run's ``metrics.csv``, so its learning curve can be redrawn;
- ``checkpoints/NAME.json``: the card, every figure read from the run (model, config, data hash,
  frames, optimizer steps, wall time, the last 100 steps' loss and label accuracy, the pretrained image
  encoder it froze and that encoder's val figures, or the feature cache it trained on and the backbone
  that cache names, the DAgger rounds it came from), with the command that trains it again;
- ``NAME.py``: the agent file, pinning the checkpoint's SHA-256.

Files already there are kept when they are the same bytes and refused otherwise: an agent file's
SHA-256 is in every leaderboard entry made with it, so a card never changes a shipped agent.
"""

from __future__ import annotations

import csv
import json
import textwrap
from dataclasses import fields
from pathlib import Path

import torch

from con_bench.errors import InvalidInput
from con_bench.files import file_sha256, read_json, write_bytes_atomic
from con_bench.training.imitation import TrainConfig

CARD_FORMAT = "con-bench-model-card"
MAX_CHECKPOINT_BYTES = 25 * 2**20  # a reference checkpoint ships in the repository

AGENT_FILE = '''"""{docstring}

    con-bench evaluate {agents_dir}/{name}.py --env {env_id}
"""

from pathlib import Path

from con_bench.models.policy import make_agent_from_checkpoint

CHECKPOINT = Path(__file__).parent / "checkpoints" / "{name}.pt"
# Pins the weights: a results file's agent hash identifies them too.
CHECKPOINT_SHA256 = "{sha256}"


def make_agent(spec):
    return make_agent_from_checkpoint(
        CHECKPOINT,
        spec,
        name="{agent_name}",
        sha256=CHECKPOINT_SHA256,
    )
'''
AGENT_FILE_WIDTH = 100  # the project's linter allows 120 columns; an agent file stays well inside them


def _agent_docstring(title: str, name: str) -> str:
    """The agent file's docstring: the title, then where its card is, each paragraph wrapped."""
    card = (
        f"Checkpoint: checkpoints/{name}.pt; how it was made (data hash, training config, command, wall "
        f"time, curve): checkpoints/{name}.json and checkpoints/{name}.metrics.csv, written by con-bench "
        "card. Evaluate with"
    )
    return "\n\n".join(textwrap.fill(text, AGENT_FILE_WIDTH) for text in (title, card))


class CardError(InvalidInput):
    """A run folder that cannot be carded, or a card that would change a shipped agent; the message says which."""


def last_rows(metrics_csv: Path, steps: int = 100) -> dict:
    """Mean loss and label accuracy (and the map head's accuracy, in a run with the map loss) over the
    rows of the last ``steps`` optimizer steps, and the wall time of all rows."""
    with open(metrics_csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("step")]
    if not rows:
        raise CardError(f"{metrics_csv} holds no rows: the run logged no step")
    last = int(rows[-1]["step"])
    tail = [r for r in rows if int(r["step"]) > last - steps]

    def mean(column: str) -> float:
        return round(sum(float(r[column]) for r in tail) / len(tail), 4)

    figures = {
        "loss": mean("loss"),
        "label_accuracy": mean("accuracy"),
        "wall_seconds": round(float(rows[-1]["elapsed_seconds"]), 1),
    }
    if "map_accuracy" in rows[0]:
        figures["map_accuracy"] = mean("map_accuracy")
    return figures


def train_command(config: dict) -> str:
    """The ``con-bench train`` command line of a run's config: every field that is not the default."""
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    words = ["con-bench train"]
    for name, value in config.items():
        if name not in defaults or value == defaults[name] or name in ("log_every",):
            continue
        flag = "--" + name.replace("_", "-")
        values = value if isinstance(value, list) else [value]
        words.append(f"{flag} {' '.join(str(v) for v in values)}")
    return " ".join(words)


def _image_encoder(config: dict) -> dict | None:
    path = config.get("image_encoder")
    if not path:
        return None
    from con_bench.training.perception import read_encoder_file

    saved = read_encoder_file(path)
    return {
        "file_sha256": file_sha256(path),
        "dataset_manifest_sha256": saved["dataset_manifest_sha256"],
        "val": saved["val"],
    }


def _feature_cache(config: dict, data_manifest_sha256: str | None) -> dict | None:
    """What a run trained on when it read cached features: the cache's manifest hash and the backbone
    (with its weights' SHA-256) that made them, which the acting agent runs on every frame."""
    directory = config.get("features")
    if not directory:
        return None
    manifest_path = Path(directory) / "manifest.json"
    if not manifest_path.is_file():
        raise CardError(
            f"the run trained on the feature cache {directory}, which has no manifest.json here: card the run "
            "where its cache is (the card records the cache's encoder and hash)"
        )
    manifest = read_json(manifest_path, "feature cache manifest")
    if manifest.get("dataset_manifest_sha256") != data_manifest_sha256:
        raise CardError(
            f"the feature cache {directory} was made from another dataset than the run's model.pt names "
            f"(dataset manifest SHA-256 {str(manifest.get('dataset_manifest_sha256'))[:12]}..., the run's "
            f"{str(data_manifest_sha256)[:12]}...): it was re-encoded after training"
        )
    return {
        "manifest_sha256": file_sha256(manifest_path),
        "dataset_manifest_sha256": manifest["dataset_manifest_sha256"],
        "encoder": manifest["encoder"],
    }


def _dagger_rounds(run: Path) -> list | None:
    record = run.parent.parent / "dagger.json"  # a dagger round's model folder is OUT/round_r/model
    if run.name != "model" or not record.is_file():
        return None
    return read_json(record, "DAgger record").get("rounds")


def _place(path: Path, data: bytes) -> None:
    if path.exists():
        if path.read_bytes() != data:
            raise CardError(
                f"{path} exists with other contents: a shipped agent's files are never replaced (its SHA-256 is in "
                "leaderboard entries); choose another --name"
            )
        return
    write_bytes_atomic(path, data)


def write_card(run: str | Path, name: str, agents_dir: str | Path = "agents", title: str = "", notes: str = "") -> dict:
    """Card the run in ``run`` as agent ``name`` under ``agents_dir``; returns the card."""
    run, agents_dir = Path(run), Path(agents_dir)
    if not name.isidentifier():
        raise CardError(f"agent name {name!r} must be a Python identifier (it names agents/{name}.py)")
    for needed in ("model.pt", "metrics.csv"):
        if not (run / needed).is_file():
            raise CardError(f"{run} is not a finished training run: no {needed} (con-bench train writes it)")
    model_bytes = (run / "model.pt").read_bytes()
    if len(model_bytes) > MAX_CHECKPOINT_BYTES:
        raise CardError(
            f"{run / 'model.pt'} is {len(model_bytes) / 2**20:.1f} MiB; a shipped checkpoint is at most "
            f"{MAX_CHECKPOINT_BYTES / 2**20:.0f} MiB"
        )
    payload = torch.load(run / "model.pt", map_location="cpu", weights_only=True)
    train_config = payload.get("train_config")
    if not isinstance(train_config, dict):
        raise CardError(f"{run / 'model.pt'} records no training config: it was not written by con-bench train")
    figures = last_rows(run / "metrics.csv")
    parameters = sum(t.numel() for k, t in payload["state_dict"].items())
    sha256 = file_sha256(run / "model.pt")
    card = {
        "format": CARD_FORMAT,
        "agent_file": f"{agents_dir.as_posix()}/{name}.py",
        "checkpoint_sha256": sha256,
        "checkpoint_bytes": len(model_bytes),
        "kind": payload["kind"],
        "memory_mode": train_config.get("memory_mode"),
        "env_id": payload.get("env_id"),
        "parameters": parameters,  # every tensor of the state dict (a frozen trunk included)
        "model_config": payload["config"],
        "train_config": train_config,
        "frames": payload.get("frames"),
        "optimizer_steps": payload.get("steps"),
        "data_manifest_sha256": payload.get("data_manifest_sha256"),
        "training_wall_seconds": figures["wall_seconds"],
        # What the steps ran on (torch's kernel levels, threads or GPU); None: trained before it was recorded.
        "training_platforms": payload.get("training_platforms"),
        "last_100_steps": {k: v for k, v in figures.items() if k != "wall_seconds"},
        "image_encoder": _image_encoder(train_config),
        "feature_cache": _feature_cache(train_config, payload.get("data_manifest_sha256")),
        "dagger_rounds": _dagger_rounds(run),
        "commands": [train_command(train_config), f"con-bench card {run} --name {name}"],
        "notes": notes,
    }
    card = json.loads(json.dumps(card))  # as the file holds it (tuples become lists)
    checkpoints = agents_dir / "checkpoints"
    checkpoints.mkdir(parents=True, exist_ok=True)
    title = title or f"{payload['kind']} ({train_config.get('memory_mode')}) reference agent for {card['env_id']}."
    agent = AGENT_FILE.format(
        docstring=_agent_docstring(title, name),
        name=name,
        agents_dir=agents_dir.as_posix(),
        env_id=card["env_id"],
        sha256=sha256,
        agent_name=name.replace("_", "-"),
    )
    _place(checkpoints / f"{name}.pt", model_bytes)
    _place(checkpoints / f"{name}.metrics.csv", (run / "metrics.csv").read_bytes())
    _place(agents_dir / f"{name}.py", agent.encode())
    _place(checkpoints / f"{name}.json", (json.dumps(card, indent=1) + "\n").encode())
    return card


__all__ = ["CardError", "last_rows", "train_command", "write_card"]
