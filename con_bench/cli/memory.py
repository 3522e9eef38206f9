"""``con-bench analyze-memory``: how steady recurrent agents' memory-state norms stay along long streams."""

from __future__ import annotations

import argparse
from pathlib import Path

from con_bench.cli.common import count, default, missing_models
from con_bench.envs.splits import SPLITS


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.analysis.memory_norms import MemorySettings

    memory = commands.add_parser(
        "analyze-memory", help="record the memory-state norm of recurrent agents along long streams (RSD per layer)"
    )
    memory.add_argument("agents", nargs="+", help="agent files with a recurrent memory (e.g. StateLinFormer)")
    memory.add_argument("--env", default=default(MemorySettings, "env_id"))
    memory.add_argument("--split", choices=sorted(SPLITS), default=default(MemorySettings, "split"))
    memory.add_argument("--n-envs", type=count, default=default(MemorySettings, "n_envs"), help="streams per agent")
    memory.add_argument("--steps", type=count, default=default(MemorySettings, "steps"), help="steps per stream")
    memory.add_argument(
        "--long-steps",
        type=int,
        default=default(MemorySettings, "long_steps"),
        help="one further stream this long (0: none)",
    )
    memory.add_argument("--out", help="output folder (default runs/memory-ENV)")
    memory.set_defaults(run=_analyze_memory)


def _analyze_memory(args: argparse.Namespace) -> int:
    try:
        from con_bench.analysis.memory_norms import MemorySettings, analyze, memory_table
    except ModuleNotFoundError as error:
        return missing_models("analyze-memory", error)
    out = Path(args.out) if args.out else Path("runs") / f"memory-{args.env}"
    settings = MemorySettings(
        agent_paths=[Path(a) for a in args.agents],
        out_dir=out,
        env_id=args.env,
        n_envs=args.n_envs,
        steps=args.steps,
        long_steps=args.long_steps,
        split=args.split,
    )
    report = analyze(settings)
    print(memory_table(report))
    print(f"report: {out / 'memory.json'}  norms: {out / 'memory_norms.npz'}  plot: {out / 'memory_norms.png'}")
    return 0
