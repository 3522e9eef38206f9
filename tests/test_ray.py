"""--backend ray: the same bytes as the local pool, resuming, a worker lost mid-stream, an agent's own error."""

import hashlib
import json
import os
import re
from pathlib import Path

import pytest

from con_bench.agent.seeding import agent_seed
from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvaluationError
from con_bench.training.datasets import GenerateSettings, generate, manifest_sha256
from tests.helpers import evaluate_quietly

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow  # a local Ray cluster takes seconds to start and to start its workers

PROTOCOL = Protocol("ConMaze-v0", "test", n_envs=3, steps=150, task_max_steps=500)

AGENT = """
import os
from pathlib import Path

import numpy as np

LOG = Path(__file__).with_suffix(".resets")  # one line per stream started: what ran, and how often
# Written by a test: "<agent seed> <step> <marker file>": the process dies there once (the marker says
# it did), as a machine lost mid-job would. The same file with or without it, so its hash is the same.
KILL = Path(__file__).with_suffix(".kill")


def die_here_once(seed, step):
    if not KILL.exists():
        return
    want_seed, want_step, marker = KILL.read_text().split(maxsplit=2)
    if seed != int(want_seed) or step != int(want_step):
        return
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return
    os._exit(70)


class Agent:
    def __init__(self, n):
        self.n = n

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.seed, self.steps = seed, 0
        with open(LOG, "a") as log:
            log.write(f"{seed}\\n")
        die_here_once(seed, 0)

    def act(self, observation, info):
        self.steps += 1
        die_here_once(self.seed, self.steps)
        return int(self.rng.integers(self.n))


class Batched(Agent):
    def reset(self, seeds=None):
        self.rngs = [np.random.default_rng(s) for s in seeds]
        with open(LOG, "a") as log:
            log.write(f"{seeds}\\n")

    def act_batch(self, observations, infos):
        return np.array([r.integers(self.n) for r in self.rngs])


def make_agent(spec):
    return {kind}(spec.action_space.n)
"""


@pytest.fixture(scope="module", autouse=True)
def cluster():
    # Small: the machine is shared, and the test data are a few MB.
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False)
    yield
    ray.shutdown()


def _agent(folder: Path, kind: str = "Agent") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{kind.lower()}_agent.py"
    path.write_text(AGENT.replace("{kind}", kind))
    return path


def _starts(agent: Path) -> list[str]:
    log = agent.with_suffix(".resets")
    return log.read_text().splitlines() if log.exists() else []


def _evaluate(agent: Path, out: Path, **settings) -> dict:
    return evaluate_quietly(agent, PROTOCOL, out, **settings)


@pytest.mark.parametrize("kind", ["Agent", "Batched"])
def test_ray_writes_the_records_and_summary_of_one_worker_and_resumes_only_what_is_missing(tmp_path, kind):
    agent = _agent(tmp_path / "agent", kind)
    local = _evaluate(agent, tmp_path / "local", batch_size=2)
    on_ray = _evaluate(agent, tmp_path / "ray", backend="ray", batch_size=2)
    assert on_ray["complete"] and on_ray["run"]["backend"] == "ray"
    assert on_ray["tasks"] == local["tasks"] and on_ray["summary"] == local["summary"]

    # Interrupted after its first job: the re-run runs the missing job(s) alone, on Ray again.
    journal = tmp_path / "ray" / "journal.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    kept = 2 if kind == "Agent" else 3  # the header and one stream; or the header and a group of 2
    journal.write_text("".join(lines[:kept]))
    agent.with_suffix(".resets").unlink()
    resumed = _evaluate(agent, tmp_path / "ray", backend="ray", batch_size=2)
    assert len(_starts(agent)) == (2 if kind == "Agent" else 1)  # streams, or the one group, missing
    assert resumed["tasks"] == local["tasks"] and resumed["summary"] == local["summary"]


