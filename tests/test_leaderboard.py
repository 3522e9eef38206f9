"""The leaderboard: schema, submission checks, atomic writes, and the committed leaderboard itself."""

import copy
import json
import os
import shutil
from pathlib import Path

import pytest

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.leaderboard.board import Leaderboard, LeaderboardError, rank, standing

REPO_BOARD = Path(__file__).resolve().parent.parent / "leaderboard"
AGENTS = Path(__file__).resolve().parent.parent / "agents"


def committed_entries() -> list[dict]:
    return json.loads((REPO_BOARD / "leaderboard.json").read_text())["entries"]


def committed_results(name: str, env_id: str = "ConMaze-v0") -> Path:
    entry = next(e for e in committed_entries() if e["name"] == name and e["env_id"] == env_id)
    return REPO_BOARD / entry["results_file"]


@pytest.fixture
def board(tmp_path):
    directory = tmp_path / "board"
    directory.mkdir()
    shutil.copy(REPO_BOARD / "schema.json", directory / "schema.json")
    return Leaderboard(directory)


@pytest.fixture
def random_results(tmp_path):
    path = tmp_path / "random.json"
    shutil.copy(committed_results("random"), path)
    return path


def test_the_committed_leaderboard_checks_out(capsys):
    assert main(["leaderboard", "check", "--leaderboard", str(REPO_BOARD)]) == 0
    out = capsys.readouterr().out
    entries = committed_entries()
    assert {e["env_id"] for e in entries} == {"ConMaze-v0", "ConRoom-v0"}
    assert f"checked {len(entries)} entries" in out
    for table in out.split("ConRoom-v0:"):  # each env: the random agent ranked, the experts apart
        ranked, bounds = table.split("reference bounds")
        assert "random" in ranked and "oracle" in bounds and "exploring expert" in bounds
    assert "awaiting" not in out and "failed verification" not in out


def test_every_committed_entry_is_verified_with_the_ranking_key():
    data = json.loads((REPO_BOARD / "leaderboard.json").read_text())
    assert data["schema_version"] == 4 and data["ranking_key_id"]
    for entry in data["entries"]:
        record = entry["verification"]
        assert record is not None and record["verdict"] == "verified", entry["name"]
        assert record["key_id"] == data["ranking_key_id"], entry["name"]


def test_every_committed_entry_names_an_agent_file_that_loads():
    from con_bench.agent import load_agent
    from con_bench.envs.splits import official_protocol
    from con_bench.evaluation.evaluator import agent_spec
    from con_bench.files import file_sha256

    files = {file_sha256(path): path for path in AGENTS.glob("*.py")}
    for entry in committed_entries():
        path = files.get(entry["agent_sha256"])
        assert path is not None, f"{entry['name']} ({entry['env_id']}): no file in agents/ has its SHA-256"
        loaded = load_agent(path, agent_spec(entry["env_id"], official_protocol(entry["env_id"])))
        assert loaded.sha256 == entry["agent_sha256"] and loaded.privileged == entry["privileged"]


def test_submit_then_list(board, random_results, capsys):
    entry = board.submit(random_results, "random baseline", ["Ada"], "https://example.org/x", date="2026-01-02")
    assert entry["date"] == "2026-01-02" and not entry["privileged"]
    assert (board.directory / entry["results_file"]).read_bytes() == random_results.read_bytes()
    assert board.check()[0]["name"] == "random baseline"
    assert main(["leaderboard", "--leaderboard", str(board.directory)]) == 0
    assert "random baseline" in capsys.readouterr().out


def test_duplicates_are_refused(board, random_results, tmp_path):
    board.submit(random_results, "first", [])
    with pytest.raises(LeaderboardError, match="already on the leaderboard as 'first'"):
        board.submit(random_results, "second", [])
    other = tmp_path / "other.json"
    shutil.copy(committed_results("oracle"), other)
    with pytest.raises(LeaderboardError, match="an entry named 'first' for ConMaze-v0 already exists"):
        board.submit(other, "first", [])


def _tampered(path: Path, edit) -> Path:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


def test_a_tampered_summary_is_rejected(board, random_results):
    def inflate(d):
        d["summary"]["success_rate"]["value"] = 0.9

    with pytest.raises(LeaderboardError, match="'summary.success_rate.value' does not match"):
        board.submit(_tampered(random_results, inflate), "cheater", [])
    assert not board.path.exists()


def test_tampered_task_records_are_rejected(board, random_results):
    def flip(d):
        first_timeout = next(t for t in d["tasks"] if t["timeout"])
        first_timeout["timeout"], first_timeout["success"] = False, True

    with pytest.raises(LeaderboardError, match="does not match what its task records score to"):
        board.submit(_tampered(random_results, flip), "cheater", [])


