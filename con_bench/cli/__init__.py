"""The ``con-bench`` command line."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import con_bench
from con_bench.envs.splits import OFFICIAL, SPLITS, Protocol
from con_bench.evaluation.agent_api import AgentError
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.report import context_table, results_table, revisit_table, rollout_summary, task_table
from con_bench.evaluation.results import load_results
from con_bench.evaluation.rollout import EXPERTS
from con_bench.io import FileFormatError, read_json, write_json_atomic
from con_bench.parallel.local import BACKENDS, BackendError, Stopped, stop_on_signals
from con_bench.progress import progress_bar


def image_size_arg(text: str) -> int | tuple[int, int]:
    """``64`` (square) or ``224x394`` (height x width)."""
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or min(parts, default=0) < 8:
        raise argparse.ArgumentTypeError(f"image size must be N or HxW with sides >= 8, got {text!r}")
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


def _env_image_kwargs(args: argparse.Namespace) -> dict:
    return {} if args.image_size is None else {"image_size": args.image_size}


def _rollout(args: argparse.Namespace) -> int:
    from con_bench.evaluation.evaluate import AgentFailure
    from con_bench.evaluation.rollout import rollout_agent, rollout_expert
    from con_bench.evaluation.video import VideoError, check_video_path

    who = Path(args.agent_file).name if args.agent_file else args.agent
    try:
        if args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        if args.agent_file and args.image_size is not None:
            raise ValueError("--image-size is for the experts; an agent file gets the env's own view")
        video = check_video_path(args.video) if args.video else None
        with progress_bar(
            total=args.steps, desc=f"{who} on {args.env} seed {args.seed}", unit="step", file=sys.stderr
        ) as bar:
            if args.agent_file:
                records = rollout_agent(Path(args.agent_file), args.env, args.seed, args.steps, video, bar.update)
            else:
                records = rollout_expert(
                    args.agent, args.env, args.seed, args.steps, video, bar.update, _env_image_kwargs(args)
                )
    except (AgentError, AgentFailure, VideoError, ValueError) as error:
        print(f"con-bench rollout: {error}", file=sys.stderr)
        if args.video and Path(args.video).exists():
            print(f"video of the steps so far: {args.video}", file=sys.stderr)
        return 2
    print(task_table(records))
    print(rollout_summary(records))
    if video is not None:
        written = video if video.exists() else video.with_suffix(".gif")
        print(f"video: {written}")
    return 0


def _stopped(command: str, stop: Stopped, kept: str, again: str = "to resume") -> int:
    """SIGTERM or Ctrl-C ended a run: say what was kept and how to go on; the shell's exit status."""
    print(f"con-bench {command}: {stop}; {kept}: run the same command again {again}", file=sys.stderr)
    return stop.exit_code


def _evaluate(args: argparse.Namespace) -> int:
    from con_bench.evaluation.evaluate import EvalSettings, EvaluationError, evaluate

    official = OFFICIAL.get(args.env)
    if official is None:
        print(f"con-bench: no protocol for env {args.env!r}; known: {', '.join(sorted(OFFICIAL))}", file=sys.stderr)
        return 2
    protocol = Protocol(
        env_id=args.env,
        split=args.split,
        n_envs=official.n_envs if args.n_envs is None else args.n_envs,
        steps=official.steps if args.steps is None else args.steps,
        task_max_steps=official.task_max_steps if args.task_max_steps is None else args.task_max_steps,
        seed_offset=args.seed_offset,
    )
    out = Path(args.out) if args.out else Path("runs") / f"{Path(args.agent).stem}-{args.env}"
    try:
        forget = ForgetSchedule(args.forget_every, args.forget_at_task_start)
    except ValueError as error:
        print(f"con-bench evaluate: --forget-every: {error}", file=sys.stderr)
        return 2
    settings = EvalSettings(
        agent_path=Path(args.agent),
        protocol=protocol,
        out_dir=out,
        workers=_workers(args),
        step_time_limit=args.step_time_limit or None,
        context_bin=args.context_bin,
        batch_size=args.batch_size,
        video_streams=args.video_streams,
        backend=args.backend,
        ray_address=args.ray_address,
        forget=forget if forget.active else None,
    )
    try:
        protocol.seeds()
        with stop_on_signals():
            results = evaluate(settings)
    except Stopped as stop:
        return _stopped("evaluate", stop, f"the finished streams are kept in {out / 'journal.jsonl'}")
    except (AgentError, FileFormatError, ValueError) as error:
        print(f"con-bench evaluate: {error}", file=sys.stderr)
        return 2
    except EvaluationError as error:
        print(f"con-bench evaluate: {error}", file=sys.stderr)
        return 1
    print(results_table([results]))
    print(context_table(results))
    print(revisit_table(results))
    print(f"results: {out / 'results.json'}  plots: {out}/*.png")
    if args.video_streams:
        print(f"videos: {out / 'videos'}/ (the first {args.video_streams} streams)")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from con_bench.evaluation.plots import plot_runs
    from con_bench.evaluation.report import check_comparable

    try:
        runs = [load_results(path) for path in args.results]
        check_comparable(runs, args.results)
    except (FileFormatError, ValueError) as error:
        print(f"con-bench compare: {error}", file=sys.stderr)
        return 2
    print(results_table(runs, args.results))
    written = plot_runs(runs, args.out, args.results)
    print("plots: " + ", ".join(str(p) for p in written))
    return 0


