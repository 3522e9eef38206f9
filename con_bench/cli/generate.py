"""``con-bench generate``: write an imitation dataset of the experts' cross-episode trajectories;
``con-bench encode``: cache its frames' features from a frozen pretrained backbone."""

from __future__ import annotations

import argparse
from pathlib import Path

from con_bench.cli.common import (
    count,
    default,
    image_size_arg,
    missing_models,
    parallel_arguments,
    stopped,
    workers,
)
from con_bench.parallel.base import Stopped
from con_bench.parallel.local import stop_on_signals


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.training.datasets import (
        FAST_COMPRESS_LEVEL,
        LABEL_POLICIES,
        LEGACY_COMPRESS_LEVEL,
        LEGACY_LEVEL_ENVS,
        GenerateSettings,
    )

    gen = commands.add_parser("generate", help="write an imitation dataset of cross-episode trajectories (train split)")
    gen.add_argument("--env", default="ConMaze-v0")
    gen.add_argument("--n-envs", type=count, required=True, help="trajectories, one per train scene")
    gen.add_argument("--traj-len", type=count, default=default(GenerateSettings, "traj_len"))
    gen.add_argument("--out", required=True)
    gen.add_argument("--label-policy", choices=LABEL_POLICIES, default=default(GenerateSettings, "label_policy"))
    parallel_arguments(gen, "trajectories", GenerateSettings)
    gen.add_argument(
        "--seed-offset", type=int, default=default(GenerateSettings, "seed_offset"), help="skip this many train scenes"
    )
    gen.add_argument("--image-size", type=image_size_arg, help="N or HxW (default: the env's own)")
    gen.add_argument(
        "--compress-level",
        type=int,
        help="deflate level of the shards, 0 (stored) to 9 (smallest); lossless at any level "
        f"(default: {LEGACY_COMPRESS_LEVEL} for {', '.join(LEGACY_LEVEL_ENVS)}, {FAST_COMPRESS_LEVEL} for other envs)",
    )
    gen.add_argument(
        "--behaviour-agent",
        help="DAgger: an agent file (a trained model's agent.py) drives the env instead of the exploring expert; "
        "the label policy labels the states it visits",
    )
    gen.add_argument(
        "--behaviour-batch-size",
        type=count,
        default=default(GenerateSettings, "behaviour_batch_size"),
        help="trajectories a batched behaviour agent drives at once, in lockstep (default %(default)s)",
    )
    gen.add_argument(
        "--expert-mix",
        type=float,
        default=default(GenerateSettings, "expert_mix"),
        help="DAgger's beta: with a behaviour agent, step the env with the label policy's action instead of the "
        "agent's with this probability (the agent is told the action executed; default %(default)s)",
    )
    gen.add_argument(
        "--perception-labels",
        action="store_true",
        help="also record each frame's dense perception targets (goals in view, their steps and first action, "
        "forward blocked), for con-bench pretrain-encoder",
    )
    gen.add_argument(
        "--episodic-labels",
        action="store_true",
        help="also record the label of the explorer wiped at every task start (where it differs, the label needs "
        "memory: train --memory-label-weight)",
    )
    gen.set_defaults(run=_generate)

    enc = commands.add_parser(
        "encode", help="cache a dataset's frame features from a frozen pretrained image encoder (train --features)"
    )
    enc.add_argument("--data", required=True, help="the dataset folder (con-bench generate)")
    enc.add_argument("--out", required=True, help="the feature folder (resumable: run again to finish it)")
    enc.add_argument("--backbone", default="efficientnet-lite0", help="the frozen image encoder")
    enc.add_argument(
        "--input-size",
        type=image_size_arg,
        help="HxW the backbone sees (default: the reference models' input for these frames: 128x73 for ConRoom)",
    )
    enc.add_argument("--device", default="cpu", help="cpu or cuda")
    enc.set_defaults(run=_encode)


def _generate(args: argparse.Namespace) -> int:
    from con_bench.training.datasets import GenerateSettings, generate

    settings = GenerateSettings(
        env_id=args.env,
        out_dir=Path(args.out),
        n_envs=args.n_envs,
        traj_len=args.traj_len,
        label_policy=args.label_policy,
        seed_offset=args.seed_offset,
        workers=workers(args, GenerateSettings),
        image_size=args.image_size,
        backend=args.backend,
        ray_address=args.ray_address,
        compress_level=args.compress_level,
        behaviour_agent=Path(args.behaviour_agent) if args.behaviour_agent else None,
        behaviour_batch_size=args.behaviour_batch_size,
        expert_mix=args.expert_mix,
        perception_labels=args.perception_labels,
        episodic_labels=args.episodic_labels,
    )
    try:
        with stop_on_signals():
            manifest = generate(settings)
    except Stopped as stop:
        return stopped("generate", stop, f"the finished trajectories are kept in {args.out}")
    records = manifest["trajectories"]
    frames = sum(r["length"] for r in records)
    tasks = sum(r["tasks"] for r in records)
    size = sum((Path(args.out) / r["file"]).stat().st_size for r in records)
    print(
        f"{len(records)} trajectories, {frames} frames, "
        f"{tasks} tasks ({sum(r['successes'] for r in records)} reached), "
        f"label policy {manifest['label_policy']}, {size / 2**20:.1f} MiB in {args.out}"
    )
    if args.behaviour_agent and records:
        mixed = f" (the label policy's own with probability {args.expert_mix:g})" if args.expert_mix else ""
        agreement = sum(r["label_agreement"] for r in records) / len(records)
        print(f"the actions executed{mixed} agree with the labels on {agreement:.3f} of the steps")
    return 0


def _encode(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.features import EncodeSettings, encode
    except ModuleNotFoundError as error:
        return missing_models("encode", error, "PyTorch and the encoder's weights")
    size = args.input_size
    try:
        settings = EncodeSettings(
            Path(args.data), Path(args.out), args.backbone, (size, size) if isinstance(size, int) else size, args.device
        )
        with stop_on_signals():
            manifest = encode(settings)
    except Stopped as stop:
        return stopped("encode", stop, f"the encoded trajectories are kept in {args.out}")
    shards = manifest["shards"]
    frames, distinct = sum(r["frames"] for r in shards), sum(r["distinct_frames"] for r in shards)
    size_mib = sum((Path(args.out) / r["file"]).stat().st_size for r in shards) / 2**20
    encoder = manifest["encoder"]
    print(
        f"{len(shards)} trajectories, {frames} frames ({distinct} distinct) encoded by {encoder['backbone']} at "
        f"{encoder['input_size'][0]}x{encoder['input_size'][1]} into {encoder['dim']} features each, "
        f"{size_mib:.1f} MiB in {args.out}; train on them with con-bench train --data {args.data} --features {args.out}"
    )
    return 0