def test_tasks_must_tile_each_stream(board, random_results):
    def shift(d):
        d["tasks"][1]["start_step"] += 1

    with pytest.raises(LeaderboardError, match="task 1: tasks do not follow one another"):
        board.submit(_tampered(random_results, shift), "cheater", [])

    def shorten_a_timeout(d):
        next(t for t in d["tasks"] if t["timeout"])["steps"] -= 1

    with pytest.raises(LeaderboardError, match="steps is impossible with a cap of 500"):
        board.submit(_tampered(random_results, shorten_a_timeout), "cheater", [])


def test_unofficial_protocol_and_seeds_are_rejected(board, tmp_path, random_results):
    small = Protocol("ConMaze-v0", n_envs=2, steps=200, task_max_steps=50)
    evaluate(EvalSettings(AGENTS / "random_agent.py", small, tmp_path / "small"), show_progress=False)
    with pytest.raises(LeaderboardError, match="is not the official one"):
        board.submit(tmp_path / "small" / "results.json", "short", [])

    def val_seeds(d):
        d["seeds"] = d["finished_seeds"] = [s - 1_000_000 for s in d["seeds"]]

    with pytest.raises(LeaderboardError, match="not the official test seeds"):
        board.submit(_tampered(random_results, val_seeds), "val", [])


def test_bad_entries_fail_the_schema_with_entry_and_field(board, random_results):
    board.submit(random_results, "good", [])
    good = json.loads(board.path.read_text())
    cases = [
        (lambda e: e["summary"]["success_rate"].update(value=1.5), "field 'summary.success_rate.value'"),
        (lambda e: e.update(url="javascript:alert(1)"), "field 'url'"),
        (lambda e: e.pop("results_sha256"), "'results_sha256' is a required property"),
        (lambda e: e.update(results_sha256="abc"), "field 'results_sha256'"),
        (lambda e: e["protocol"].update(split="val"), "field 'protocol.split'"),
        (lambda e: e.update(extra=1), "Additional properties"),
    ]
    for edit, message in cases:
        data = copy.deepcopy(good)
        edit(data["entries"][0])
        board.path.write_text(json.dumps(data))
        with pytest.raises(LeaderboardError) as caught:
            board.load()
        assert "entry 0 ('good')" in str(caught.value) or "entry 0" in str(caught.value)
        assert message in str(caught.value)
    board.path.write_text("{ not json")
    with pytest.raises(LeaderboardError, match="is not valid JSON"):
        board.load()


def test_check_catches_a_hand_edited_entry_or_results_file(board, random_results):
    board.submit(random_results, "good", [])
    data = json.loads(board.path.read_text())
    data["entries"][0]["summary"]["spl"]["value"] = 0.5
    board.path.write_text(json.dumps(data))
    with pytest.raises(LeaderboardError, match="'entry.summary.spl.value' differs from its results file"):
        board.check()
    data["entries"][0]["summary"]["spl"]["value"] = json.loads(random_results.read_text())["summary"]["spl"]["value"]
    board.path.write_text(json.dumps(data))
    board.check()
    stored = board.directory / data["entries"][0]["results_file"]
    stored.write_text(stored.read_text().replace('"success": false', '"success": true', 1))
    with pytest.raises(LeaderboardError, match="does not match results_sha256"):
        board.check()


def test_a_failed_write_leaves_the_old_file_intact(board, random_results, monkeypatch, tmp_path):
    board.submit(random_results, "first", [])
    before = board.path.read_bytes()
    other = tmp_path / "oracle.json"
    shutil.copy(committed_results("oracle"), other)

    real_fsync = os.fsync

    def fsync_fails_on_the_leaderboard(fd):
        # The results file is written first, then the leaderboard's temporary file: that one fails.
        if Path(os.readlink(f"/proc/self/fd/{fd}")).name.startswith(f".{board.path.name}."):
            raise OSError("disk full")
        real_fsync(fd)

    with monkeypatch.context() as patch:  # the real fsync is back when the block ends, even on a failure
        patch.setattr(os, "fsync", fsync_fails_on_the_leaderboard)
        with pytest.raises(OSError, match="disk full"):
            board.submit(other, "second", [])
        assert board.path.read_bytes() == before
        assert not [p for p in board.directory.iterdir() if p.name.endswith(".tmp")]
    assert [e["name"] for e in board.check()] == ["first"]


def _ranked_entry(name, sr, spl, steps, hidden=None):
    m = lambda v: {"value": v, "ci": None}  # noqa: E731
    figures = lambda f: {"success_rate": m(f[0]), "spl": m(f[1]), "steps_to_goal": m(f[2])}  # noqa: E731
    record = None if hidden is None else {"hidden": figures(hidden)}
    return {"name": name, "summary": figures((sr, spl, steps)), "verification": record}