def _submit(args: argparse.Namespace) -> int:
    from con_bench.leaderboard.board import Leaderboard, LeaderboardError, leaderboard_table

    board = Leaderboard(args.leaderboard)
    try:
        entry = board.submit(args.results, args.name, args.authors, args.url)
    except (LeaderboardError, FileFormatError) as error:
        print(f"con-bench submit: {error}", file=sys.stderr)
        return 2
    print(f"added {entry['name']!r} to {board.path} (results stored as {board.directory / entry['results_file']})")
    print(leaderboard_table(board.load(), entry["env_id"], board.ranking_key_id))
    print("the entry is listed as awaiting verification until the maintainers verify it (docs/leaderboard.md)")
    return 0


def _leaderboard(args: argparse.Namespace) -> int:
    from con_bench.io import read_json
    from con_bench.leaderboard.board import SCHEMA_VERSION, Leaderboard, LeaderboardError, leaderboard_table
    from con_bench.leaderboard.integrity import IntegrityError, load_key

    board = Leaderboard(args.leaderboard)
    try:
        key = load_key(args.key_file) if args.key_file else None
        if (args.rotate_key or args.attach) and key is None:
            raise IntegrityError("--rotate-key and --attach need the maintainers' key (--key-file)")
        if args.migrate:
            changed = board.migrate()
            print(f"{board.path}: {'rewritten in' if changed else 'already in'} schema version {SCHEMA_VERSION}")
        if args.rotate_key:
            waiting = board.rotate_key(key)
            print(f"{board.path} now ranks by key {board.ranking_key_id}; {len(waiting)} entries await re-verification")
        for path in args.attach or []:
            entry = board.attach(read_json(path, "verification record", LeaderboardError), key)
            print(f"stored the record {path} in entry {entry['name']!r} ({entry['env_id']})")
        entries = board.check(key) if args.check else board.load()
    except (LeaderboardError, FileFormatError, IntegrityError) as error:
        print(f"con-bench leaderboard: {error}", file=sys.stderr)
        return 2
    print(leaderboard_table(entries, args.env, board.ranking_key_id))
    if args.check:
        signed = "; verification signatures checked with the key" if key else ""
        print(
            f"checked {len(entries)} entries: every results file is present, unchanged and re-scores to its entry, "
            f"every verification record matches its entry{signed}"
        )
        for note in board.notes:
            print(f"note: {note}")
    if args.serve:
        _serve(board.directory, args.port)
    return 0


