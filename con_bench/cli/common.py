"""What several commands share: their error lines, the parallel-run flags, settings defaults, image sizes."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from con_bench.errors import missing_package
from con_bench.parallel.base import BACKENDS, Stopped


def fail(command: str | None, error: object, code: int = 2) -> int:
    """Print ``con-bench COMMAND: ERROR`` (``con-bench: ERROR`` for no command) on stderr; the exit status ``code``."""
    print(f"con-bench {command}: {error}" if command else f"con-bench: {error}", file=sys.stderr)
    return code


def missing_models(command: str, error: ModuleNotFoundError, what: str = "PyTorch", extra: str = "models") -> int:
    """A command whose optional packages are not installed: the one message (``errors.missing_package``)
    without the command's name twice, exit status 2."""
    message = str(missing_package("", what, extra, error)).lstrip()
    return fail(command, message, 2)


# What each command keeps when the disk fills up, and how to go on: the end of its one-line error.
AFTER_A_FULL_DISK = {
    "evaluate": "the finished streams are kept: free some space and run the same command again to resume",
    "play": "the streams played so far are kept: free some space and play again with the same --out",
    "generate": "the finished trajectories are kept: free some space and run the same command again to resume",
    "encode": "the encoded trajectories are kept: free some space and run the same command again to resume",
    "train": "the checkpoints written so far are kept: free some space and run the same command with --resume",
    "train-rl": "the checkpoints written so far are kept: free some space and run the same command with --resume",
    "verify": "verify keeps only a record it finished writing (--out): free some space and run the same command "
    "again (verify starts over), or store that record with con-bench leaderboard attach RECORD",
    "export-minari": "the partial export was removed: free some space and run the same command again",
    "submit": "the leaderboard is unchanged: free some space and submit again",
    "leaderboard": "the leaderboard file is unchanged: free some space and run the same command again",
}
AFTER_A_FULL_DISK_OTHERWISE = "free some space and run the same command again"


def out_of_space(command: str, error: OSError) -> int:
    """A write failed for lack of space: one line naming the file, what is kept and how to go on."""
    what = error.filename or "a file"
    after = AFTER_A_FULL_DISK.get(command, AFTER_A_FULL_DISK_OTHERWISE)
    return fail(command, f"no space left on the device: could not write {what}; {after}", 1)


def stopped(command: str, stop: Stopped, kept: str, again: str = "to resume") -> int:
    """SIGTERM or Ctrl-C ended a run: say what was kept and how to go on; the shell's exit status."""
    print(f"con-bench {command}: {stop}; {kept}: run the same command again {again}", file=sys.stderr)
    return stop.exit_code


def default(settings: type, name: str):
    """A settings dataclass's default for field ``name``: argparse repeats no default."""
    return next(f.default for f in dataclasses.fields(settings) if f.name == name)


def count(text: str) -> int:
    """An argparse type: a whole number >= 1 (steps, streams, workers, a batch), refused at parse time
    with the flag's name, before anything runs. The settings dataclasses check the same for Python callers."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def image_size_arg(text: str) -> int | tuple[int, int]:
    """``64`` (square) or ``224x394`` (height x width)."""
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or min(parts, default=0) < 8:
        raise argparse.ArgumentTypeError(f"image size must be N or HxW with sides >= 8, got {text!r}")
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


def isolation_arguments(command: argparse.ArgumentParser) -> None:
    """The agent process's memory limit (evaluate --isolate, verify)."""
    from con_bench.evaluation.isolation import DEFAULT_MEMORY_LIMIT_GIB

    command.add_argument(
        "--agent-memory-limit",
        type=float,
        default=DEFAULT_MEMORY_LIMIT_GIB,
        metavar="GIB",
        help=f"address space of an isolated agent's process, GiB (default {DEFAULT_MEMORY_LIMIT_GIB:g})",
    )


WORKERS_HELP = "{what} at once: local processes (default {local}); with --backend ray, the most tasks (default: no cap)"


def parallel_arguments(command: argparse.ArgumentParser, what: str, settings: type) -> None:
    """--workers (its local default: ``settings``'s), --backend and --ray-address."""
    command.add_argument(
        "--workers", type=count, help=WORKERS_HELP.format(what=what, local=default(settings, "workers"))
    )
    command.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: a process pool on this machine; ray: Ray tasks on a cluster (docs/cluster.md)",
    )
    command.add_argument(
        "--ray-address", help="the Ray cluster (default $RAY_ADDRESS; none: a new local cluster); with --backend ray"
    )


def workers(args: argparse.Namespace, settings: type) -> int:
    """--workers, or its default: ``settings``'s locally (the one its help states), no cap on Ray tasks (0)."""
    if args.workers is not None:
        return args.workers
    return 0 if args.backend == "ray" else default(settings, "workers")
