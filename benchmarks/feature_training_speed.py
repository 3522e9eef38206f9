"""Labelled frames per second of the imitation trainer on pixels (the CNN trained from zero, frames
decoded and downscaled as the trainer does) and on cached backbone features (con-bench encode), the
same sequence model, batch and segments, side by side in one run.

    python benchmarks/feature_training_speed.py --data data/room --features data/room-features
    python benchmarks/feature_training_speed.py --env ConRoom-v0     # makes a small dataset and its features first

Each trainer runs ``--steps`` optimizer steps after ``--warmup`` untimed ones, in ``--rounds``
interleaved rounds (the machine is noisy: the medians and their ratio are what to read). Counted
frames are labelled steps, padding excluded, as the trainer's own frames/s. Loading a trajectory into
the trainer's cache is part of the cost it measures (pixels: inflate and downscale; features: read).
Nothing else should run meanwhile.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from con_bench.training.datasets import GenerateSettings, generate
from con_bench.training.features import EncodeSettings, encode
from con_bench.training.imitation import TrainConfig, batches, setup, train_step


def frames_per_second(config: TrainConfig, warmup: int, steps: int) -> float:
    run = setup(config)
    run.model.train()
    plan = batches(run)
    for _ in range(warmup):
        train_step(run, *next(plan))
    frames, start = run.frames, time.perf_counter()
    for _ in range(steps):
        train_step(run, *next(plan))
    return (run.frames - frames) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", help="a dataset folder (default: a small one made for --env)")
    parser.add_argument("--features", help="its feature folder (default: made by con-bench encode's code)")
    parser.add_argument("--env", default="ConRoom-v0", help="the env of the dataset made when --data is not given")
    parser.add_argument("--model", default="statelinformer")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--segment-len", type=int, default=64)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--steps", type=int, default=14)  # each row crosses two 400-step trajectories
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="feature-speed-"))
    data = Path(args.data) if args.data else work / "data"
    if not args.data:
        # Twice the trainer's cache (batch + 2 trajectories), as a real dataset (hundreds) is far larger than
        # it: rows move on to trajectories not in the cache, and each such read is a load (pixels: inflate
        # and downscale; features: read), at the rate a real run meets them.
        trajectories = 2 * (args.batch_size + 2)
        print(f"generating {trajectories} trajectories of {args.env} into {data} ...")
        generate(GenerateSettings(args.env, data, n_envs=trajectories, traj_len=400, workers=2), show_progress=False)
    features = Path(args.features) if args.features else work / "features"
    if not args.features:
        print(f"encoding them into {features} ...")
        encode(EncodeSettings(data, features), show_progress=False)

    common = dict(
        data=str(data),
        model=args.model,
        memory_mode="stateless" if args.model == "spoc" else "stateful",
        batch_size=args.batch_size,
        segment_len=args.segment_len,
        epochs=1000,
    )
    trainers = {
        "pixels, CNN from zero (baseline)": TrainConfig(**common, out=str(work / "pixels")),
        "cached EfficientNet-Lite0 features": TrainConfig(
            **common, out=str(work / "features-run"), features=str(features)
        ),
    }
    results: dict[str, list[float]] = {name: [] for name in trainers}
    for _ in range(args.rounds):
        for name, config in trainers.items():
            results[name].append(frames_per_second(config, args.warmup, args.steps))
    baseline = statistics.median(results["pixels, CNN from zero (baseline)"])
    print(f"torch threads {torch.get_num_threads()}; {args.model}, batch {args.batch_size} x {args.segment_len} steps")
    print(f"{'trainer':36s} {'labelled frames/s (median)':>27s} {'rounds':>24s} {'vs baseline':>12s}")
    for name, runs in results.items():
        median = statistics.median(runs)
        rounds = ", ".join(f"{r:.0f}" for r in runs)
        print(f"{name:36s} {median:27.0f} {rounds:>24s} {median / baseline:11.1f}x")


if __name__ == "__main__":
    main()