def _verify(args: argparse.Namespace) -> int:
    from con_bench.evaluation.evaluate import EvaluationError
    from con_bench.leaderboard.board import Leaderboard, LeaderboardError
    from con_bench.leaderboard.integrity import IntegrityError, load_key
    from con_bench.leaderboard.verify import VerifySettings, verification_table, verify

    try:
        key = None if args.public_only else load_key(args.key_file)
        if args.public_only and args.leaderboard:
            raise IntegrityError("--leaderboard needs the hidden scenes: drop --public-only")
        if args.workers is not None and args.workers < 1:
            raise IntegrityError(f"--workers must be >= 1, got {args.workers}")
        settings = VerifySettings(
            Path(args.results), Path(args.agent), key, args.streams, _workers(args), args.backend, args.ray_address
        )
        with stop_on_signals():
            record = verify(settings, show_progress=True)
        out = Path(args.out) if args.out else Path("runs") / "verify" / f"{record['results_sha256'][:16]}.json"
        write_json_atomic(out, record)
        if args.leaderboard:
            entry = Leaderboard(args.leaderboard).attach(record, key)
            print(f"stored the record in entry {entry['name']!r} of {args.leaderboard}")
    except Stopped as stop:
        return _stopped("verify", stop, "nothing was written before a verdict", "to verify from the start")
    except (IntegrityError, FileFormatError, LeaderboardError, AgentError, EvaluationError, BackendError) as error:
        print(f"con-bench verify: {error}", file=sys.stderr)
        return 2
    print(verification_table(record))
    print(f"verification record: {out}")
    return 1 if record["verdict"] == "failed" else 0


def _play(args: argparse.Namespace) -> int:
    from con_bench.evaluation.play import PlayError, PlaySettings, play

    out = Path(args.out) if args.out else Path("runs") / f"human-{args.player}-{args.env}"
    settings = PlaySettings(args.env, out, args.player, args.seed, args.steps, args.map)
    try:
        results = play(settings)
    except (PlayError, FileFormatError) as error:
        print(f"con-bench play: {error}", file=sys.stderr)
        return 2
    print(results_table([results]))
    print(f"results: {out / 'results.json'} ({len(results['seeds'])} streams played)")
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


def _generate(args: argparse.Namespace) -> int:
    from con_bench.training.datasets import GenerateSettings, generate

    settings = GenerateSettings(
        env_id=args.env,
        out_dir=Path(args.out),
        n_envs=args.n_envs,
        traj_len=args.traj_len,
        label_policy=args.label_policy,
        seed_offset=args.seed_offset,
        workers=_workers(args),
        image_size=args.image_size,
        backend=args.backend,
        ray_address=args.ray_address,
        compress_level=args.compress_level,
    )
    try:
        with stop_on_signals():
            manifest = generate(settings)
    except Stopped as stop:
        return _stopped("generate", stop, f"the finished trajectories are kept in {args.out}")
    except (FileFormatError, ValueError, BackendError) as error:
        print(f"con-bench generate: {error}", file=sys.stderr)
        return 2
    records = manifest["trajectories"]
    frames = sum(r["length"] for r in records)
    tasks = sum(r["tasks"] for r in records)
    size = sum((Path(args.out) / r["file"]).stat().st_size for r in records)
    print(
        f"{len(records)} trajectories, {frames} frames, "
        f"{tasks} tasks ({sum(r['successes'] for r in records)} reached), "
        f"label policy {manifest['label_policy']}, {size / 2**20:.1f} MiB in {args.out}"
    )
    return 0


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
        print(f"con-bench train: {error}", file=sys.stderr)
        return 2
    if summary.get("in_sync") is False:
        print("con-bench train: the processes ended with different weights", file=sys.stderr)
        return 1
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
        print(f"con-bench train-rl: {error}", file=sys.stderr)
        return 2
    print(
        f"trained {summary['timesteps']} timesteps; model: {summary['model']} (resume from it); "
        f"policy: {summary['policy']}; agent: {summary['agent']}; curve: {summary['curve']}"
    )
    return 0


def _export_minari(args: argparse.Namespace) -> int:
    from con_bench.training.minari_export import ExportError, export_minari

    try:
        path = export_minari(args.data, args.dataset_id, args.minari_dir)
    except ExportError as error:
        print(f"con-bench export-minari: {error}", file=sys.stderr)
        return 2
    print(f"wrote Minari dataset {args.dataset_id!r} at {path}; load it with minari.load_dataset({args.dataset_id!r})")
    return 0


