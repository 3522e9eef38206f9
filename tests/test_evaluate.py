"""End-to-end runs of the evaluator on small settings."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from con_bench.agent import AgentError
from con_bench.cli import main
from con_bench.envs.splits import Protocol, split_seeds
from con_bench.evaluation.evaluator import EvaluationError
from con_bench.evaluation.results import ResultsError, load_results
from tests.helpers import evaluate_quietly, without_run, write_agent

AGENTS = Path(__file__).resolve().parent.parent / "agents"
SMALL = Protocol("ConMaze-v0", n_envs=3, steps=400, task_max_steps=100)


def run(agent, out, protocol=SMALL, **kwargs):
    return evaluate_quietly(agent, protocol, out, **kwargs)


def test_oracle_is_perfect_and_results_are_complete(tmp_path):
    results = run(AGENTS / "oracle.py", tmp_path / "oracle")
    summary = results["summary"]
    assert summary["success_rate"]["value"] == 1.0 and summary["spl"]["value"] == 1.0
    assert results["complete"] and results["agent"]["privileged"]
    assert results["seeds"] == split_seeds("test", 3) and not results["official_protocol"]
    on_disk = load_results(tmp_path / "oracle" / "results.json")
    assert without_run(on_disk) == without_run(results)
    for name in ("success_vs_context.png", "steps_vs_context.png", "steps_vs_prior_visits.png"):
        assert (tmp_path / "oracle" / name).stat().st_size > 1000
    task = results["tasks"][0]
    assert set(task) >= {
        "env_seed",
        "task_index",
        "goal",
        "start_step",
        "steps",
        "success",
        "timeout",
        "shortest_path_length",
        "cut_off",
    }


def test_random_is_far_below_the_exploring_expert(tmp_path):
    random = run(AGENTS / "random_agent.py", tmp_path / "random")["summary"]
    expert = run(AGENTS / "exploring_expert.py", tmp_path / "expert")["summary"]
    assert expert["success_rate"]["value"] >= 0.95
    assert random["success_rate"]["value"] < 0.5 * expert["success_rate"]["value"]
    assert random["steps_to_goal"]["value"] > 3 * expert["steps_to_goal"]["value"]


def test_same_agent_same_seeds_identical_results(tmp_path):
    a = run(AGENTS / "random_agent.py", tmp_path / "a")
    b = run(AGENTS / "random_agent.py", tmp_path / "b")
    assert without_run(a) == without_run(b)


def test_two_workers_equal_one(tmp_path):
    one = run(AGENTS / "random_agent.py", tmp_path / "one", workers=1)
    two = run(AGENTS / "random_agent.py", tmp_path / "two", workers=2)
    assert without_run(one) == without_run(two)
    assert two["run"]["workers"] == 2


def test_resume_after_a_torn_journal_equals_an_uninterrupted_run(tmp_path):
    full = run(AGENTS / "random_agent.py", tmp_path / "full")
    out = tmp_path / "resumed"
    run(AGENTS / "random_agent.py", out)
    journal = out / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    journal.write_text(lines[0] + lines[1] + lines[2][: len(lines[2]) // 2])  # died writing stream 2
    (out / "results.json").unlink()
    resumed = run(AGENTS / "random_agent.py", out)
    assert without_run(resumed) == without_run(full)
    assert len(journal.read_text().splitlines()) == 4


SLOW_AGENT = """
import time
class Slow:
    def reset(self, seed=None):
        pass
    def act(self, observation, info):
        time.sleep(0.002)
        return 0 if info["stream_step"] % 3 else 1
def make_agent(spec):
    return Slow()
