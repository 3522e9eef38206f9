"""``con-bench rollout``: one CON stream of an agent file or an expert, task by task, optionally filmed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from con_bench.cli.common import count, fail, image_size_arg
from con_bench.errors import ConBenchError, InvalidInput
from con_bench.evaluation.report import rollout_summary, task_table
from con_bench.evaluation.rollout import EXPERTS
from con_bench.progress import progress_bar


def add_parser(commands: argparse._SubParsersAction) -> None:
    rollout = commands.add_parser(
        "rollout", help="run an agent file or an expert through one CON stream, print every task, optionally film it"
    )
    rollout.add_argument("agent_file", nargs="?", help="agent file (default: the expert named by --agent)")
    rollout.add_argument("--env", default="ConMaze-v0")
    rollout.add_argument("--agent", choices=sorted(EXPERTS), default="exploring", help="expert, without an agent file")
    rollout.add_argument("--seed", type=int, default=0, help="scene (env seed)")
    rollout.add_argument("--steps", type=count, default=1000, help="stream length (max_steps)")
    rollout.add_argument("--image-size", type=image_size_arg, help="N or HxW, experts only (default: the env's own)")
    rollout.add_argument("--video", help="also write the stream as a video (.mp4, or .gif)")
    rollout.set_defaults(run=_rollout)


def _rollout(args: argparse.Namespace) -> int:
    from con_bench.evaluation.rollout import rollout_agent, rollout_expert
    from con_bench.streams.video import check_video_path

    who = Path(args.agent_file).name if args.agent_file else args.agent
    try:
        if args.steps < 1:
            raise InvalidInput(f"--steps must be >= 1, got {args.steps}")
        if args.agent_file and args.image_size is not None:
            raise InvalidInput("--image-size is for the experts; an agent file gets the env's own view")
        video = check_video_path(args.video) if args.video else None
        with progress_bar(
            total=args.steps, desc=f"{who} on {args.env} seed {args.seed}", unit="step", file=sys.stderr
        ) as bar:
            if args.agent_file:
                records = rollout_agent(Path(args.agent_file), args.env, args.seed, args.steps, video, bar.update)
            else:
                image = {} if args.image_size is None else {"image_size": args.image_size}
                records = rollout_expert(args.agent, args.env, args.seed, args.steps, video, bar.update, image)
    except ConBenchError as error:  # the family main catches, here to say what video was kept
        fail("rollout", error)
        if args.video and Path(args.video).exists():
            print(f"video of the steps so far: {args.video}", file=sys.stderr)
        return 2
    print(task_table(records))
    print(rollout_summary(records))
    if video is not None:
        written = video if video.exists() else video.with_suffix(".gif")
        print(f"video: {written}")
    return 0
