"""The ``con-bench`` command line. Each command's flags and handler live together in this package's modules."""

from __future__ import annotations

import argparse

import con_bench
from con_bench.cli import evaluate, export_minari, generate, leaderboard, memory, play, rollout, train
from con_bench.cli.common import fail, out_of_space
from con_bench.errors import ConBenchError
from con_bench.files import no_space

# In the order `con-bench --help` lists their commands.
COMMAND_MODULES = (evaluate, leaderboard, play, generate, train, export_minari, memory, rollout)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="con-bench", description=con_bench.__doc__)
    parser.add_argument("--version", action="version", version=f"con-bench {con_bench.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ConBenchError as error:  # what a user can put right: one line, no traceback (con_bench/errors.py)
        return fail(args.command, error, error.exit_code)
    except OSError as error:  # a file that cannot be read or written, a full disk: one line naming it
        if no_space(error):
            return out_of_space(args.command, error)
        return fail(args.command, error)
