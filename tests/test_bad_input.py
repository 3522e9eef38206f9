"""A sweep of malformed inputs over every ``con-bench`` command, as a new user meets them.

For each command (``con-bench --help`` lists them) the inputs it reads are given cut short, empty, of
the wrong type or version, missing, or pointing at the wrong kind of file; every case must exit
non-zero with a message naming the input, print no traceback, and write nothing.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest

from con_bench.cli import build_parser, main
from con_bench.training.datasets import GenerateSettings, generate

COMMANDS = {
    "evaluate",
    "compare",
    "submit",
    "leaderboard",
    "verify",
    "play",
    "generate",
    "encode",
    "train",
    "dagger",
    "pretrain-encoder",
    "sweep",
    "card",
    "train-rl",
    "export-minari",
    "analyze-memory",
    "rollout",
}


def _copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return target


def _cut_short(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """Every malformed input of the sweep, made once: each case must leave this folder as it is."""
    root = tmp_path_factory.mktemp("bad-input")
    good = root / "dataset"
    generate(GenerateSettings("ConMaze-v0", good, n_envs=2, traj_len=40, image_size=16), show_progress=False)
    _cut_short(_copy(good, root / "shard_cut_short") / "traj_000001.npz")
    (_copy(good, root / "shard_empty") / "traj_000001.npz").write_bytes(b"")
    (_copy(good, root / "shard_missing") / "traj_000001.npz").unlink()
    changed = _copy(good, root / "shard_changed") / "traj_000000.npz"
    changed.write_bytes((good / "traj_000001.npz").read_bytes())  # a whole .npz, but not the manifest's
    _cut_short(_copy(good, root / "manifest_cut_short") / "manifest.json")
    (_copy(good, root / "manifest_empty") / "manifest.json").write_text("")
    manifest = json.loads((good / "manifest.json").read_text())
    (_copy(good, root / "manifest_v9") / "manifest.json").write_text(json.dumps({**manifest, "format_version": 9}))
    broken = {**manifest, "trajectories": [{"file": "../../etc/passwd"}]}
    (_copy(good, root / "manifest_bad_record") / "manifest.json").write_text(json.dumps(broken))
    (root / "not_a_dataset").mkdir()

    (root / "empty.json").write_text("")
    (root / "cut_short.json").write_text('{"format": "con-bench-results", "format_ver')
    (root / "binary.json").write_bytes(b"\x80\x04\x95\xff\x00binary")
    (root / "a_folder").mkdir()
    (root / "results_v9.json").write_text(json.dumps({"format": "con-bench-results", "format_version": 9}))
    shutil.copy(good / "manifest.json", root / "a_manifest.json")  # the wrong kind of file
    (root / "not_python.txt").write_text("def make_agent(spec): pass\n")
    (root / "no_make_agent.py").write_text("x = 1\n")
    (root / "key.txt").write_text("short")

    for name, text in (("binary", b"\x80\xff\x00"), ("not_json", b"garbage\n"), ("results", None)):
        folder = root / f"journal_{name}"
        folder.mkdir()
        data = text if text is not None else (root / "a_manifest.json").read_bytes()  # indented JSON: not lines
        (folder / "journal.jsonl").write_bytes(data)
    (root / "a_file").write_text("not a folder\n")

    rl_config = root / "rl_config_binary"
    rl_config.mkdir()
    (rl_config / "config.json").write_bytes(b"\x80\xff")
    from con_bench.training.rl import RLSettings

    for name, latest, metrics in (("rl_latest_damaged", b"PK\x03\x04cut", None), ("rl_metrics_damaged", None, b"x")):
        folder = root / name
        folder.mkdir()
        config = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(RLSettings("ppo", folder)).items()}
        (folder / "config.json").write_text(json.dumps(config))
        if latest is not None:
            (folder / "latest.zip").write_bytes(latest)
        if metrics is not None:
            (folder / "metrics.csv").write_bytes(b"\x80 not,a,csv\n1,2\n")

    train = _copy(good, root / "train_resume") / "run"
    train.mkdir()
    (train / "latest.pt").write_bytes(b"PK\x03\x04 cut short")
    return root


def _tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): "folder" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
    }


# (case id, argv with {root} for the inputs' folder, what the message must name, pytest marks)
CASES = [
    # evaluate: the agent file, and a --out holding another kind of journal
    ("evaluate-agent-missing", ["evaluate", "{root}/missing.py", "--out", "{root}/new"], "missing.py"),
    ("evaluate-agent-folder", ["evaluate", "{root}/a_folder", "--out", "{root}/new"], "a_folder"),
    ("evaluate-agent-not-python", ["evaluate", "{root}/not_python.txt", "--out", "{root}/new"], "not_python.txt"),
    ("evaluate-agent-empty-json", ["evaluate", "{root}/empty.json", "--out", "{root}/new"], "empty.json"),
    ("evaluate-agent-no-make-agent", ["evaluate", "{root}/no_make_agent.py", "--out", "{root}/new"], "no_make_agent"),
    ("evaluate-journal-binary", ["evaluate", "{agents}/random_agent.py", "--out", "{root}/journal_binary"], "journal"),
    (
        "evaluate-journal-not-json",
        ["evaluate", "{agents}/random_agent.py", "--out", "{root}/journal_not_json"],
        "journal",
    ),
    (
        "evaluate-journal-wrong-kind",
        ["evaluate", "{agents}/random_agent.py", "--out", "{root}/journal_results"],
        "journal",
    ),
    ("evaluate-out-is-a-file", ["evaluate", "{agents}/random_agent.py", "--out", "{root}/a_file"], "a_file"),
    # compare, submit, verify: a results file
    *[
        (f"{command}-results-{kind}", [*pre, f"{{root}}/{name}", *post], name)
        for command, pre, post in (
            ("compare", ["compare"], ["--out", "{root}/new"]),
            ("submit", ["submit"], ["--name", "x", "--leaderboard", "{root}/new_board"]),
            (
                "verify",
                ["verify"],
                ["--agent", "{agents}/random_agent.py", "--public-only", "--out", "{root}/new.json"],
            ),
        )
        for kind, name in (
            ("missing", "missing.json"),
            ("empty", "empty.json"),
            ("cut-short", "cut_short.json"),
            ("binary", "binary.json"),
            ("folder", "a_folder"),
            ("wrong-version", "results_v9.json"),
            ("wrong-kind", "a_manifest.json"),
        )
    ],
    (
        "verify-agent-missing",
        ["verify", "{root}/missing.json", "--agent", "{root}/missing.py", "--public-only"],
        "missing",
    ),
    (
        "verify-key-missing",
        ["verify", "{root}/results_v9.json", "--agent", "x.py", "--key-file", "{root}/nokey"],
        "nokey",
    ),
    (
        "verify-key-short",
        ["verify", "{root}/results_v9.json", "--agent", "x.py", "--key-file", "{root}/key.txt"],
        "key",
    ),
    # leaderboard: the board folder
    (
        "leaderboard-missing-folder",
        ["leaderboard", "--leaderboard", "{root}/missing_board"],
        "missing_board",
    ),
    (
        "leaderboard-a-file",
        ["leaderboard", "--leaderboard", "{root}/a_file"],
        "a_file",
    ),
    # play: the journal of the --out folder (read before any window opens)
    ("play-journal-binary", ["play", "--out", "{root}/journal_binary"], "journal"),
    ("play-journal-not-json", ["play", "--out", "{root}/journal_not_json"], "journal"),
    # generate: --out
    ("generate-out-is-a-file", ["generate", "--n-envs", "1", "--out", "{root}/a_file"], "a_file"),
    ("generate-manifest-cut-short", ["generate", "--n-envs", "1", "--out", "{root}/manifest_cut_short"], "manifest"),
    ("generate-manifest-empty", ["generate", "--n-envs", "1", "--out", "{root}/manifest_empty"], "manifest"),
    ("generate-manifest-v9", ["generate", "--n-envs", "1", "--out", "{root}/manifest_v9"], "manifest"),
    # generate: --expert-mix (a probability, and only with a behaviour agent to mix the labels into)
    *[
        (f"{command}-expert-mix-{case}", [command, *pre, "--out", "{root}/new", "--expert-mix", value], "expert_mix")
        for command, pre, case, value in (
            ("generate", ["--n-envs", "1"], "above-1", "1.5"),
            ("generate", ["--n-envs", "1"], "no-agent", "0.5"),
            ("dagger", ["--data", "{root}/dataset"], "negative", "-1"),
        )
    ],
    # train --map-loss-weight: the dataset must hold the perception targets the map head learns
    (
        "train-map-loss-without-perception-targets",
        ["train", "--data", "{root}/dataset", "--out", "{root}/new", "--map-loss-weight", "1"],
        "perception-labels",
    ),
    (
        "train-map-loss-negative",
        ["train", "--data", "{root}/dataset", "--out", "{root}/new", "--map-loss-weight", "-1"],
        "map_loss_weight",
    ),
    # train, encode, dagger and export-minari: a dataset
    *[
        (f"{command}-{kind}", [*pre, f"{{root}}/{folder}", *post], named)
        for command, pre, post in (
            ("train", ["train", "--data"], ["--out", "{root}/new", "--max-frames", "64"]),
            ("encode", ["encode", "--data"], ["--out", "{root}/new"]),
            ("dagger", ["dagger", "--data"], ["--out", "{root}/new", "--max-frames", "64"]),
            ("pretrain-encoder", ["pretrain-encoder", "--data"], ["--out", "{root}/new"]),
            ("export-minari", ["export-minari"], ["--dataset-id", "con-bench/sweep-v0", "--minari-dir", "{root}/new"]),
        )
        for kind, folder, named in (
            ("shard-cut-short", "shard_cut_short", "traj_000001.npz"),
            ("shard-empty", "shard_empty", "traj_000001.npz"),
            ("shard-missing", "shard_missing", "traj_000001.npz"),
            ("manifest-cut-short", "manifest_cut_short", "manifest.json"),
            ("manifest-empty", "manifest_empty", "manifest.json"),
            ("manifest-wrong-version", "manifest_v9", "manifest.json"),
            ("manifest-bad-record", "manifest_bad_record", "manifest.json"),
            ("folder-missing", "missing", "missing"),
            ("not-a-dataset", "not_a_dataset", "not_a_dataset"),
            ("a-file", "a_file", "a_file"),
        )
    ],
    (
        "export-minari-shard-changed",
        ["export-minari", "{root}/shard_changed", "--dataset-id", "con-bench/s-v0", "--minari-dir", "{root}/new"],
        "traj_000000.npz",
    ),
    (
        "export-minari-bad-id",
        ["export-minari", "{root}/dataset", "--dataset-id", "x/y-v0", "--minari-dir", "{root}/new"],
        "x/y-v0",
    ),
    ("pretrain-encoder-no-targets", ["pretrain-encoder", "--data", "{root}/dataset", "--out", "{root}/new"], "labels"),
    ("sweep-spec-missing", ["sweep", "{root}/missing.json", "--out", "{root}/new"], "missing.json"),
    ("sweep-spec-binary", ["sweep", "{root}/binary.json", "--out", "{root}/new"], "binary.json"),
    ("sweep-spec-a-manifest", ["sweep", "{root}/a_manifest.json", "--out", "{root}/new"], "a_manifest.json"),
    ("card-run-missing", ["card", "{root}/missing_run", "--name", "x"], "missing_run"),
    ("card-not-a-run", ["card", "{root}/a_folder", "--name", "x"], "a_folder"),
    ("card-bad-name", ["card", "{root}/a_folder", "--name", "not-an-identifier"], "not-an-identifier"),
    ("train-config-missing", ["train", "--config", "{root}/missing.json"], "missing.json"),
    ("train-config-binary", ["train", "--config", "{root}/binary.json"], "binary.json"),
    (
        "train-resume-latest-damaged",
        ["train", "--data", "{root}/train_resume", "--out", "{root}/train_resume/run", "--resume"],
        "latest.pt",
    ),
    # train-rl: its --out folder
    ("train-rl-out-is-a-file", ["train-rl", "--algo", "ppo", "--out", "{root}/a_file"], "a_file"),
    (
        "train-rl-resume-missing",
        ["train-rl", "--algo", "ppo", "--out", "{root}/missing_run", "--resume"],
        "missing_run",
    ),
    ("train-rl-config-binary", ["train-rl", "--algo", "ppo", "--out", "{root}/rl_config_binary", "--resume"], "config"),
    (
        "train-rl-latest-damaged",
        ["train-rl", "--algo", "ppo", "--out", "{root}/rl_latest_damaged", "--resume"],
        "latest.zip",
    ),
    (
        "train-rl-metrics-damaged",
        ["train-rl", "--algo", "ppo", "--out", "{root}/rl_metrics_damaged", "--resume"],
        "metrics.csv",
    ),
    # analyze-memory and rollout: agent files
    ("analyze-memory-agent-missing", ["analyze-memory", "{root}/missing.py", "--out", "{root}/new"], "missing.py"),
    ("analyze-memory-agent-folder", ["analyze-memory", "{root}/a_folder", "--out", "{root}/new"], "a_folder"),
    ("analyze-memory-not-python", ["analyze-memory", "{root}/not_python.txt", "--out", "{root}/new"], "not_python"),
    ("rollout-agent-missing", ["rollout", "{root}/missing.py"], "missing.py"),
    ("rollout-agent-folder", ["rollout", "{root}/a_folder"], "a_folder"),
    ("rollout-agent-no-make-agent", ["rollout", "{root}/no_make_agent.py"], "no_make_agent"),
]


def test_the_sweep_covers_every_command():
    parser = build_parser()
    listed = set(next(a for a in parser._actions if a.dest == "command").choices)
    assert listed == COMMANDS
    assert {case[1][0] for case in CASES} == COMMANDS


@pytest.mark.parametrize(
    "argv, named",
    [pytest.param(c[1], c[2], id=c[0], marks=c[3] if len(c) > 3 else ()) for c in CASES],
)
def test_malformed_input_gets_one_clear_line_and_writes_nothing(inputs, argv, named, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # default outputs (runs/...) would land here: it must stay empty
    before = _tree(inputs)
    agents = Path(__file__).resolve().parent.parent / "agents"
    rc = main([a.replace("{root}", str(inputs)).replace("{agents}", str(agents)) for a in argv])
    err = capsys.readouterr().err
    assert rc != 0
    assert [line for line in err.splitlines() if line.startswith("con-bench")], err
    assert named in err, err
    assert "Traceback" not in err
    assert _tree(inputs) == before
    assert not any(tmp_path.iterdir())