"""


def test_resume_after_a_killed_run_equals_an_uninterrupted_run(tmp_path):
    agent = write_agent(tmp_path, "slow", SLOW_AGENT)
    args = [str(agent), "--n-envs", "4", "--steps", "250", "--task-max-steps", "60"]
    out = tmp_path / "killed"
    process = subprocess.Popen(
        [sys.executable, "-m", "con_bench.cli", "evaluate", *args, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    journal = out / "journal.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not journal.exists() or len(journal.read_text().splitlines()) < 2):
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    finished_before = len(journal.read_text().splitlines()) - 1
    assert 1 <= finished_before < 4 and not (out / "results.json").exists()
    assert main(["evaluate", *args, "--out", str(out)]) == 0
    assert main(["evaluate", *args, "--out", str(tmp_path / "clean")]) == 0
    resumed, clean = load_results(out / "results.json"), load_results(tmp_path / "clean" / "results.json")
    assert without_run(resumed) == without_run(clean)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_crashing_agent_is_stopped_with_a_clear_message_and_keeps_partial_results(tmp_path, workers):
    agent = write_agent(
        tmp_path,
        "crashes",
        """
        from con_bench.agent.seeding import agent_seed
        class Crashes:
            def reset(self, seed=None):
                self.seed = seed
            def act(self, observation, info):
                if self.seed == agent_seed(2000001) and info["stream_step"] == 57:
                    return 1 // 0
                return 0
        def make_agent(spec):
            return Crashes()
    """,
    )
    out = tmp_path / "crash"
    with pytest.raises(EvaluationError) as caught:
        run(agent, out, workers=workers)
    message = str(caught.value)
    assert str(agent) in message and "env seed 2000001" in message and "step 57" in message
    assert "ZeroDivisionError" in message and "crashes.py:8 in act" in message
    partial = load_results(out / "results.json")
    assert not partial["complete"] and 2000000 in partial["finished_seeds"]
    assert 2000001 not in partial["finished_seeds"]
    assert partial["error"] and partial["summary"]["tasks"] > 0


def test_an_agent_returning_a_bad_action_is_stopped(tmp_path):
    agent = write_agent(
        tmp_path,
        "bad_action",
        """
        def make_agent(spec):
            class Bad:
                def reset(self):
                    pass
                def act(self, observation, info):
                    return 7 if info["stream_step"] == 3 else 0
            return Bad()
    """,
    )
    with pytest.raises(EvaluationError, match=r"env seed 2000000 at stream step 3: returned invalid action 7"):
        run(agent, tmp_path / "bad")
    assert not load_results(tmp_path / "bad" / "results.json")["complete"]


def test_a_hanging_agent_hits_the_step_time_limit(tmp_path):
    agent = write_agent(
        tmp_path,
        "hangs",
        """
        import time
        def make_agent(spec):
            class Hangs:
                def reset(self):
                    pass
                def act(self, observation, info):
                    if info["stream_step"] == 5:
                        time.sleep(30)
                    return 0
            return Hangs()
    """,
    )
    start = time.time()
    with pytest.raises(EvaluationError, match=r"step 5: exceeded the per-step time limit of 0.5 s"):
        run(agent, tmp_path / "hang", step_time_limit=0.5)
    assert time.time() - start < 20


@pytest.mark.parametrize(
    "body, message",
    [
        ("x = 1\n", "defines no make_agent"),
        ("def make_agent(spec:\n", "failed to import: SyntaxError"),
        ("def make_agent(spec):\n    return object()\n", "has no reset"),
        (
            "def make_agent(spec):\n    raise RuntimeError('no checkpoint')\n",
            "make_agent.*raised RuntimeError: no checkpoint",
        ),
    ],
)
def test_malformed_agent_files(tmp_path, body, message):
    with pytest.raises(AgentError, match=message):
        run(write_agent(tmp_path, "broken", body), tmp_path / "out")


def test_missing_agent_file(tmp_path):
    with pytest.raises(AgentError, match="does not exist"):
        run(tmp_path / "nope.py", tmp_path / "out")


def test_agents_see_public_info_only_unless_privileged(tmp_path):
    body = """
        from con_bench.envs.task_stream import PUBLIC_INFO_KEYS
        class Checks:
            privileged = {privileged}
            def reset(self):
                pass
            def act(self, observation, info):
                expected = set(PUBLIC_INFO_KEYS) | ({{"privileged"}} if self.privileged else set())
                assert set(info) == expected, sorted(info)
                return 0
        def make_agent(spec):
            return Checks()
    """
    small = Protocol("ConMaze-v0", n_envs=1, steps=50, task_max_steps=20)
    public = run(write_agent(tmp_path, "public", body.format(privileged=False)), tmp_path / "p", protocol=small)
    privileged = run(write_agent(tmp_path, "priv", body.format(privileged=True)), tmp_path / "q", protocol=small)
    assert public["complete"] and not public["agent"]["privileged"]
    assert privileged["complete"] and privileged["agent"]["privileged"]


def test_batched_agent_matches_the_unbatched_one(tmp_path):
    agent = write_agent(
        tmp_path,
        "batched_oracle",
        """
        from con_bench.envs.experts import OracleExpert
        class BatchedOracle:
            privileged = True
            name = "oracle"
            def reset(self):
                self.experts = None
            def act(self, observation, info):
                raise AssertionError("the evaluator should use act_batch")
            def act_batch(self, observations, infos):
                if self.experts is None:
                    self.experts = [OracleExpert() for _ in infos]
                return [e.act({k: v[i] for k, v in observations.items()}, info)
                        for i, (e, info) in enumerate(zip(self.experts, infos))]
        def make_agent(spec):
            return BatchedOracle()
    """,
    )
    batched = run(agent, tmp_path / "batched")
    single = run(AGENTS / "oracle.py", tmp_path / "single")
    assert batched["agent"]["batched"] and not single["agent"]["batched"]
    assert batched["tasks"] == single["tasks"] and batched["summary"] == single["summary"]


def test_resuming_with_another_agent_is_refused(tmp_path):
    run(AGENTS / "oracle.py", tmp_path / "out")
    with pytest.raises(ResultsError, match="holds a run with another"):
        run(AGENTS / "random_agent.py", tmp_path / "out")


def test_cli_evaluate_and_compare(tmp_path, capsys):
    args = ["--n-envs", "2", "--steps", "300", "--task-max-steps", "100"]
    assert main(["evaluate", str(AGENTS / "oracle.py"), *args, "--out", str(tmp_path / "a")]) == 0
    assert (
        main(["evaluate", str(AGENTS / "random_agent.py"), *args, "--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    )
    out = capsys.readouterr().out
    assert "oracle" in out and "SR [95% CI]" in out and "by context length" in out and "revisit gain" in out
    assert (
        main(
            [
                "compare",
                str(tmp_path / "a/results.json"),
                str(tmp_path / "b/results.json"),
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "oracle" in out and "random" in out
    assert (tmp_path / "c" / "success_vs_context.png").exists()


def test_cli_reports_corrupt_results_files(tmp_path, capsys):
    bad = tmp_path / "results.json"
    bad.write_text("{not json")
    assert main(["compare", str(bad), "--out", str(tmp_path / "c")]) == 2
    assert "is not valid JSON" in capsys.readouterr().err
    bad.write_text(json.dumps({"format": "con-bench-results", "format_version": 1, "agent": {}}))
    assert main(["compare", str(bad), "--out", str(tmp_path / "c")]) == 2
    assert "field 'env'" in capsys.readouterr().err


def test_cli_rejects_bad_protocol_arguments(capsys):
    assert main(["evaluate", str(AGENTS / "oracle.py"), "--n-envs", "5000"]) == 2
    assert "cannot take 5000" in capsys.readouterr().err
    assert main(["evaluate", str(AGENTS / "oracle.py"), "--env", "Nope-v0"]) == 2


def test_batched_groups_do_not_depend_on_workers(tmp_path):
    agent = write_agent(
        tmp_path,
        "batched_random",
        """
        import numpy as np
        class BatchedRandom:
            def reset(self, seeds):
                self.rngs = [np.random.default_rng(s) for s in seeds]
            def act(self, observation, info):
                raise AssertionError("the evaluator should use act_batch")
            def act_batch(self, observations, infos):
                assert len(infos) == len(self.rngs) == 2
                return [int(r.integers(3)) for r in self.rngs]
        def make_agent(spec):
            return BatchedRandom()
        """,
    )
    protocol = Protocol("ConMaze-v0", n_envs=4, steps=150, task_max_steps=50)
    one = run(agent, tmp_path / "one", protocol=protocol, batch_size=2)
    two = run(agent, tmp_path / "two", protocol=protocol, batch_size=2, workers=2)
    assert without_run(one) == without_run(two) and one["agent"]["batch_size"] == 2
    unbatched = run(AGENTS / "random_agent.py", tmp_path / "plain", protocol=protocol)
    assert [t["steps"] for t in one["tasks"]] == [t["steps"] for t in unbatched["tasks"]]
