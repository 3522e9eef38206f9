"""The Python entry point (con_bench.evaluate_agent), protocol defaults, and what the tables print."""

import json
from pathlib import Path

import pytest

import con_bench
from con_bench.agent import AgentError
from con_bench.cli import main
from con_bench.envs.splits import OFFICIAL, Protocol
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS
from con_bench.evaluation.evaluator import EvaluationError, build_results
from con_bench.evaluation.plots import plot_runs
from con_bench.evaluation.report import MIN_CI_ENVIRONMENTS, context_table, results_table, rollout_summary
from con_bench.evaluation.results import ResultsError
from con_bench.streams.runner import TaskRecord
from tests.helpers import load_module

AGENTS = Path(__file__).resolve().parent.parent / "agents"
SMALL = {"n_envs": 2, "steps": 300, "task_max_steps": 40}  # short tasks: many of them, random outcomes


def make_agent_from(path: Path, spec):
    return load_module(path, f"agent_{path.stem}").make_agent(spec)


def test_the_python_api_gives_the_cli_records_for_a_file_and_for_an_object(tmp_path, capsys):
    cli_args = ["--n-envs", "2", "--steps", "300", "--task-max-steps", "40", "--out", str(tmp_path / "cli")]
    assert main(["evaluate", str(AGENTS / "random_agent.py"), *cli_args]) == 0
    capsys.readouterr()
    cli = json.loads((tmp_path / "cli" / "results.json").read_text())

    from_file = con_bench.evaluate_agent(AGENTS / "random_agent.py", "ConMaze-v0", **SMALL)
    agent = make_agent_from(AGENTS / "random_agent.py", con_bench.make_spec("ConMaze-v0", **SMALL))
    from_object = con_bench.evaluate_agent(agent, "ConMaze-v0", **SMALL)

    assert len(cli["tasks"]) > 10 and len({t["success"] for t in cli["tasks"]}) == 2  # the draws matter
    for results in (from_file, from_object):
        # The random agent is seeded only through reset(seed=...): equal records mean equal derived seeds.
        assert results["tasks"] == cli["tasks"]
        assert results["summary"] == cli["summary"] and results["protocol"] == cli["protocol"]
    assert from_file["agent"] == cli["agent"]
    assert from_object["agent"]["file"] is None and from_object["agent"]["sha256"] is None
    assert from_object["agent"]["name"] == cli["agent"]["name"]


def test_the_python_api_defaults_to_the_official_protocol_and_writes_only_when_asked(tmp_path):
    class Forward:
        def reset(self, seed=None):
            pass

        def act(self, observation, info):
            return 0

    spec = con_bench.make_spec("ConMaze-v0")
    assert spec.protocol == OFFICIAL["ConMaze-v0"]
    results = con_bench.evaluate_agent(Forward(), "ConMaze-v0", n_envs=1, steps=20, out_dir=tmp_path / "run")
    assert results["protocol"] == {**OFFICIAL["ConMaze-v0"].to_dict(), "n_envs": 1, "steps": 20}
    assert json.loads((tmp_path / "run" / "results.json").read_text())["tasks"] == results["tasks"]
    assert (tmp_path / "run" / "journal.jsonl").exists()
    with pytest.raises(ResultsError, match="cannot resume"):  # nothing tells one object from another
        con_bench.evaluate_agent(Forward(), "ConMaze-v0", n_envs=1, steps=20, out_dir=tmp_path / "run")


def test_an_agent_object_gets_the_evaluators_guard():
    seen_keys = set()

    class Peeking:
        def reset(self):
            pass

        def act(self, observation, info):
            seen_keys.update(info)
            return 7 if info["stream_step"] == 5 else 0

    with pytest.raises(EvaluationError, match=r"agent object Peeking .*stream step 5: returned invalid action 7") as e:
        con_bench.evaluate_agent(Peeking(), "ConMaze-v0", n_envs=1, steps=50)
    assert seen_keys == set(PUBLIC_INFO_KEYS)
    assert "out_dir" in str(e.value) and e.value.results["complete"] is False


def test_an_agent_object_needs_one_worker_and_an_instance():
    agent = make_agent_from(AGENTS / "random_agent.py", con_bench.make_spec("ConMaze-v0", **SMALL))
    with pytest.raises(ValueError, match="workers must be 1, got 2"):
        con_bench.evaluate_agent(agent, "ConMaze-v0", workers=2, **SMALL)
    with pytest.raises(AgentError, match="RandomAgent is a class"):
        con_bench.evaluate_agent(type(agent), "ConMaze-v0", **SMALL)
    with pytest.raises(AgentError, match=r"agent object object has no reset\(\) method"):
        con_bench.evaluate_agent(object(), "ConMaze-v0", **SMALL)
    with pytest.raises(ValueError, match="no official protocol"):
        con_bench.evaluate_agent(agent, "Nope-v0")


