"""How recurrent reference models predict the labels along recorded trajectories, and what acted there.

A DAgger round adds trajectories that a model drove; this shows what such data teach, and whether a
retrained model acts differently on the expert's trajectories than on a model's. For each dataset
(``--data FOLDER[:FEATURES]``, the feature folder when the models read cached features) it prints
the behaviour's and the labels' action mix over the chosen trajectories, then for each checkpoint
(``--model NAME=PATH``, a StateLinFormer or GRU ``model.pt``) run over each whole trajectory from a
fresh memory, fed the recorded previous actions as in training (on frames when no feature folder
is given; the models must see the same kind of input): label accuracy (argmax against the
label), the mean probability of each action, and how often each action is the most likely one.
Writes OUT as JSON when ``--out`` is given.

    python benchmarks/policy_on_data.py \\
        --model shipped=agents/checkpoints/conroom_statelinformer_lite0.pt \\
        --model r2=runs/room-dagger-lite0/round_2/model/model.pt \\
        --data data/room-labelled:data/room-lite0 \\
        --data runs/room-dagger-lite0/round_2/data:runs/room-dagger-lite0/round_2/features \\
        --trajectories 4 [--out runs/policy-on-data.json]

``--trajectories N`` takes N trajectories spread evenly over each dataset (first and last included).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from con_bench.errors import InvalidInput
from con_bench.files import write_json_atomic
from con_bench.models.odometry import poses_along
from con_bench.models.policy import load_model
from con_bench.training.datasets import read_manifest
from con_bench.training.imitation import TrajectoryStore, dataset_sources


def spread(count: int, n: int) -> list[int]:
    """``n`` indices spread evenly over ``range(count)``, the first and the last included."""
    if n >= count:
        return list(range(count))
    return sorted({round(i * (count - 1) / max(1, n - 1)) for i in range(n)})


def action_mix(actions: np.ndarray, num_actions: int) -> list[float]:
    return (np.bincount(actions, minlength=num_actions) / max(1, len(actions))).round(4).tolist()


def dataset_store(spec: str, picks: int, input_size) -> tuple[TrajectoryStore, int]:
    data, _, features = spec.partition(":")
    manifest = read_manifest(data)
    records = [manifest["trajectories"][i] for i in spread(len(manifest["trajectories"]), picks)]
    sources = dataset_sources(Path(data), records, Path(features) if features else None)
    return TrajectoryStore(sources, capacity=1, input_size=input_size), len(sources)


def model_on_trajectory(model: torch.nn.Module, data: dict) -> np.ndarray:
    """(T, actions) probabilities along one whole trajectory, from a fresh memory."""
    previous = torch.from_numpy(data["previous_actions"]).clone()
    previous[previous < 0] = model.encoder.no_action
    images = torch.from_numpy(np.asarray(data["images"]))[None]
    goals = torch.from_numpy(data["goals"].astype(np.int64))[None]
    pose = {}
    if getattr(model.config, "pose_input", False):  # dead-reckoned as the agent does while acting
        pose["poses"] = torch.from_numpy(poses_along(data["previous_actions"], np.asarray(data["images"])))[None]
    with torch.no_grad():
        logits, _ = model(images, goals, previous[None], model.initial_state(1, "cpu"), **pose)
    return torch.softmax(logits[0].float(), -1).numpy()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", action="append", required=True, help="NAME=PATH of a model.pt (repeat)")
    parser.add_argument("--data", action="append", required=True, help="DATA[:FEATURES] folder (repeat)")
    parser.add_argument("--trajectories", type=int, default=4, help="trajectories per dataset")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.trajectories < 1:
        raise InvalidInput(f"--trajectories must be >= 1 (got {args.trajectories})")
    models = {}
    for spec in args.model:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise InvalidInput(f"--model takes NAME=PATH (got {spec!r})")
        model, payload = load_model(path, "cpu")
        if not hasattr(model, "initial_state"):
            raise InvalidInput(f"--model {spec}: a {payload['kind']} model keeps no recurrent state to run this way")
        models[name] = model
    first = next(iter(models.values())).config.encoder
    seen = (first.backbone, first.input_size, first.num_actions)
    for name, model in models.items():
        encoder = model.config.encoder
        if (encoder.backbone, encoder.input_size, encoder.num_actions) != seen:
            raise InvalidInput(f"--model {name} sees frames unlike the first model: give models of one kind of input")
    # A backbone model takes full frames (it downscales them itself) or its cached features; a CNN
    # model takes frames downscaled as the trainer keeps them.
    input_size = None if first.backbone else first.input_size
    report = {"datasets": []}
    for spec in args.data:
        store, n = dataset_store(spec, args.trajectories, input_size)
        behaviour, labels, probabilities = [], [], {name: [] for name in models}
        for i in range(n):  # each trajectory loaded once, for every model
            data = store.get(i)
            behaviour.append(data["behaviour_actions"])
            labels.append(data["label_actions"])
            for name, model in models.items():
                probabilities[name].append(model_on_trajectory(model, data))
        behaviour = np.concatenate(behaviour).astype(np.int64)
        labels = np.concatenate(labels).astype(np.int64)
        entry = {
            "data": spec,
            "trajectories": n,
            "frames": len(labels),
            "behaviour_mix": action_mix(behaviour, first.num_actions),
            "label_mix": action_mix(labels, first.num_actions),
            "models": {},
        }
        print(f"{spec}: {n} trajectories, {len(labels)} frames")
        print(f"  behaviour actions {entry['behaviour_mix']}")
        print(f"  label actions     {entry['label_mix']}")
        for name in models:
            probs = np.concatenate(probabilities[name])
            argmax = probs.argmax(-1)
            figures = {
                "label_accuracy": round(float((argmax == labels).mean()), 4),
                "mean_probability": probs.mean(0, dtype=np.float64).round(4).tolist(),
                "most_likely_mix": action_mix(argmax, probs.shape[1]),
            }
            entry["models"][name] = figures
            print(
                f"  {name}: label accuracy {figures['label_accuracy']:.3f}, mean probabilities "
                f"{figures['mean_probability']}, most likely {figures['most_likely_mix']}"
            )
        report["datasets"].append(entry)
    if args.out:
        write_json_atomic(args.out, report)
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except InvalidInput as error:
        sys.exit(f"error: {error}")
