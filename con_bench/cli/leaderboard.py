"""``con-bench submit``, ``leaderboard`` and ``verify``: the leaderboard's entries, their checks and its page."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from con_bench.cli.common import isolation_arguments, parallel_arguments, stopped, workers
from con_bench.files import read_json, write_json_atomic
from con_bench.parallel.base import Stopped
from con_bench.parallel.local import stop_on_signals


def add_parser(commands: argparse._SubParsersAction) -> None:
    from con_bench.evaluation.evaluator import DEFAULT_STEP_TIME_LIMIT
    from con_bench.leaderboard.integrity import KEY_ENV_VAR
    from con_bench.leaderboard.verify import DEFAULT_RERUN_STREAMS, VerifySettings

    submit = commands.add_parser("submit", help="check a results.json and add it to the leaderboard")
    submit.add_argument("results")
    submit.add_argument("--name", required=True, help="the entry's name, unique per env")
    submit.add_argument("--authors", nargs="*", default=[])
    submit.add_argument("--url", default="", help="paper or code (http:// or https://)")
    _leaderboard_argument(submit)
    submit.set_defaults(run=_submit)

    board = commands.add_parser(
        "leaderboard",
        help="print the ranked leaderboard; its subcommands check it, serve its page, attach records, ...",
        description="With no subcommand: print the ranked leaderboard (as 'show').",
    )
    _board_arguments(board, None)
    # The mode flags from before the subcommands, kept for users' scripts (each prints a note naming its
    # subcommand); hidden from --help.
    board.add_argument("--check", action="store_true", help=argparse.SUPPRESS)
    board.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    board.add_argument("--port", type=int, default=8000, help=argparse.SUPPRESS)
    board.add_argument("--migrate", action="store_true", help=argparse.SUPPRESS)
    board.add_argument("--rotate-key", action="store_true", help=argparse.SUPPRESS)
    board.add_argument("--attach", nargs="+", metavar="RECORD", help=argparse.SUPPRESS)
    board.set_defaults(run=_leaderboard_flags)
    modes = board.add_subparsers(dest="mode", metavar="SUBCOMMAND")
    show = modes.add_parser("show", help="print the ranked leaderboard (the default)")
    _board_arguments(show, argparse.SUPPRESS)
    show.set_defaults(run=_show)
    check = modes.add_parser("check", help="re-verify every entry against its stored results file (and signatures)")
    _board_arguments(check, argparse.SUPPRESS)
    check.set_defaults(run=_check)
    serve = modes.add_parser("serve", help="serve the leaderboard's page on localhost")
    _board_arguments(serve, argparse.SUPPRESS)
    serve.add_argument("--port", type=int, default=8000)
    serve.set_defaults(run=_serve_mode)
    migrate = modes.add_parser("migrate", help="rewrite an older leaderboard file in the current schema")
    _board_arguments(migrate, argparse.SUPPRESS)
    migrate.set_defaults(run=_migrate)
    attach = modes.add_parser(
        "attach", help="store verification records (from con-bench verify --out); needs --key-file"
    )
    attach.add_argument("records", nargs="+", metavar="RECORD")
    _board_arguments(attach, argparse.SUPPRESS)
    attach.set_defaults(run=_attach)
    rotate = modes.add_parser(
        "rotate-key", help="rank by the --key-file key from now on (entries wait for re-verification with it)"
    )
    _board_arguments(rotate, argparse.SUPPRESS)
    rotate.set_defaults(run=_rotate_key)

    ver = commands.add_parser(
        "verify", help="re-run an agent on public streams and on the hidden scenes, and judge its results file"
    )
    ver.add_argument("results", help="the results.json to verify")
    ver.add_argument("--agent", required=True, help="the agent file that made it (its SHA-256 must match)")
    ver.add_argument("--key-file", help=f"the hidden-split key (default: ${KEY_ENV_VAR})")
    ver.add_argument("--public-only", action="store_true", help="no key: only the agent file and public re-run")
    ver.add_argument("--streams", type=int, default=DEFAULT_RERUN_STREAMS, help="public streams to re-run")
    parallel_arguments(ver, "streams", VerifySettings)
    ver.add_argument(
        "--step-time-limit",
        type=float,
        default=DEFAULT_STEP_TIME_LIMIT,
        help=f"seconds per agent call before the agent fails (default {DEFAULT_STEP_TIME_LIMIT:g}; 0: none)",
    )
    isolation_arguments(ver)
    ver.add_argument("--out", help="verification record (default runs/verify/<results sha256>.json)")
    ver.add_argument("--leaderboard", help="also store the record in this leaderboard's entry of the results file")
    ver.set_defaults(run=_verify)


def _leaderboard_argument(command: argparse.ArgumentParser, default: str | None = "leaderboard") -> None:
    command.add_argument("--leaderboard", default=default, help="leaderboard folder (default ./leaderboard)")


def _board_arguments(command: argparse.ArgumentParser, default) -> None:
    """The options every leaderboard mode takes, on the command and on each subcommand. A subcommand's
    defaults are SUPPRESS, so that an option given before the subcommand's name is not overwritten."""
    command.add_argument("--env", default=default, help="only this env")
    _leaderboard_argument(command, "leaderboard" if default is None else default)
    command.add_argument(
        "--key-file",
        default=default,
        help="the maintainers' key: checks verification signatures (check, attach, rotate-key)",
    )


