"""``con-bench train`` and ``con-bench train-rl``: imitation training on a dataset, and the SB3 RL baselines."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from con_bench.cli.common import count, fail, missing_models, stopped
from con_bench.errors import InvalidInput
from con_bench.files import read_json
from con_bench.models import MODEL_KINDS
from con_bench.parallel.base import Stopped
from con_bench.parallel.local import stop_on_signals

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
    _recipe_arguments(tr)
    tr.add_argument("--resume", action="store_true", help="continue from OUT/latest.pt")
    tr.set_defaults(run=_train)

    _add_dagger(commands)

    pe = commands.add_parser(
        "pretrain-encoder",
        help="pretrain the models' CNN on a dataset's perception targets (generate --perception-labels)",
    )
    pe.add_argument("--data", required=True, help="a dataset made with con-bench generate --perception-labels")
    pe.add_argument(
        "--out", required=True, help="the run folder (resumable: run again to finish it); writes encoder.pt"
    )
    # Defaults: PretrainConfig's (stated here without importing torch; tests/test_perception.py checks them).
    for flag, kind, text in (
        ("--steps", count, "optimizer steps (default 3000)"),
        ("--batch-size", count, "frames per step (default 128)"),
        ("--lr", float, "peak learning rate, cosine-decayed (default 1e-3)"),
        ("--frame-stride", count, "every k-th frame of each trajectory (default 4)"),
        ("--max-frames", count, "at most this many training frames (default 100000)"),
        ("--val-trajectories", count, "the dataset's last trajectories held out for val (default 2)"),
        ("--seed", int, "(default 0)"),
    ):
        pe.add_argument(flag, type=kind, help=text)
    pe.set_defaults(run=_pretrain_encoder)

    sw = commands.add_parser("sweep", help="train several recipes and score each on the val split, in one table")
    sw.add_argument("spec", help="the sweep file: JSON with base, runs and val (docs/models.md#sweeps-on-val)")
    sw.add_argument("--out", required=True, help="the sweep folder (resumable: run again to finish it)")
    sw.set_defaults(run=_sweep)

    cd = commands.add_parser(
        "card", help="ship a trained run as a reference agent: checkpoint, curve, model card, agent file"
    )
    cd.add_argument(
        "run_dir", metavar="RUN", help="the run folder (con-bench train --out, or a dagger round's model folder)"
    )
    cd.add_argument("--name", required=True, help="the agent's name: writes AGENTS_DIR/NAME.py and checkpoints/NAME.*")
    cd.add_argument("--agents-dir", default="agents", help="where the agent file goes (default agents)")
    cd.add_argument("--title", default="", help="the agent file's first line (default: model, memory mode, env)")
    cd.add_argument("--notes", default="", help="what the card should say that the run folder does not")
    cd.set_defaults(run=_card)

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


def _add_dagger(commands: argparse._SubParsersAction) -> None:
    dg = commands.add_parser(
        "dagger", help="on-policy rounds: roll out the model on new train scenes, label its visits, retrain on all"
    )
    _recipe_arguments(dg)
    for flag, kind, value, text in (
        ("--rounds", int, 2, "DAgger rounds after round 0"),
        ("--n-envs", count, 100, "trajectories each round records"),
        ("--traj-len", count, 2000, "their length"),
        ("--workers", count, 1, "generate's processes"),
        ("--behaviour-batch-size", count, 16, "trajectories a batched model drives at once in a round's rollouts"),
        (
            "--expert-mix",
            float,
            0.0,
            "DAgger's beta decay p: round r's rollouts step the env with the label policy's action with "
            "probability p**r, the model's otherwise (0: the model's own throughout)",
        ),
    ):
        dg.add_argument(flag, type=kind, default=value, help=f"{text} (default {value})")
    dg.set_defaults(run=_dagger)


def _recipe_arguments(tr: argparse.ArgumentParser) -> None:
    """The TrainConfig flags train and dagger share; one left out is None: the config file's value or the default."""
    tr.add_argument("--config", help="JSON file of TrainConfig fields; flags override it")
    tr.add_argument("--data", nargs="+", help="the dataset folder (train: several, e.g. DAgger rounds', in one run)")
    tr.add_argument("--out")
    tr.add_argument("--model", choices=MODEL_KINDS)
    tr.add_argument(
        "--memory-mode",
        choices=("stateful", "stateless"),
        help="stateful: a segment starts from the previous segment's memory; stateless: from zero",
    )
    tr.add_argument(
        "--preset", choices=("small", "medium", "paper"), help="the model's size (medium: StateLinFormer only)"
    )
    tr.add_argument("--segment-len", type=count, help="steps per training segment (SPOC: window length, at most 100)")
    tr.add_argument("--batch-size", type=count)
    tr.add_argument("--lr", type=float)
    tr.add_argument("--epochs", type=count)
    tr.add_argument("--max-frames", type=int, help="frames budget")
    tr.add_argument(
        "--features",
        nargs="+",
        help="the feature folder of each --data folder (con-bench encode): train on its backbone's features",
    )
    tr.add_argument(
        "--image-encoder",
        help="a pretrained image encoder (pretrain-encoder's encoder.pt): the CNN trunk starts from it, frozen",
    )
    tr.add_argument(
        "--task-start-weight", type=float, help="loss weight of each task's first --task-start-steps steps (1.0)"
    )
    tr.add_argument(
        "--memory-label-weight",
        type=float,
        help="loss weight of steps whose label the explorer wiped at each task start misses "
        "(generate --episodic-labels)",
    )
    tr.add_argument(
        "--map-loss-weight",
        type=float,
        help="weight of the map loss: a second head on the memory predicts, for every goal seen so far, the first "
        "action towards it (generate --perception-labels; StateLinFormer; default 0: none)",
    )
    tr.add_argument(
        "--no-previous-action",
        dest="previous_action_input",
        action="store_const",
        const=False,
        help="do not feed the model its previous action (StateLinFormer), so it cannot learn to repeat its last move",
    )
    tr.add_argument(
        "--episodic-labels",
        dest="episodic_labels",
        action="store_const",
        const=True,
        help="imitate the episodic explorer (wiped at every task start; generate --episodic-labels) instead of the "
        "dataset's labels",
    )
    tr.add_argument(
        "--pose-input",
        dest="pose_input",
        action="store_const",
        const=True,
        help="feed the model its dead-reckoned pose: the cell offset and heading since the stream began, from its "
        "own actions and whether a forward move changed the view (StateLinFormer, ConMaze, pixels)",
    )
    tr.add_argument("--task-start-steps", type=int, help="how many first steps of a task --task-start-weight weighs")
    tr.add_argument("--seed", type=int)
    tr.add_argument("--checkpoint-every", type=int)
    tr.add_argument("--device", help="cpu, cuda or auto")


