"""Memory on the board: the paired comparison, the endless-style score (goals per 1000 steps), the
memory dividend that verify measures on the hidden scenes, and paired figures in compare."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.results import load_results, with_current_scores
from con_bench.evaluation.scoring import GOALS_RATE, paired_comparison, score
from con_bench.leaderboard.board import Leaderboard, LeaderboardError, check_results, check_verification
from con_bench.leaderboard.integrity import signature_valid
from con_bench.leaderboard.verify import VerifySettings, verify
from tests.helpers import evaluate_quietly, write_agent

AGENTS = Path(__file__).resolve().parent.parent / "agents"
REPO_BOARD = AGENTS.parent / "leaderboard"
KEY = b"test key: never a maintainers' key"
PROTOCOL = Protocol("ConMaze-v0", split="test", n_envs=3, steps=300, task_max_steps=100)


def task(seed, index, start, steps, success, shortest=5):
    return {
        "env_seed": seed,
        "task_index": index,
        "goal": index % 3,
        "goal_text": "",
        "start_step": start,
        "steps": steps,
        "success": success,
        "timeout": not success,
        "shortest_path_length": shortest,
        "cut_off": False,
    }


def one_task_per_scene(steps_per_scene, success=True):
    return [task(seed, 0, 0, steps, success) for seed, steps in enumerate(steps_per_scene)]


# -- the paired bootstrap on hand-made per-scene figures ------------------------------------------


def test_a_constant_shift_per_scene_is_exact_in_the_paired_ci_and_hidden_in_the_unpaired_ones():
    # Scenes differ a lot (10 to 400 steps); the other run is 5 steps slower on every one of them.
    base = [10, 40, 90, 160, 250, 400]
    kept, wiped = one_task_per_scene(base), one_task_per_scene([s + 5 for s in base])
    seeds = list(range(len(base)))
    paired = paired_comparison(kept, wiped, seeds, stream_steps=1000)
    steps = paired["steps_to_goal"]
    assert steps["reference"] == pytest.approx(np.mean(base)) and steps["other"] == pytest.approx(np.mean(base) + 5)
    assert steps["difference"] == {"value": 5.0, "ci": [5.0, 5.0]}  # the scene spread cancels
    assert steps["ratio"]["value"] == pytest.approx((sum(base) + 30) / sum(base), abs=1e-6)
    low, high = steps["ratio"]["ci"]
    assert 1.0 < low <= steps["ratio"]["value"] <= high
    # Each run's own interval is far wider than the shift: unpaired, the two would look alike.
    own = [score(run, seeds, 1000)["summary"]["steps_to_goal"]["ci"] for run in (kept, wiped)]
    assert own[0][1] - own[0][0] > 100 and own[0][1] > own[1][0]
    assert paired["success_rate"]["difference"] == {"value": 0.0, "ci": [0.0, 0.0]}


def test_paired_success_and_goal_rates_by_hand():
    # Scene 0: both runs reach 2 goals; scene 1: kept reaches 2, wiped 1 (its second task times out).
    kept = [task(0, 0, 0, 10, True), task(0, 1, 10, 10, True), task(1, 0, 0, 10, True), task(1, 1, 10, 10, True)]
    wiped = [task(0, 0, 0, 10, True), task(0, 1, 10, 10, True), task(1, 0, 0, 10, True), task(1, 1, 10, 90, False)]
    paired = paired_comparison(kept, wiped, [0, 1], stream_steps=100)
    assert paired["success_rate"]["reference"] == 1.0 and paired["success_rate"]["other"] == 0.75
    assert paired["success_rate"]["difference"]["value"] == -0.25
    # goals per 1000 steps: 4 goals in 2 x 100 steps = 20; 3 goals = 15
    goals = paired[GOALS_RATE]
    assert (goals["reference"], goals["other"], goals["difference"]["value"]) == (20.0, 15.0, -5.0)
    assert goals["ratio"]["value"] == 0.75
    low, high = goals["difference"]["ci"]
    assert -10.0 <= low <= -5.0 <= high <= 0.0  # resamples hold scene 1 zero, one or two times
    assert paired["spl"]["difference"]["value"] == pytest.approx((0.5 * 3 + 0) / 4 - 0.5)


def test_paired_comparison_refuses_tasks_of_other_scenes():
    with pytest.raises(ValueError, match="env seeds not in the run"):
        paired_comparison(one_task_per_scene([10]), one_task_per_scene([10, 20]), [0], 100)


def test_goals_per_1000_steps_in_the_summary_and_along_the_stream():
    # One stream of 1000 steps: goals reached at steps 100 and 300 (first bin), 600 (second bin).
    tasks = [task(7, 0, 0, 100, True), task(7, 1, 100, 200, True), task(7, 2, 300, 300, True)]
    tasks.append(task(7, 3, 600, 400, False))
    scored = score(tasks, [7], stream_steps=1000, context_bin=500)
    assert scored["summary"][GOALS_RATE]["value"] == 3.0
    assert [b[GOALS_RATE]["value"] for b in scored["curves"]["by_context"]] == [4.0, 2.0]


# -- old results files and boards --------------------------------------------------------------------


def _committed(name: str) -> Path:
    board = json.loads((REPO_BOARD / "leaderboard.json").read_text())
    entry = next(e for e in board["entries"] if e["env_id"] == "ConMaze-v0" and e["name"] == name)
    return REPO_BOARD / entry["results_file"]


def test_a_results_file_made_before_the_goal_rate_still_checks_and_gains_it():
    path = _committed("random")
    results = load_results(path)
    assert GOALS_RATE not in results["summary"]  # written before the figure existed
    check_results(results, str(path))
    current = with_current_scores(results)
    assert current["summary"][GOALS_RATE]["value"] > 0
    assert {k: v for k, v in current["summary"].items() if k != GOALS_RATE} == results["summary"]
    # A figure the file holds must still be right: a changed one is refused.
    forged = copy.deepcopy(current)
    forged["summary"][GOALS_RATE]["value"] += 1
    with pytest.raises(LeaderboardError, match="goals_per_1000_steps"):
        check_results(forged, "forged")


def test_a_version_3_board_is_read_as_version_4_with_its_entries_rescored(tmp_path):
    board_dir = tmp_path / "board"
    (board_dir / "results").mkdir(parents=True)
    data = json.loads((REPO_BOARD / "leaderboard.json").read_text())
    entries = [e for e in data["entries"] if e["env_id"] == "ConMaze-v0"][:2]
    for entry in entries:
        (board_dir / entry["results_file"]).write_bytes((REPO_BOARD / entry["results_file"]).read_bytes())
        del entry["summary"][GOALS_RATE]
        for b in entry["curve"]:
            del b[GOALS_RATE]
    (board_dir / "schema.json").write_bytes((REPO_BOARD / "schema.json").read_bytes())
    (board_dir / "leaderboard.json").write_text(
        json.dumps({"schema_version": 3, "ranking_key_id": data["ranking_key_id"], "entries": entries})
    )
    board = Leaderboard(board_dir)
    loaded = board.check()
    assert board.migrated and all(GOALS_RATE in e["summary"] for e in loaded)
    assert board.migrate() and json.loads((board_dir / "leaderboard.json").read_text())["schema_version"] == 4
    (board_dir / entries[0]["results_file"]).unlink()
    old = json.loads((board_dir / "leaderboard.json").read_text())
    old["schema_version"] = 3
    del old["entries"][0]["summary"][GOALS_RATE]
    (board_dir / "leaderboard.json").write_text(json.dumps(old))
    with pytest.raises(LeaderboardError, match="is missing, so the version-3 entry"):
        Leaderboard(board_dir).load()


# -- the memory dividend in verify -------------------------------------------------------------------


def _run_and_verify(tmp_path, agent: Path):
    results_path = tmp_path / "run" / "results.json"
    evaluate_quietly(agent, PROTOCOL, tmp_path / "run")
    return results_path, verify(VerifySettings(results_path, agent, KEY), show_progress=False)


@pytest.mark.slow
def test_a_memoryless_agent_shows_no_dividend(tmp_path):
    _, record = _run_and_verify(tmp_path, AGENTS / "random_agent.py")
    memory = record["memory"]
    assert memory["measured"] and memory["wipe"] == "reset"  # a single-stream agent without forget()
    ratio = memory["paired"]["steps_to_goal"]["ratio"]
    assert ratio["ci"][0] <= 1.0 <= ratio["ci"][1]
    difference = memory["paired"]["success_rate"]["difference"]
    assert difference["ci"][0] <= 0.0 <= difference["ci"][1]
    assert memory["paired"]["steps_to_goal"]["reference"] == record["hidden"]["steps_to_goal"]["value"]
    assert memory["wiped"]["environments"] == record["hidden"]["environments"] == PROTOCOL.n_envs


@pytest.mark.slow
def test_an_agent_that_remembers_where_goals_are_shows_a_dividend_and_the_record_is_signed(tmp_path):
    results_path, record = _run_and_verify(tmp_path, AGENTS / "exploring_expert.py")
    memory = record["memory"]
    assert memory["wipe"] == "forget"
    assert memory["paired"]["steps_to_goal"]["ratio"]["ci"][0] > 1.0  # wiped, it searches again
    assert memory["paired"][GOALS_RATE]["difference"]["ci"][1] < 0.0
    assert GOALS_RATE in record["hidden"] and signature_valid(record, KEY)

    official = json.loads(results_path.read_text())
    entry = {"verification": record, "results_sha256": record["results_sha256"]}
    entry.update(agent_sha256=record["agent_sha256"], env_id=record["env_id"], summary=official["summary"])
    assert check_verification(entry, "entry", KEY) is None
    # The dividend is under the signature: a better-looking one is refused with the key ...
    tampered = copy.deepcopy(entry)
    tampered["verification"]["memory"]["paired"]["steps_to_goal"]["ratio"]["value"] = 3.0
    with pytest.raises(LeaderboardError, match="signature is not valid"):
        check_verification(tampered, "entry", KEY)
    # ... and one whose figures are not the hidden run's is refused even without it.
    tampered["verification"]["memory"]["paired"]["steps_to_goal"]["reference"] = 1.0
    with pytest.raises(LeaderboardError, match="memory.paired.steps_to_goal.reference"):
        check_verification(tampered, "entry")


BATCHED_WITHOUT_FORGET = """
import numpy as np