def _submit(args: argparse.Namespace) -> int:
    from con_bench.leaderboard.board import Leaderboard, leaderboard_table

    board = Leaderboard(args.leaderboard)
    entry = board.submit(args.results, args.name, args.authors, args.url)
    print(f"added {entry['name']!r} to {board.path} (results stored as {board.directory / entry['results_file']})")
    print(leaderboard_table(board.load(), entry["env_id"], board.ranking_key_id))
    print("the entry is listed as awaiting verification until the maintainers verify it (docs/leaderboard.md)")
    return 0


def _board(args: argparse.Namespace):
    from con_bench.leaderboard.board import Leaderboard

    return Leaderboard(args.leaderboard)


def _key(args: argparse.Namespace, needed_by: str | None = None):
    from con_bench.leaderboard.integrity import IntegrityError, load_key

    if args.key_file:
        return load_key(args.key_file)
    if needed_by:
        raise IntegrityError(f"{needed_by} the maintainers' key (--key-file)")
    return None


def _handled(mode):
    """Run one leaderboard mode; the board's errors end it with their message."""

    def run(args: argparse.Namespace) -> int:

        return mode(args)

    return run


def _print_board(args: argparse.Namespace, board, entries) -> None:
    from con_bench.leaderboard.board import leaderboard_table

    print(leaderboard_table(entries, args.env, board.ranking_key_id))


@_handled
def _show(args: argparse.Namespace) -> int:
    board = _board(args)
    _print_board(args, board, board.load())
    return 0


@_handled
def _check(args: argparse.Namespace) -> int:
    board = _board(args)
    key = _key(args)
    entries = board.check(key)
    _print_board(args, board, entries)
    return _report_check(board, entries, key)


def _report_check(board, entries, key) -> int:
    signed = "; verification signatures checked with the key" if key else ""
    print(
        f"checked {len(entries)} entries: every results file is present, unchanged and re-scores to its entry, "
        f"every verification record matches its entry{signed}"
    )
    for note in board.notes:
        print(f"note: {note}")
    for orphan in board.orphans:
        print(
            f"con-bench leaderboard: {orphan} is a results file that no entry names (a submit that did not "
            f"finish?): add it with con-bench submit {orphan} --name NAME --leaderboard {board.directory}, "
            "or delete it",
            file=sys.stderr,
        )
    return 1 if board.orphans else 0


@_handled
def _serve_mode(args: argparse.Namespace) -> int:
    board = _board(args)
    board.load()  # a missing or malformed board is an error before the server starts
    _serve(board.directory, args.port)
    return 0


def _migrate_board(board) -> None:
    from con_bench.leaderboard.board import SCHEMA_VERSION

    changed = board.migrate()
    print(f"{board.path}: {'rewritten in' if changed else 'already in'} schema version {SCHEMA_VERSION}")