def test_a_worker_killed_mid_stream_is_run_again_from_the_start_and_counted_once(tmp_path):
    agent = _agent(tmp_path / "agent")
    reference = _evaluate(agent, tmp_path / "local")
    agent.with_suffix(".resets").unlink()
    marker = tmp_path / "killed"
    victim = PROTOCOL.seeds()[1]
    agent.with_suffix(".kill").write_text(f"{agent_seed(victim)} 100 {marker}")  # dies at step 100 of that stream
    disturbed = _evaluate(agent, tmp_path / "ray", backend="ray")
    assert marker.exists()  # the worker did die
    starts = _starts(agent)
    assert len(starts) == 4 and len(set(starts)) == 3  # the victim's stream started twice, the others once
    assert disturbed["tasks"] == reference["tasks"] and disturbed["summary"] == reference["summary"]
    journal = [json.loads(line) for line in (tmp_path / "ray" / "journal.jsonl").read_text().splitlines()[1:]]
    assert sorted(entry["env_seed"] for entry in journal) == PROTOCOL.seeds()  # each stream recorded once


def test_an_agent_that_raises_on_a_worker_is_the_agents_error_not_a_retry(tmp_path):
    agent = tmp_path / "failing_agent.py"
    calls = tmp_path / "calls"
    agent.write_text(
        "class Agent:\n    def reset(self):\n        self.t = 0\n\n    def act(self, observation, info):\n"
        "        self.t += 1\n        if self.t == 61:\n"
        f"            open({str(calls)!r}, 'a').write('raised\\n')\n"
        "            raise ValueError('boom')\n        return 0\n\n\ndef make_agent(spec):\n    return Agent()\n"
    )
    with pytest.raises(EvaluationError) as raised:
        _evaluate(agent, tmp_path / "ray", backend="ray", workers=1)
    message = str(raised.value)
    assert re.search(
        rf"agent {re.escape(str(agent))} failed on env seed {PROTOCOL.seeds()[0]} at stream step 60: "
        r"ValueError: boom \(failing_agent.py:\d+ in act\)",
        message,
    ), message
    assert calls.read_text() == "raised\n"  # run once: an agent's error is not retried
    assert json.loads((tmp_path / "ray" / "results.json").read_text())["error"] in message


def test_a_package_missing_on_a_worker_is_named(tmp_path):
    # The driver imports the agent; the workers (other processes) lack the package it needs there.
    agent = tmp_path / "needy_agent.py"
    agent.write_text(
        f"import os\n\nif os.getpid() != {os.getpid()}:\n    import con_bench_test_absent_package  # noqa: F401\n\n\n"
        "class Agent:\n    def reset(self):\n        pass\n\n    def act(self, observation, info):\n"
        "        return 0\n\n\ndef make_agent(spec):\n    return Agent()\n"
    )
    with pytest.raises(EvaluationError, match=r"No module named 'con_bench_test_absent_package' on Ray node \S+"):
        _evaluate(agent, tmp_path / "ray", backend="ray")


def test_generate_on_ray_writes_the_shards_and_manifest_of_one_worker_through_a_lost_worker(tmp_path, capsys):
    behaviour = _agent(tmp_path / "agent")  # the behaviour agent's process dies as its job starts
    settings = GenerateSettings("ConMaze-v0", tmp_path / "local", n_envs=3, traj_len=120, behaviour_agent=behaviour)
    local = generate(settings, show_progress=False)
    marker = tmp_path / "killed"
    behaviour.with_suffix(".kill").write_text(f"{agent_seed(local['trajectories'][2]['seed'])} 0 {marker}")
    args = ["generate", "--n-envs", "3", "--traj-len", "120", "--behaviour-agent", str(behaviour)]
    args += ["--out", str(tmp_path / "ray")]
    assert main([*args, "--backend", "ray"]) == 0
    assert marker.exists()
    assert manifest_sha256(tmp_path / "ray") == manifest_sha256(tmp_path / "local")
    for record in local["trajectories"]:
        for name in (record["file"], record["file"].replace(".npz", ".json")):
            digest = [hashlib.sha256((tmp_path / d / name).read_bytes()).hexdigest() for d in ("local", "ray")]
            assert digest[0] == digest[1], name
    capsys.readouterr()
    assert main([*args, "--ray-address", "auto"]) == 2  # an address without --backend ray is a mistake
    assert "needs backend 'ray'" in capsys.readouterr().err