class Batched:
    name = "batched without forget"

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        return int(self.rng.integers(3))

    def act_batch(self, observations, infos):
        return self.rng.integers(3, size=len(infos))


def make_agent(spec):
    return Batched()
"""


@pytest.mark.slow
def test_a_batched_agent_without_forget_is_verified_with_its_dividend_not_measured(tmp_path, capsys):
    agent = write_agent(tmp_path, "batched", BATCHED_WITHOUT_FORGET)
    results_path = tmp_path / "run" / "results.json"
    evaluate_quietly(agent, PROTOCOL, tmp_path / "run")
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    out = tmp_path / "record.json"
    argv = ["verify", str(results_path), "--agent", str(agent), "--key-file", str(key_file), "--out", str(out)]
    main(argv)
    record = json.loads(out.read_text())
    assert record["memory"]["measured"] is False
    assert "no forget(streams) method" in record["memory"]["reason"]
    assert "memory dividend: not measured (agent" in capsys.readouterr().out


# -- compare pairs runs on the same scenes ------------------------------------------------------------


@pytest.mark.slow
def test_compare_pairs_runs_on_the_same_scenes_and_names_those_that_are_not(tmp_path, capsys):
    agent = AGENTS / "exploring_expert.py"
    evaluate_quietly(agent, PROTOCOL, tmp_path / "kept")
    from con_bench.evaluation.forgetting import ForgetSchedule

    evaluate_quietly(agent, PROTOCOL, tmp_path / "wiped", forget=ForgetSchedule(at_task_start=True))
    other_scenes = Protocol("ConMaze-v0", split="test", n_envs=2, steps=300, task_max_steps=100)
    evaluate_quietly(agent, other_scenes, tmp_path / "fewer")
    runs = [str(tmp_path / name / "results.json") for name in ("kept", "wiped", "fewer")]
    assert main(["compare", *runs, "--out", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    kept, wiped = (load_results(path) for path in runs[:2])
    expected = paired_comparison(kept["tasks"], wiped["tasks"], kept["seeds"], PROTOCOL.steps)["steps_to_goal"]
    assert expected["ratio"]["ci"][0] > 1.0
    paired_rows = out.split("paired against")[1].split("not paired")[0]
    wiped_row = next(line for line in paired_rows.splitlines() if "wiped" in line)
    low, high = expected["ratio"]["ci"]
    assert f"{expected['ratio']['value']:.3f} [{low:.3f}, {high:.3f}]" in wiped_row
    assert f"+{expected['difference']['value']:.1f}" in wiped_row
    assert "not paired (not on the same scenes" in out and "fewer" in out.split("not paired")[1]
    assert "different scenes" in out