def _recipe(args: argparse.Namespace):
    """The TrainConfig the flags and --config name."""
    from con_bench.training.imitation import TrainConfig

    # Every TrainConfig field that has a flag; flags left out (None) keep the config file's value or the default.
    given = vars(args)
    flags = {f.name: given[f.name] for f in dataclasses.fields(TrainConfig) if f.name in given}
    for name in ("data", "features"):  # one folder is a string, as a config file and older runs hold it
        if isinstance(flags.get(name), list) and len(flags[name]) == 1:
            flags[name] = flags[name][0]
    if args.config:
        read_json(args.config, "config file")  # a missing, binary or cut-short file, named
    config = (
        TrainConfig.from_file(args.config, **flags)
        if args.config
        else TrainConfig(**{k: v for k, v in flags.items() if v is not None})
    )
    if not config.data or not config.out:
        raise InvalidInput("--data and --out are required (flags or config file)")
    return config


def _pretrain_encoder(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.perception import PretrainConfig, pretrain
    except ModuleNotFoundError as error:
        return missing_models("pretrain-encoder", error)
    names = ("steps", "batch_size", "lr", "frame_stride", "max_frames", "val_trajectories", "seed")
    given = {name: getattr(args, name) for name in names if getattr(args, name) is not None}
    try:
        config = PretrainConfig(data=args.data, out=args.out, **given)
        with stop_on_signals():
            val = pretrain(config)
    except Stopped as stop:
        return stopped("pretrain-encoder", stop, f"run it again to resume from {args.out}/latest.pt")
    print(
        f"encoder written to {Path(args.out) / 'encoder.pt'}; on {val['frames']} held-out frames:\n"
        f"  goals in view: balanced accuracy {val['visible_balanced_accuracy']:.3f} "
        f"({val['visible_share']:.1%} of goal-frames in view)\n"
        f"  first action to a goal in view: {val['action_accuracy']:.3f} "
        f"(always the most common action: {val['action_majority_accuracy']:.3f})\n"
        f"  steps to a goal in view: median error {val['steps_median_abs_error']:.1f}\n"
        f"  forward blocked: {val['blocked_accuracy']:.3f} (always the most common answer: "
        f"{val['blocked_majority_accuracy']:.3f})"
    )
    return 0


def _sweep(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.sweep import sweep
    except ModuleNotFoundError as error:
        return missing_models("sweep", error)
    try:
        with stop_on_signals():
            sweep(args.spec, args.out)
    except Stopped as stop:
        return stopped("sweep", stop, f"run the same command again to resume {args.out}")
    print((Path(args.out) / "sweep.md").read_text(), end="")
    return 0


def _card(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.cards import write_card
    except ModuleNotFoundError as error:
        return missing_models("card", error)
    card = write_card(args.run_dir, args.name, args.agents_dir, args.title, args.notes)
    last = card["last_100_steps"]
    map_figure = f", map accuracy {last['map_accuracy']}" if "map_accuracy" in last else ""
    print(
        f"{card['agent_file']}: {card['kind']} ({card['memory_mode']}) on {card['env_id']}, {card['parameters']:,} "
        f"parameters, {card['frames']:,} frames in {card['optimizer_steps']:,} steps, last 100 steps: loss "
        f"{last['loss']}, label accuracy {last['label_accuracy']}{map_figure}; card "
        f"{args.agents_dir}/checkpoints/{args.name}.json"
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.imitation import train
    except ModuleNotFoundError as error:
        return missing_models("train", error)

    config = _recipe(args)
    summary = train(config, resume=args.resume)
    if summary.get("in_sync") is False:
        return fail("train", "the processes ended with different weights", 1)
    out = Path(config.out)
    print(
        f"trained {summary['steps']} steps on {summary['frames']} frames; "
        f"policy: {out / 'model.pt'}; agent: {out / 'agent.py'}"
    )
    print(f"metrics: {out / 'metrics.csv'}; curve: {out / 'training_curve.png'}")
    return 0


def _dagger(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.dagger import DaggerSettings, dagger
    except ModuleNotFoundError as error:
        return missing_models("dagger", error)

    try:
        recipe = _recipe(args)
        out = Path(recipe.out)
        settings = DaggerSettings(
            out,
            dataclasses.replace(recipe, out=""),
            args.rounds,
            args.n_envs,
            args.traj_len,
            args.workers,
            args.behaviour_batch_size,
            args.expert_mix,
        )
        with stop_on_signals():
            log = dagger(settings)
    except Stopped as stop:
        return stopped("dagger", stop, f"every finished stage is kept in {out}")
    for r in log["rounds"]:
        agreement = f", the model's actions agreed with the labels on {r['label_agreement']:.3f}" if r["round"] else ""
        mixed = f" (the label policy executed with probability {r['expert_mix']:.3g})" if r.get("expert_mix") else ""
        print(f"round {r['round']}: trained on {r['frames']} frames{agreement}{mixed}; agent: {r['model']}/agent.py")
    print(f"rounds: {out / 'dagger.json'}")
    return 0


def _train_rl(args: argparse.Namespace) -> int:
    try:
        from con_bench.training.rl import RLSettings, train_rl
    except ModuleNotFoundError as error:
        return missing_models("train-rl", error, "stable-baselines3", "rl")
    fields = {f.name for f in dataclasses.fields(RLSettings)}
    given = {k: v for k, v in vars(args).items() if k in fields and v is not None}
    summary = train_rl(RLSettings(**given), resume=args.resume)
    print(
        f"trained {summary['timesteps']} timesteps; model: {summary['model']} (resume from it); "
        f"policy: {summary['policy']}; agent: {summary['agent']}; curve: {summary['curve']}"
    )
    return 0
