"""``con-bench evaluate`` and ``con-bench compare``: score an agent file, and set several scores side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from con_bench.cli.common import count, default, fail, isolation_arguments, parallel_arguments, stopped, workers
from con_bench.envs.splits import SPLITS, Protocol
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.report import context_table, results_table, revisit_table
from con_bench.evaluation.results import load_results
from con_bench.parallel.base import Stopped
from con_bench.parallel.local import stop_on_signals


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.evaluation.evaluator import EvalSettings

    evaluate = commands.add_parser("evaluate", help="run an agent file through the CON protocol and score it")
    evaluate.add_argument("agent", help="agent file defining make_agent(spec) (see docs/agents.md)")
    evaluate.add_argument("--env", default="ConMaze-v0")
    evaluate.add_argument("--split", choices=sorted(SPLITS), default="test")
    evaluate.add_argument("--n-envs", type=count, help="streams, one per scene of the split (default: official)")
    evaluate.add_argument("--steps", type=count, help="steps per environment stream (default: official)")
    evaluate.add_argument("--task-max-steps", type=count, help="step cap per task (default: official)")
    evaluate.add_argument("--seed-offset", type=int, default=0, help="skip this many seeds of the split")
    parallel_arguments(evaluate, "streams", EvalSettings)
    evaluate.add_argument("--out", help="output folder (default runs/AGENT-ENV); re-running resumes")
    evaluate.add_argument(
        "--step-time-limit",
        type=float,
        default=default(EvalSettings, "step_time_limit"),
        help="seconds per agent call (0: none)",
    )
    evaluate.add_argument(
        "--context-bin", type=int, default=default(EvalSettings, "context_bin"), help="steps per context-length bin"
    )
    evaluate.add_argument(
        "--batch-size",
        type=count,
        default=default(EvalSettings, "batch_size"),
        help="streams per act_batch call (batched agents)",
    )
    evaluate.add_argument(
        "--video-streams",
        type=int,
        default=default(EvalSettings, "video_streams"),
        help="also film the first K streams (OUT/videos/<seed>.mp4)",
    )
    evaluate.add_argument(
        "--forget-every",
        type=int,
        metavar="N",
        help="analysis: wipe the agent's memory every N stream steps (its forget(streams), see docs/agents.md)",
    )
    evaluate.add_argument(
        "--forget-at-task-start", action="store_true", help="analysis: wipe the agent's memory at every task start"
    )
    isolation_arguments(evaluate)
    evaluate.add_argument(
        "--isolate",
        action="store_true",
        help="run the agent file in a confined process of its own, as verify does (docs/leaderboard.md#threat-model)",
    )
    evaluate.set_defaults(run=_evaluate)

    compare = commands.add_parser("compare", help="tabulate and plot several results.json files together")
    compare.add_argument("results", nargs="+")
    compare.add_argument("--out", required=True, help="folder for the PNG plots")
    compare.set_defaults(run=_compare)


def _evaluate(args: argparse.Namespace) -> int:
    from con_bench.evaluation.evaluator import EvalSettings, evaluate
    from con_bench.evaluation.isolation import Isolation

    # Flags left out (None) take the env's official values: Protocol fills them in.
    protocol = Protocol(args.env, args.split, args.n_envs, args.steps, args.task_max_steps, args.seed_offset)
    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.agent).stem}-{args.env}"
    try:
        forget = ForgetSchedule(args.forget_every, args.forget_at_task_start)
    except ValueError as error:
        return fail("evaluate", f"--forget-every: {error}")
    settings = EvalSettings(
        agent_path=Path(args.agent),
        protocol=protocol,
        out_dir=out,
        workers=workers(args, EvalSettings),
        step_time_limit=args.step_time_limit or None,
        context_bin=args.context_bin,
        batch_size=args.batch_size,
        video_streams=args.video_streams,
        backend=args.backend,
        ray_address=args.ray_address,
        forget=forget if forget.active else None,
        isolation=Isolation(args.agent_memory_limit) if args.isolate else None,
    )
    try:
        with stop_on_signals():
            results = evaluate(settings)
    except Stopped as stop:
        return stopped("evaluate", stop, f"the finished streams are kept in {out / 'journal.jsonl'}")
    print(results_table([results]))
    print(context_table(results))
    print(revisit_table(results))
    print(f"results: {out / 'results.json'}  plots: {out}/*.png")
    if args.video_streams:
        print(f"videos: {out / 'videos'}/ (the first {args.video_streams} streams)")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from con_bench.evaluation.plots import plot_runs
    from con_bench.evaluation.report import check_comparable, paired_table

    runs = [load_results(path) for path in args.results]
    check_comparable(runs, args.results)
    print(results_table(runs, args.results))
    if len(runs) > 1:
        print(paired_table(runs, args.results))
    written = plot_runs(runs, args.out, args.results)
    print("plots: " + ", ".join(str(p) for p in written))
    return 0