def _analyze_memory(args: argparse.Namespace) -> int:
    try:
        from con_bench.evaluation.memory_norms import MemorySettings, analyze, memory_table
    except ModuleNotFoundError as error:
        print(f"con-bench analyze-memory needs PyTorch ({error}): pip install -e '.[models]'", file=sys.stderr)
        return 2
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
    try:
        report = analyze(settings)
    except (AgentError, ValueError) as error:
        print(f"con-bench analyze-memory: {error}", file=sys.stderr)
        return 2
    print(memory_table(report))
    print(f"report: {out / 'memory.json'}  norms: {out / 'memory_norms.npz'}  plot: {out / 'memory_norms.png'}")
    return 0


WORKERS_HELP = "{what} at once: local processes (default {local}); with --backend ray, the most tasks (default: no cap)"


def _backend_arguments(command: argparse.ArgumentParser) -> None:
    command.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: a process pool on this machine; ray: Ray tasks on a cluster (docs/cluster.md)",
    )
    command.add_argument(
        "--ray-address", help="the Ray cluster (default $RAY_ADDRESS; none: a new local cluster); with --backend ray"
    )


def _workers(args: argparse.Namespace) -> int:
    """--workers, or its default: 1 process locally, no cap on Ray tasks (0)."""
    if args.workers is not None:
        return args.workers
    return 0 if args.backend == "ray" else 1


def default(settings: type, name: str):
    """A settings dataclass's default for field ``name``: argparse repeats no default."""
    return next(f.default for f in dataclasses.fields(settings) if f.name == name)