def _attach_records(board, paths: list[str], key) -> None:
    from con_bench.leaderboard.board import LeaderboardError

    for path in paths:
        entry = board.attach(read_json(path, "verification record", LeaderboardError), key)
        print(f"stored the record {path} in entry {entry['name']!r} ({entry['env_id']})")


def _rotate_board_key(board, key) -> None:
    waiting = board.rotate_key(key)
    print(f"{board.path} now ranks by key {board.ranking_key_id}; {len(waiting)} entries await re-verification")


@_handled
def _migrate(args: argparse.Namespace) -> int:
    _migrate_board(_board(args))
    return 0


@_handled
def _attach(args: argparse.Namespace) -> int:
    board = _board(args)
    _attach_records(board, args.records, _key(args, "attach needs"))
    _print_board(args, board, board.load())
    return 0


@_handled
def _rotate_key(args: argparse.Namespace) -> int:
    _rotate_board_key(_board(args), _key(args, "rotate-key needs"))
    return 0


OLD_FLAGS = {"migrate": "migrate", "rotate_key": "rotate-key", "attach": "attach", "check": "check", "serve": "serve"}


@_handled
def _leaderboard_flags(args: argparse.Namespace) -> int:
    """``con-bench leaderboard`` with no subcommand: the board, or the modes its old flags name, in the
    order they always ran (migrate, rotate the key, attach, then check or print, then serve)."""
    given = [name for name in OLD_FLAGS if getattr(args, name)]
    for name in given:
        flag = "--" + name.replace("_", "-")
        print(f"con-bench leaderboard: {flag} is now 'con-bench leaderboard {OLD_FLAGS[name]}'", file=sys.stderr)
    board = _board(args)
    key = _key(args, "--rotate-key and --attach need" if (args.rotate_key or args.attach) else None)
    if args.migrate:
        _migrate_board(board)
    if args.rotate_key:
        _rotate_board_key(board, key)
    _attach_records(board, args.attach or [], key)
    entries = board.check(key) if args.check else board.load()
    _print_board(args, board, entries)
    if args.check and _report_check(board, entries, key):
        return 1
    if args.serve:
        _serve(board.directory, args.port)
    return 0


def _serve(directory: Path, port: int) -> None:
    import functools
    import http.server

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(directory))
    with http.server.ThreadingHTTPServer(("127.0.0.1", port), handler) as server:
        print(f"serving {directory} at http://127.0.0.1:{server.server_address[1]}/ (Ctrl-C to stop)", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass


def _verify(args: argparse.Namespace) -> int:
    from con_bench.evaluation.isolation import Isolation
    from con_bench.leaderboard.board import Leaderboard
    from con_bench.leaderboard.integrity import IntegrityError, load_key
    from con_bench.leaderboard.verify import VerifySettings, verification_table, verify

    try:
        key = None if args.public_only else load_key(args.key_file)
        if args.public_only and args.leaderboard:
            raise IntegrityError("--leaderboard needs the hidden scenes: drop --public-only")
        if args.workers is not None and args.workers < 1:
            raise IntegrityError(f"--workers must be >= 1, got {args.workers}")
        settings = VerifySettings(
            Path(args.results),
            Path(args.agent),
            key,
            args.streams,
            step_time_limit=args.step_time_limit or None,
            isolation=Isolation(args.agent_memory_limit),
            workers=workers(args, VerifySettings),
            backend=args.backend,
            ray_address=args.ray_address,
        )
        with stop_on_signals():
            record = verify(settings, show_progress=True)
        out = Path(args.out) if args.out else Path("runs") / "verify" / f"{record['results_sha256'][:16]}.json"
        write_json_atomic(out, record)
        if args.leaderboard:
            entry = Leaderboard(args.leaderboard).attach(record, key)
            print(f"stored the record in entry {entry['name']!r} of {args.leaderboard}")
    except Stopped as stop:
        return stopped("verify", stop, "nothing was written before a verdict", "to verify from the start")
    print(verification_table(record))
    print(f"verification record: {out}")
    return 1 if record["verdict"] == "failed" else 0
