"""The ``con-bench`` command line."""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import con_bench
from con_bench.experts import ExploringExpert, OracleExpert
from con_bench.rollout import TaskRecord, run_stream

EXPERTS = {"exploring": ExploringExpert, "oracle": OracleExpert}


def _rollout(args: argparse.Namespace) -> int:
    env = gym.make(args.env, max_steps=args.steps, privileged=True, image_size=args.image_size)
    agent = EXPERTS[args.agent]()
    with tqdm(total=args.steps, desc=f"{args.agent} on {args.env} seed {args.seed}", unit="step", file=sys.stderr) as bar:
        records = run_stream(env, agent, args.seed, on_step=lambda: bar.update(1))
    env.close()
    print(_task_table(records))
    print(_summary(records))
    return 0


def _task_table(records: list[TaskRecord]) -> str:
    lines = [f"{'task':>4}  {'goal':<26} {'start':>6} {'steps':>5} {'shortest':>8}  result"]
    for r in records:
        result = "cut off" if r.cut_off else ("success" if r.success else "timeout")
        lines.append(f"{r.task_index:>4}  {r.goal_text:<26} {r.start_step:>6} {r.steps:>5} {r.shortest_path_length:>8}  {result}")
    return "\n".join(lines)


def _summary(records: list[TaskRecord]) -> str:
    done = [r for r in records if not r.cut_off]
    if not done:
        return "no task finished"
    success = np.array([r.success for r in done])
    steps = np.array([r.steps for r in done])
    spl = np.array([r.success * r.shortest_path_length / max(r.shortest_path_length, r.steps) for r in done])
    first, later = steps[:1].mean(), steps[9:].mean() if len(steps) > 9 else float("nan")
    return (
        f"{len(done)} tasks finished ({len(records) - len(done)} cut off): success rate {success.mean():.3f}, "
        f"mean steps {steps.mean():.1f}, SPL {spl.mean():.3f}; steps on task 0: {first:.0f}, on tasks 9+: {later:.1f}"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="con-bench", description=con_bench.__doc__)
    parser.add_argument("--version", action="version", version=f"con-bench {con_bench.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    rollout = commands.add_parser("rollout", help="run an expert through one CON stream and print every task")
    rollout.add_argument("--env", default="ConMaze-v0")
    rollout.add_argument("--agent", choices=sorted(EXPERTS), default="exploring")
    rollout.add_argument("--seed", type=int, default=0)
    rollout.add_argument("--steps", type=int, default=1000, help="stream length (max_steps)")
    rollout.add_argument("--image-size", type=int, default=64)
    rollout.set_defaults(run=_rollout)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "steps", 1) < 1:
        print("con-bench: --steps must be >= 1", file=sys.stderr)
        return 2
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