def build_parser() -> argparse.ArgumentParser:
    from con_bench.evaluation.evaluate import EvalSettings
    from con_bench.evaluation.memory_norms import MemorySettings
    from con_bench.evaluation.play import PlaySettings
    from con_bench.leaderboard.integrity import KEY_ENV_VAR
    from con_bench.leaderboard.verify import DEFAULT_RERUN_STREAMS, VerifySettings
    from con_bench.training.datasets import FAST_COMPRESS_LEVEL, LABEL_POLICIES, LEGACY_COMPRESS_LEVEL, GenerateSettings

    parser = argparse.ArgumentParser(prog="con-bench", description=con_bench.__doc__)
    parser.add_argument("--version", action="version", version=f"con-bench {con_bench.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    evaluate = commands.add_parser("evaluate", help="run an agent file through the CON protocol and score it")
    evaluate.add_argument("agent", help="agent file defining make_agent(spec) (see docs/agents.md)")
    evaluate.add_argument("--env", default="ConMaze-v0")
    evaluate.add_argument("--split", choices=sorted(SPLITS), default="test")
    evaluate.add_argument("--n-envs", type=int, help="environments (default: the official protocol's)")
    evaluate.add_argument("--steps", type=int, help="steps per environment stream (default: official)")
    evaluate.add_argument("--task-max-steps", type=int, help="step cap per task (default: official)")
    evaluate.add_argument("--seed-offset", type=int, default=0, help="skip this many seeds of the split")
    evaluate.add_argument(
        "--workers", type=int, help=WORKERS_HELP.format(what="streams", local=default(EvalSettings, "workers"))
    )
    _backend_arguments(evaluate)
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
        type=int,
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
    evaluate.set_defaults(run=_evaluate)

    compare = commands.add_parser("compare", help="tabulate and plot several results.json files together")
    compare.add_argument("results", nargs="+")
    compare.add_argument("--out", required=True, help="folder for the PNG plots")
    compare.set_defaults(run=_compare)

    submit = commands.add_parser("submit", help="check a results.json and add it to the leaderboard")
    submit.add_argument("results")
    submit.add_argument("--name", required=True, help="the entry's name, unique per env")
    submit.add_argument("--authors", nargs="*", default=[])
    submit.add_argument("--url", default="", help="paper or code (http:// or https://)")
    submit.add_argument("--leaderboard", default="leaderboard", help="leaderboard folder (default ./leaderboard)")
    submit.set_defaults(run=_submit)

    board = commands.add_parser("leaderboard", help="print the ranked leaderboard (or check it, or serve its page)")
    board.add_argument("--env", help="only this env")
    board.add_argument("--leaderboard", default="leaderboard", help="leaderboard folder (default ./leaderboard)")
    board.add_argument("--check", action="store_true", help="re-verify every entry against its stored results file")
    board.add_argument("--serve", action="store_true", help="serve leaderboard/index.html on localhost")
    board.add_argument("--port", type=int, default=8000)
    board.add_argument("--migrate", action="store_true", help="rewrite an older leaderboard file in the current schema")
    board.add_argument("--key-file", help="the maintainers' key: with --check, also check verification signatures")
    board.add_argument(
        "--rotate-key",
        action="store_true",
        help="rank by the --key-file key from now on (entries wait for re-verification with it)",
    )
    board.add_argument(
        "--attach", nargs="+", metavar="RECORD", help="store verification records (from con-bench verify --out)"
    )
    board.set_defaults(run=_leaderboard)

    ver = commands.add_parser(
        "verify", help="re-run an agent on public streams and on the hidden scenes, and judge its results file"
    )
    ver.add_argument("results", help="the results.json to verify")
    ver.add_argument("--agent", required=True, help="the agent file that made it (its SHA-256 must match)")
    ver.add_argument("--key-file", help=f"the hidden-split key (default: ${KEY_ENV_VAR})")
    ver.add_argument("--public-only", action="store_true", help="no key: only the agent file and public re-run")
    ver.add_argument("--streams", type=int, default=DEFAULT_RERUN_STREAMS, help="public streams to re-run")
    ver.add_argument(
        "--workers", type=int, help=WORKERS_HELP.format(what="streams", local=default(VerifySettings, "workers"))
    )
    _backend_arguments(ver)
    ver.add_argument("--out", help="verification record (default runs/verify/<results sha256>.json)")
    ver.add_argument("--leaderboard", help="also store the record in this leaderboard's entry of the results file")
    ver.set_defaults(run=_verify)

    play = commands.add_parser("play", help="play a CON stream yourself with the keyboard (saved as a results file)")
    play.add_argument("--env", default="ConMaze-v0")
    play.add_argument("--seed", type=int, help="scene (default: the next official test scene not played in --out)")
    play.add_argument("--steps", type=int, default=default(PlaySettings, "steps"), help="stream length")
    play.add_argument("--player", default=default(PlaySettings, "player"), help="your name, for the results")
    play.add_argument("--map", action="store_true", help="show the top-down map (privileged: marked so)")
    play.add_argument("--out", help="output folder (default runs/human-PLAYER-ENV); playing again continues it")
    play.set_defaults(run=_play)

    gen = commands.add_parser("generate", help="write an imitation dataset of cross-episode trajectories (train split)")
    gen.add_argument("--env", default="ConMaze-v0")
    gen.add_argument("--n-envs", type=int, required=True, help="trajectories, one per train scene")
    gen.add_argument("--traj-len", type=int, default=default(GenerateSettings, "traj_len"))
    gen.add_argument("--out", required=True)
    gen.add_argument("--label-policy", choices=LABEL_POLICIES, default=default(GenerateSettings, "label_policy"))
    gen.add_argument(
        "--workers", type=int, help=WORKERS_HELP.format(what="trajectories", local=default(GenerateSettings, "workers"))
    )
    _backend_arguments(gen)
    gen.add_argument(
        "--seed-offset", type=int, default=default(GenerateSettings, "seed_offset"), help="skip this many train scenes"
    )
    gen.add_argument("--image-size", type=image_size_arg, help="N or HxW (default: the env's own)")
    gen.add_argument(
        "--compress-level",
        type=int,
        help="deflate level of the shards, 0 (stored) to 9 (smallest); lossless at any level "
        f"(default: {LEGACY_COMPRESS_LEVEL} for ConMaze-v0, {FAST_COMPRESS_LEVEL} for other envs)",
    )
    gen.set_defaults(run=_generate)

    tr = commands.add_parser("train", help="train StateLinFormer (stateful/stateless) or SPOC on a dataset")
    tr.add_argument("--config", help="JSON file of TrainConfig fields; flags override it")
    tr.add_argument("--data")
    tr.add_argument("--out")
    tr.add_argument("--model", choices=("statelinformer", "spoc", "gru"))
    tr.add_argument(
        "--memory-mode",
        choices=("stateful", "stateless"),
        help="stateful: a segment starts from the previous segment's memory; stateless: from zero",
    )
    tr.add_argument("--protocol", dest="old_protocol", choices=("stateful", "stateless"), help=argparse.SUPPRESS)
    tr.add_argument("--preset", choices=("small", "paper"))
    tr.add_argument("--segment-len", type=int, help="steps per training segment (SPOC: window length, at most 100)")
    tr.add_argument("--batch-size", type=int)
    tr.add_argument("--lr", type=float)
    tr.add_argument("--epochs", type=int)
    tr.add_argument("--max-frames", type=int, help="frames budget")
    tr.add_argument("--seed", type=int)
    tr.add_argument("--checkpoint-every", type=int)
    tr.add_argument("--device", help="cpu, cuda or auto")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/latest.pt")
    tr.set_defaults(run=_train)

    rl = commands.add_parser("train-rl", help="train an SB3 PPO or recurrent-PPO baseline on train-split scenes")
    rl.add_argument("--algo", required=True, choices=("ppo", "recurrent-ppo"))
    rl.add_argument("--env", dest="env_id", default="ConMaze-v0")
    rl.add_argument("--timesteps", type=int, help="total env steps (default 1,000,000)")
    rl.add_argument("--out", dest="out_dir", required=True)
    rl.add_argument("--n-envs", type=int, help="parallel streams (default 16)")
    rl.add_argument("--seed", type=int)
    rl.add_argument("--step-penalty", type=float, help="reward shaping: subtracted every step (default 0)")
    rl.add_argument("--stream-steps", type=int, help="steps of a training stream (default 5000)")
    rl.add_argument("--checkpoint-every", type=int, help="timesteps between checkpoints (default 50,000)")
    rl.add_argument("--resume", action="store_true", help="continue from OUT/latest.zip")
    rl.set_defaults(run=_train_rl)

    export = commands.add_parser("export-minari", help="write a con-bench generate dataset as a local Minari dataset")
    export.add_argument("data", help="the dataset folder (with manifest.json)")
    export.add_argument("--dataset-id", required=True, help="namespace/name-vN, e.g. con-bench/maze-explorer-v0")
    export.add_argument("--minari-dir", help="Minari root (default $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    export.set_defaults(run=_export_minari)

    memory = commands.add_parser(
        "analyze-memory", help="record the memory-state norm of recurrent agents along long streams (RSD per layer)"
    )
    memory.add_argument("agents", nargs="+", help="agent files with a recurrent memory (e.g. StateLinFormer)")
    memory.add_argument("--env", default=default(MemorySettings, "env_id"))
    memory.add_argument("--split", choices=sorted(SPLITS), default=default(MemorySettings, "split"))
    memory.add_argument("--n-envs", type=int, default=default(MemorySettings, "n_envs"), help="streams per agent")
    memory.add_argument("--steps", type=int, default=default(MemorySettings, "steps"), help="steps per stream")
    memory.add_argument(
        "--long-steps",
        type=int,
        default=default(MemorySettings, "long_steps"),
        help="one further stream this long (0: none)",
    )
    memory.add_argument("--out", help="output folder (default runs/memory-ENV)")
    memory.set_defaults(run=_analyze_memory)

    rollout = commands.add_parser(
        "rollout", help="run an agent file or an expert through one CON stream, print every task, optionally film it"
    )
    rollout.add_argument("agent_file", nargs="?", help="agent file (default: the expert named by --agent)")
    rollout.add_argument("--env", default="ConMaze-v0")
    rollout.add_argument("--agent", choices=sorted(EXPERTS), default="exploring", help="expert, without an agent file")
    rollout.add_argument("--seed", type=int, default=0, help="scene (env seed)")
    rollout.add_argument("--steps", type=int, default=1000, help="stream length (max_steps)")
    rollout.add_argument("--image-size", type=image_size_arg, help="N or HxW, experts only (default: the env's own)")
    rollout.add_argument("--video", help="also write the stream as a video (.mp4, or .gif)")
    rollout.set_defaults(run=_rollout)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name in ("steps", "n_envs", "task_max_steps", "workers", "traj_len", "segment_len", "batch_size", "epochs"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            print(f"con-bench: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    return args.run(args)

