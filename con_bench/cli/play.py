"""``con-bench play``: a person plays a CON stream with the keyboard, saved as a results file."""

from __future__ import annotations

import argparse
from pathlib import Path

from con_bench.cli.common import count, default
from con_bench.evaluation.report import results_table


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.evaluation.play import PlaySettings

    play = commands.add_parser("play", help="play a CON stream yourself with the keyboard (saved as a results file)")
    play.add_argument("--env", default="ConMaze-v0")
    play.add_argument("--seed", type=int, help="scene (default: the next official test scene not played in --out)")
    play.add_argument("--steps", type=count, default=default(PlaySettings, "steps"), help="stream length")
    play.add_argument("--player", default=default(PlaySettings, "player"), help="your name, for the results")
    play.add_argument("--map", action="store_true", help="show the top-down map (privileged: marked so)")
    play.add_argument("--out", help="output folder (default runs/human-PLAYER-ENV); playing again continues it")
    play.set_defaults(run=_play)


def _play(args: argparse.Namespace) -> int:
    from con_bench.evaluation.play import PlaySettings, play

    out = Path(args.out) if args.out else Path("runs") / f"human-{args.player}-{args.env}"
    settings = PlaySettings(args.env, out, args.player, args.seed, args.steps, args.map)
    results = play(settings)
    print(results_table([results]))
    print(f"results: {out / 'results.json'} ({len(results['seeds'])} streams played)")
    return 0
