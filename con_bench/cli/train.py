"""``con-bench train`` and ``con-bench train-rl``: imitation training on a dataset, and the SB3 RL baselines."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from con_bench.cli.common import count, fail
from con_bench.io import FileFormatError, read_json
from con_bench.models import MODEL_KINDS

# RLSettings' defaults, as train-rl's help states them. con_bench.training.rl imports stable-baselines3 and
# torch, which building the parser must not need (con-bench runs without the [rl] extra, and fast), so the
# values are repeated here; tests/test_cli.py checks them against RLSettings.
RL_DEFAULTS = {
    "timesteps": 1_000_000,
    "n_envs": 16,
    "step_penalty": 0.0,
    "stream_steps": 5000,
    "checkpoint_every": 50_000,
}


def add_parser(commands: argparse._SubParsersAction) -> None:
    tr = commands.add_parser("train", help="train StateLinFormer (stateful/stateless) or SPOC on a dataset")
    tr.add_argument("--config", help="JSON file of TrainConfig fields; flags override it")
    tr.add_argument("--data")
    tr.add_argument("--out")
    tr.add_argument("--model", choices=MODEL_KINDS)
    tr.add_argument(
        "--memory-mode",
        choices=("stateful", "stateless"),
        help="stateful: a segment starts from the previous segment's memory; stateless: from zero",
    )
    tr.add_argument("--protocol", dest="old_protocol", choices=("stateful", "stateless"), help=argparse.SUPPRESS)
    tr.add_argument("--preset", choices=("small", "paper"))
    tr.add_argument("--segment-len", type=count, help="steps per training segment (SPOC: window length, at most 100)")
    tr.add_argument("--batch-size", type=count)
    tr.add_argument("--lr", type=float)
    tr.add_argument("--epochs", type=count)
    tr.add_argument("--max-frames", type=int, help="frames budget")
    tr.add_argument(
        "--features", help="a feature folder of --data (con-bench encode): train on its backbone's features"
    )
    tr.add_argument("--seed", type=int)
    tr.add_argument("--checkpoint-every", type=int)
    tr.add_argument("--device", help="cpu, cuda or auto")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/latest.pt")
    tr.set_defaults(run=_train)

    # Flags left out are None, so RLSettings' own defaults apply.
    rl = commands.add_parser("train-rl", help="train an SB3 PPO or recurrent-PPO baseline on train-split scenes")
    rl.add_argument("--algo", required=True, choices=("ppo", "recurrent-ppo"))
    rl.add_argument("--env", dest="env_id", default="ConMaze-v0")
    rl.add_argument("--timesteps", type=int, help=f"total env steps (default {RL_DEFAULTS['timesteps']:,})")
    rl.add_argument("--out", dest="out_dir", required=True)
    rl.add_argument("--n-envs", type=count, help=f"parallel streams (default {RL_DEFAULTS['n_envs']})")
    rl.add_argument("--seed", type=int)
    rl.add_argument(
        "--step-penalty",
        type=float,
        help=f"reward shaping: subtracted every step (default {RL_DEFAULTS['step_penalty']:g})",
    )
    rl.add_argument(
        "--stream-steps", type=int, help=f"steps of a training stream (default {RL_DEFAULTS['stream_steps']})"
    )
    rl.add_argument(
        "--checkpoint-every",
        type=int,
        help=f"timesteps between checkpoints (default {RL_DEFAULTS['checkpoint_every']:,})",
    )
    rl.add_argument("--resume", action="store_true", help="continue from OUT/latest.zip")
    rl.set_defaults(run=_train_rl)


def _train(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.imitation import TrainConfig, train
    except ModuleNotFoundError as error:
        print(f"con-bench train needs PyTorch ({error}): pip install -e '.[models]'", file=sys.stderr)
        return 2

    if args.old_protocol is not None:
        print("con-bench train: --protocol is deprecated; use --memory-mode", file=sys.stderr)
        args.memory_mode = args.memory_mode or args.old_protocol
    # Every TrainConfig field that has a flag; flags left out (None) keep the config file's value or the default.
    given = vars(args)
    flags = {f.name: given[f.name] for f in dataclasses.fields(TrainConfig) if f.name in given}
    try:
        if args.config:
            read_json(args.config, "config file")  # a missing, binary or cut-short file, named
        config = (
            TrainConfig.from_file(args.config, **flags)
            if args.config
            else TrainConfig(**{k: v for k, v in flags.items() if v is not None})
        )
        if config.model == "spoc" and args.memory_mode is None:
            config.memory_mode = "stateless"
        if not config.data or not config.out:
            raise ValueError("--data and --out are required (flags or config file)")
        summary = train(config, resume=args.resume)
    except (FileFormatError, ValueError, FileNotFoundError) as error:
        return fail("train", error)
    if summary.get("in_sync") is False:
        return fail("train", "the processes ended with different weights", 1)
    out = Path(config.out)
    print(
        f"trained {summary['steps']} steps on {summary['frames']} frames; "
        f"policy: {out / 'model.pt'}; agent: {out / 'agent.py'}"
    )
    print(f"metrics: {out / 'metrics.csv'}; curve: {out / 'training_curve.png'}")
    return 0


def _train_rl(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.rl import RLSettings, train_rl
    except ModuleNotFoundError as error:
        print(f"con-bench train-rl needs stable-baselines3 ({error}): pip install -e '.[rl]'", file=sys.stderr)
        return 2
    fields = {f.name for f in dataclasses.fields(RLSettings)}
    given = {k: v for k, v in vars(args).items() if k in fields and v is not None}
    try:
        summary = train_rl(RLSettings(**given), resume=args.resume)
    except ValueError as error:
        return fail("train-rl", error)
    print(
        f"trained {summary['timesteps']} timesteps; model: {summary['model']} (resume from it); "
        f"policy: {summary['policy']}; agent: {summary['agent']}; curve: {summary['curve']}"
    )
    return 0