def test_rank_orders_by_success_then_spl_then_steps():
    entries = [
        _ranked_entry("c", 0.5, 0.4, 100),
        _ranked_entry("a", 0.7, 0.1, 300),
        _ranked_entry("b", 0.5, 0.4, 90),
        _ranked_entry("d", None, None, None),
    ]
    assert [e["name"] for e in rank(entries)] == ["a", "b", "c", "d"]


def test_rank_uses_the_hidden_figures_and_an_exact_tie_keeps_the_earlier_submission():
    honest = _ranked_entry("honest", 0.95, 0.32, 122.0, hidden=(0.93, 0.30, 132.0))
    # public figures it could not have earned, hidden ones copied from the honest agent's play
    cheat = _ranked_entry("cheat", 1.0, 0.9, 115.0, hidden=(0.93, 0.30, 132.0))
    better = _ranked_entry("better", 0.90, 0.20, 150.0, hidden=(0.94, 0.10, 200.0))
    assert [e["name"] for e in rank([honest, cheat, better])] == ["better", "honest", "cheat"]
    assert [e["name"] for e in rank([cheat, honest])] == ["cheat", "honest"]  # the order of submission decides


def test_standing_ranks_only_entries_verified_with_the_ranking_key():
    def entry(verdict=None, key="k1", privileged=False, human=False):
        record = None if verdict is None else {"verdict": verdict, "key_id": key}
        return {"verification": record, "privileged": privileged, "human": human}

    assert standing(entry("verified"), "k1") == "ranked"
    assert standing(entry("verified", key="k0"), "k1") == "awaiting re-verification"
    assert standing(entry(), "k1") == "awaiting verification"
    assert standing(entry("failed", key="k0"), "k1") == "failed"
    assert standing(entry("verified", privileged=True), "k1") == "privileged"
    assert standing(entry(privileged=True), "k1") == "privileged"
    assert standing(entry("verified", human=True), "k1") == "human"
    assert standing(entry("verified"), None) == "awaiting re-verification"  # a board that names no key ranks none


def test_cli_submit_reports_problems(board, tmp_path, capsys):
    missing = tmp_path / "missing.json"
    assert main(["submit", str(missing), "--name", "x", "--leaderboard", str(board.directory)]) == 2
    assert "cannot read results file" in capsys.readouterr().err


def test_a_run_of_an_agent_object_cannot_be_submitted(board, random_results):
    results = json.loads(random_results.read_text())
    results["agent"].update(file=None, sha256=None)  # what con_bench.evaluate_agent writes for an object
    random_results.write_text(json.dumps(results))
    with pytest.raises(LeaderboardError, match="names no agent file"):
        board.submit(random_results, "object", [])
    assert not board.path.exists()


def test_each_leaderboard_mode_is_a_subcommand_and_the_old_flags_still_work_with_a_note(tmp_path, capsys):
    copy_dir = tmp_path / "board"
    shutil.copytree(REPO_BOARD, copy_dir)
    # options before or after the subcommand's name
    assert main(["leaderboard", "--leaderboard", str(copy_dir), "show", "--env", "ConRoom-v0"]) == 0
    shown = capsys.readouterr().out
    assert "ConRoom-v0:" in shown and "ConMaze-v0:" not in shown
    assert main(["leaderboard", "--leaderboard", str(copy_dir), "--env", "ConRoom-v0"]) == 0  # show is the default
    assert capsys.readouterr().out == shown
    entries = len(json.loads((copy_dir / "leaderboard.json").read_text())["entries"])
    assert main(["leaderboard", "check", "--leaderboard", str(copy_dir)]) == 0
    checked = capsys.readouterr()
    assert f"checked {entries} entries" in checked.out and checked.err == ""
    assert main(["leaderboard", "--check", "--leaderboard", str(copy_dir)]) == 0
    old = capsys.readouterr()
    assert old.out == checked.out and "--check is now 'con-bench leaderboard check'" in old.err
    assert main(["leaderboard", "migrate", "--leaderboard", str(copy_dir)]) == 0
    assert "already in schema version" in capsys.readouterr().out
    assert main(["leaderboard", "--migrate", "--check", "--leaderboard", str(copy_dir)]) == 0
    both = capsys.readouterr()
    assert "already in schema version" in both.out and f"checked {entries} entries" in both.out
    assert "--migrate is now" in both.err and "--check is now" in both.err
    for mode in (["attach", "record.json"], ["rotate-key"]):
        assert main(["leaderboard", *mode, "--leaderboard", str(copy_dir)]) == 2
        assert f"{mode[0]} needs the maintainers' key (--key-file)" in capsys.readouterr().err
    assert main(["leaderboard", "check", "--leaderboard", str(tmp_path / "none")]) == 2
    assert "none" in capsys.readouterr().err
