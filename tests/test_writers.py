"""Writers lose nothing: leaderboard changes queue on the board's lock, a run's output folder is held
by one run at a time (a killed holder's folder resumes), and a full disk is one clear line.

The concurrent writers are processes, as they are on a maintainer's machine: each test starts them
while it holds the lock itself, so they all wait, and lets them go at once, the worst case for a
lost update."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import con_bench.evaluation.results as results_module
from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.files import LockHeld, hold_lock, output_folder_lock
from con_bench.leaderboard.board import LOCK_FILE, Leaderboard
from con_bench.leaderboard.verify import build_record
from tests.helpers import evaluate_quietly, without_run, write_agent

ROOT = Path(__file__).resolve().parent.parent
REPO_BOARD = ROOT / "leaderboard"
KEY = b"test key: never a maintainers' key"
PROTOCOL = Protocol("ConMaze-v0", split="test", n_envs=4, steps=300, task_max_steps=100)

# Random moves, a little slow, so a run is still going when a second one tries its folder.
SLOW_RANDOM = """
import time
import numpy as np

class SlowRandom:
    name = "slow random"

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        time.sleep(0.002)
        return int(self.rng.integers(3))

def make_agent(spec):
    return SlowRandom()
"""


def committed_conmaze_results(n: int) -> list[Path]:
    entries = json.loads((REPO_BOARD / "leaderboard.json").read_text())["entries"]
    return [REPO_BOARD / e["results_file"] for e in entries if e["env_id"] == "ConMaze-v0"][:n]


def empty_board(tmp_path: Path) -> Path:
    directory = tmp_path / "board"
    directory.mkdir()
    shutil.copy(REPO_BOARD / "schema.json", directory / "schema.json")
    return directory


def con_bench(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "con_bench.cli", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def released_together(directory: Path, commands: list[tuple[str, ...]]) -> list[subprocess.CompletedProcess]:
    """Start every command while this process holds the board's lock, give them time to reach it, then
    let them all go; their outcomes."""
    with hold_lock(directory / LOCK_FILE, "the test's board"):
        running = [con_bench(*command) for command in commands]
        time.sleep(6)  # importing con_bench and checking a results file take a second or two each
        assert all(p.poll() is None for p in running), "a writer did not wait for the lock"
    finished = []
    for process in running:
        out, err = process.communicate(timeout=120)
        finished.append(subprocess.CompletedProcess(process.args, process.returncode, out, err))
    return finished


@pytest.mark.slow
def test_concurrent_submits_each_land(tmp_path):
    directory = empty_board(tmp_path)
    sources = committed_conmaze_results(4)
    assert len({p.name for p in sources}) == 4
    commands = [
        ("submit", str(path), "--name", f"Race {i}", "--leaderboard", str(directory)) for i, path in enumerate(sources)
    ]
    for done in released_together(directory, commands):
        assert done.returncode == 0, done.stderr
    board = Leaderboard(directory)
    entries = board.check()
    assert sorted(e["name"] for e in entries) == [f"Race {i}" for i in range(4)]
    assert board.orphans == []


@pytest.mark.slow
def test_a_submit_racing_a_record_attach_keeps_both(tmp_path):
    directory = empty_board(tmp_path)
    first, second = committed_conmaze_results(2)
    board = Leaderboard(directory)
    board.submit(first, "verified soon", [], date="2026-01-01")
    results = json.loads(first.read_text())
    rerun = {
        **{"chosen_streams": [results["seeds"][0]], "streams": 1, "identical_streams": 1, "tasks": 1},
        **{"identical_tasks": 1, "platform": "test", "submitted_platform": "test", "judged": True, "pass": True},
    }
    record = build_record(results, board.load()[0]["results_sha256"], rerun, results["summary"], KEY)
    (tmp_path / "record.json").write_text(json.dumps(record))
    (tmp_path / "k.key").write_bytes(KEY)
    attach = ("leaderboard", "--attach", str(tmp_path / "record.json"), "--key-file", str(tmp_path / "k.key"))
    submit = ("submit", str(second), "--name", "submitted meanwhile")
    for done in released_together(
        directory, [(*attach, "--leaderboard", str(directory)), (*submit, "--leaderboard", str(directory))]
    ):
        assert done.returncode == 0, done.stderr
    entries = {e["name"]: e for e in board.check(KEY)}
    assert set(entries) == {"verified soon", "submitted meanwhile"}
    assert entries["verified soon"]["verification"] == record


def test_a_writer_that_cannot_get_the_lock_names_its_holder(tmp_path):
    directory = empty_board(tmp_path)
    board = Leaderboard(directory, lock_timeout=0.3)
    with hold_lock(directory / LOCK_FILE, "the test's board"):
        started = time.monotonic()
        with pytest.raises(LockHeld, match=rf"in use by process {os.getpid()} .*still after 0.3 s"):
            board.submit(committed_conmaze_results(1)[0], "late", [])
        assert time.monotonic() - started < 5
    assert board.load() == [] and not (directory / "results").exists()


def test_an_orphan_results_file_is_reported(tmp_path, capsys):
    directory = empty_board(tmp_path)
    first, second = committed_conmaze_results(2)
    Leaderboard(directory).submit(first, "listed", [])
    orphan = directory / "results" / second.name
    shutil.copy(second, orphan)
    assert main(["leaderboard", "--check", "--leaderboard", str(directory)]) == 1
    err = capsys.readouterr().err
    assert str(orphan) in err and "no entry names" in err and f"con-bench submit {orphan}" in err
    orphan.unlink()
    assert main(["leaderboard", "--check", "--leaderboard", str(directory)]) == 0


def one_line(err: str) -> str:
    """The one error line of a command's stderr (the progress bar's lines aside)."""
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.startswith("con-bench")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_submit_that_runs_out_of_space_says_so_and_leaves_the_board_as_it_was(tmp_path, monkeypatch, capsys):
    import con_bench.leaderboard.board as board_module

    directory = empty_board(tmp_path)
    path = committed_conmaze_results(1)[0]

    def full(target, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(target))

    monkeypatch.setattr(board_module, "write_json_atomic", full)
    assert main(["submit", str(path), "--name", "too big", "--leaderboard", str(directory)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("con-bench submit: no space left on the device: could not write ")
    assert "leaderboard.json" in line and "the leaderboard is unchanged" in line
    assert not (directory / "leaderboard.json").exists() and list((directory / "results").iterdir()) == []
    monkeypatch.undo()
    assert main(["submit", str(path), "--name", "too big", "--leaderboard", str(directory)]) == 0


# -- output folders ----------------------------------------------------------------------------------


def evaluate_args(agent: Path, out: Path) -> list[str]:
    p = PROTOCOL
    return [
        *("evaluate", str(agent), "--env", p.env_id, "--n-envs", str(p.n_envs), "--steps", str(p.steps)),
        *("--task-max-steps", str(p.task_max_steps), "--workers", "1", "--out", str(out)),
    ]


def wait_for(predicate, seconds: float = 60) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def streams_in(journal: Path) -> int:
    return max(0, len(journal.read_text().splitlines()) - 1) if journal.exists() else 0


@pytest.mark.slow
def test_a_second_evaluate_into_a_busy_folder_is_refused_and_a_killed_holders_folder_resumes(tmp_path, capsys):
    agent = write_agent(tmp_path, "slow_random", SLOW_RANDOM)
    clean = evaluate_quietly(agent, PROTOCOL, tmp_path / "clean")
    out = tmp_path / "run"
    holder = con_bench(*evaluate_args(agent, out))
    try:
        wait_for(lambda: streams_in(out / "journal.jsonl") >= 1)
        started = time.monotonic()
        assert main(evaluate_args(agent, out)) == 2
        assert time.monotonic() - started < 10  # refused at once, not after the holder's run
        line = one_line(capsys.readouterr().err)
        assert f"--out {out} is in use by process {holder.pid} " in line and "evaluate" in line
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    kept = streams_in(out / "journal.jsonl")
    assert 1 <= kept < PROTOCOL.n_envs, "the holder should have died mid-run"
    assert main(evaluate_args(agent, out)) == 0  # the dead holder's lock is taken over
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["tasks"] == clean["tasks"] and without_run(resumed)["summary"] == clean["summary"]
    assert streams_in(out / "journal.jsonl") == PROTOCOL.n_envs  # each stream once


def test_an_output_folder_is_held_by_one_run_and_released_after(tmp_path):
    out = tmp_path / "out"
    with output_folder_lock(out):
        with pytest.raises(LockHeld, match=f"--out {out} is in use by process {os.getpid()}"):
            with output_folder_lock(out):
                pass
    with output_folder_lock(out):  # released: taken again
        (out / "something").write_text("x")
    assert out.is_dir()
    with output_folder_lock(tmp_path / "left empty"):
        pass
    assert not (tmp_path / "left empty").exists()  # a refused or empty run leaves no folder behind


class FullAfter:
    """``open`` for the journal: the ``n``-th append writes half its line, then the disk is full."""

    def __init__(self, n: int):
        self.n, self.calls = n, 0

    def __call__(self, path, mode="r", *args, **kwargs):
        f = open(path, mode, *args, **kwargs)
        if "a" not in mode:
            return f
        self.calls += 1
        if self.calls < self.n:
            return f
        write = f.write

        def torn(text):
            write(text[: len(text) // 2])
            f.flush()
            raise OSError(errno.ENOSPC, "No space left on device")

        f.write = torn
        return f


@pytest.mark.parametrize("where", ["journal", "plot"])
def test_evaluate_on_a_full_disk_says_so_in_one_line_and_the_rerun_resumes(tmp_path, monkeypatch, capsys, where):
    import matplotlib.figure

    agent = ROOT / "agents" / "random_agent.py"
    clean = evaluate_quietly(agent, PROTOCOL, tmp_path / "clean")
    out = tmp_path / "run"
    if where == "journal":  # the third stream's line is cut short by the full disk
        monkeypatch.setattr(results_module, "open", FullAfter(4), raising=False)
    else:  # every stream is in; the first plot cannot be written

        def no_room(self, *args, **kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(matplotlib.figure.Figure, "savefig", no_room)
    assert main(evaluate_args(agent, out)) == 1
    line = one_line(capsys.readouterr().err)
    written = str(out / "journal.jsonl") if where == "journal" else str(out)
    assert line.startswith(f"con-bench evaluate: no space left on the device: could not write {written}")
    assert "the finished streams are kept" in line and "run the same command again to resume" in line
    if where == "plot":
        assert line.split("could not write ")[1].split(";")[0].endswith(".png")  # the plot, not a temporary file
    monkeypatch.undo()
    assert main(evaluate_args(agent, out)) == 0
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["tasks"] == clean["tasks"]
    assert streams_in(out / "journal.jsonl") == PROTOCOL.n_envs


def test_generate_on_a_full_disk_says_so_in_one_line_and_the_rerun_completes(tmp_path, monkeypatch, capsys):
    import con_bench.files as io_module

    out = tmp_path / "data"
    args = ["generate", "--env", "ConMaze-v0", "--n-envs", "3", "--traj-len", "40", "--workers", "1", "--out", str(out)]
    real_fsync, calls = os.fsync, []

    def fsync(fd):  # the manifest is written, then the disk is full under the first shard
        if stat.S_ISREG(os.fstat(fd).st_mode):
            calls.append(fd)
            if len(calls) == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(io_module.os, "fsync", fsync)
    assert main(args) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"con-bench generate: no space left on the device: could not write {out}")
    assert "the finished trajectories are kept" in line
    monkeypatch.undo()
    assert main(args) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["trajectories"]) == 3