def test_protocol_fields_left_out_come_from_the_envs_official_protocol():
    assert Protocol("ConRoom-v0").task_max_steps == 1000
    assert Protocol("ConRoom-v0", n_envs=2, steps=300).task_max_steps == 1000
    assert Protocol("ConMaze-v0", n_envs=2).task_max_steps == 500
    # The official protocols themselves are the paper's, field for field.
    for env_id, cap in (("ConMaze-v0", 500), ("ConRoom-v0", 1000)):
        assert OFFICIAL[env_id].to_dict() == {
            "env_id": env_id,
            "split": "test",
            "n_envs": 16,
            "steps": 5000,
            "task_max_steps": cap,
            "seed_offset": 0,
        }
    assert Protocol("ConRoom-v0", "val", 3, 100, 50, 2).to_dict()["task_max_steps"] == 50
    with pytest.raises(ValueError, match="'Other-v0' has no official protocol.*task_max_steps"):
        Protocol("Other-v0", "test", 1, 100)


def test_a_single_environment_table_prints_no_interval(tmp_path, capsys):
    args = ["--n-envs", "1", "--steps", "200", "--task-max-steps", "50", "--out", str(tmp_path / "one")]
    assert main(["evaluate", str(AGENTS / "oracle.py"), *args]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("oracle"))
    assert "1.000" in row and "[" not in row and "no CI: 1 env" in row
    assert "by context length" in out and not any("[" in line for line in out.splitlines() if "tasks  SR" in line)
    # Only the printing changes: the results file keeps the scorer's interval.
    stored = json.loads((tmp_path / "one" / "results.json").read_text())
    assert stored["summary"]["success_rate"]["ci"] == [1.0, 1.0]


def synthetic_run(env_id="ConMaze-v0", n_envs=1, name="walker", file="walker.py", sha="a" * 64):
    protocol = Protocol(env_id, n_envs=n_envs, steps=100, task_max_steps=50)
    seeds = protocol.seeds()
    finished = {
        s: [
            TaskRecord(s, k, 0, "go to it", 20 * k, 20, (s + k) % 3 != 0, (s + k) % 3 == 0, 10).to_dict()
            for k in range(5)
        ]
        for s in seeds
    }
    agent = {"name": name, "file": file, "sha256": sha, "privileged": False, "batched": False, "batch_size": None}
    return build_results(agent, env_id, protocol, seeds, finished, None)


def test_intervals_are_printed_from_the_minimum_number_of_environments():
    few, enough = synthetic_run(n_envs=MIN_CI_ENVIRONMENTS - 1), synthetic_run(n_envs=MIN_CI_ENVIRONMENTS)
    assert "[" not in results_table([few]).splitlines()[2] and "no CI" in results_table([few])
    assert "[" in results_table([enough]).splitlines()[2] and "no CI" not in results_table([enough])
    assert "no CI" in context_table(few) and "[" in context_table(enough)


def test_compare_tells_runs_apart_and_refuses_mixed_envs(tmp_path, capsys):
    runs = {
        "a": synthetic_run(file="walker.py"),
        "b": synthetic_run(file="walker_v2.py", sha="b" * 64),
        "c": synthetic_run(file="walker.py"),  # the same file again: only the folder tells it apart
        "room": synthetic_run("ConRoom-v0"),
    }
    paths = {}
    for folder, results in runs.items():
        paths[folder] = tmp_path / folder / "results.json"
        paths[folder].parent.mkdir()
        paths[folder].write_text(json.dumps(results))

    assert main(["compare", str(paths["a"]), str(paths["b"]), str(paths["c"]), "--out", str(tmp_path / "p")]) == 0
    labels = [line.split("  ")[0] for line in capsys.readouterr().out.splitlines()[2:5]]
    assert len(set(labels)) == 3 and "walker_v2.py" in labels[1] and str(tmp_path / "c") in labels[2]

    assert main(["compare", str(paths["a"]), str(paths["room"]), "--out", str(tmp_path / "q")]) == 2
    err = capsys.readouterr().err
    assert "different envs" in err and "ConMaze-v0" in err and "ConRoom-v0" in err
    assert not (tmp_path / "q").exists()
    with pytest.raises(ValueError, match="different envs"):
        plot_runs([runs["a"], runs["room"]], tmp_path / "r")


def test_the_rollout_summary_prints_only_what_was_measured():
    def tasks(n):
        return [TaskRecord(0, k, 0, "go", 10 * k, 10 + k, True, False, 5) for k in range(n)]

    short = rollout_summary(tasks(3))
    assert "nan" not in short and "9+" not in short and "steps on task 0: 10" in short
    assert "on tasks 9+: 20.0" in rollout_summary(tasks(12))  # tasks 9, 10, 11 took 19, 20, 21 steps


def test_the_documented_signature_is_the_functions():
    import inspect

    text = (Path(__file__).resolve().parent.parent / "docs" / "evaluation.md").read_text()
    documented = text[text.index("evaluate_agent(agent, env_id, *,") : text.index(") -> dict")]
    pairs = dict(item.strip().split("=") for item in documented.split(",") if "=" in item)
    parameters = inspect.signature(con_bench.evaluate_agent).parameters
    keyword = {name: str(p.default) for name, p in parameters.items() if p.kind is p.KEYWORD_ONLY}
    assert pairs == keyword
