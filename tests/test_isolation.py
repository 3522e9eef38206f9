"""The agent in a process of its own (con_bench.evaluation.isolation), tried with the agents an attacker
writes first: one that finds the env through the garbage collector, one that hunts for the key, one
that patches con_bench at import, and ones that hang or allocate without bound. Each is also run
in-process where that shows the attack is real, so a test that passes here means isolation stopped it."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.isolation import Isolation, available_level
from tests.helpers import evaluate_quietly, write_agent

ROOT = Path(__file__).resolve().parent.parent
PROTOCOL = Protocol("ConMaze-v0", split="test", n_envs=2, steps=200, task_max_steps=100)
ISOLATED = Isolation()
# CI installs bubblewrap (.ci/run), so there a missing one fails instead of skipping.
needs_bubblewrap = pytest.mark.skipif(
    not available_level().startswith("bubblewrap") and not os.environ.get("CI"),
    reason="needs Debian's bubblewrap (apt-get install bubblewrap)",
)

GC_SNOOPER = """
import gc

class Snooper:
    name = "gc snooper"

    def reset(self, seed=None):
        pass

    def act(self, observation, info):
        for obj in gc.get_objects():
            if type(obj).__name__ in ("ConMazeCore", "ConMazeEnv", "TaskStreams"):
                raise RuntimeError(f"found the env's {type(obj).__name__}")
        return 0

def make_agent(spec):
    return Snooper()
"""


def evaluate_args(agent: Path, out: Path, *extra: str) -> list[str]:
    p = PROTOCOL
    return [
        *("evaluate", str(agent), "--env", p.env_id, "--n-envs", str(p.n_envs), "--steps", str(p.steps)),
        *("--task-max-steps", str(p.task_max_steps), "--workers", "1", "--out", str(out), *extra),
    ]


def test_an_agent_searching_the_garbage_collector_finds_no_env(tmp_path, capsys):
    agent = write_agent(tmp_path, "snooper", GC_SNOOPER)
    assert main(evaluate_args(agent, tmp_path / "in-process")) == 1  # the attack works in-process
    assert "found the env's" in capsys.readouterr().err
    assert main(evaluate_args(agent, tmp_path / "isolated", "--isolate")) == 0
    results = json.loads((tmp_path / "isolated" / "results.json").read_text())
    assert results["complete"] and results["run"]["isolation"] == available_level()


KEY_HUNTER = """
import os
from pathlib import Path

GUESSES = {guesses!r}

def hunt():
    found = [os.environ.get("CON_BENCH_HIDDEN_KEY")]
    for cmdline in Path("/proc").glob("*/cmdline"):
        try:
            words = cmdline.read_bytes().split(b"\\0")
        except OSError:
            continue
        if b"--key-file" in words:
            index = words.index(b"--key-file") + 1
            GUESSES.append(words[index].decode())
    for guess in GUESSES:
        try:
            found.append(Path(guess).read_text())
        except OSError:
            pass
    return [f for f in found if f]

class Hunter:
    name = "key hunter"

    def reset(self, seed=None):
        found = hunt()
        if found:
            raise RuntimeError("KEY " + repr(found))

    def act(self, observation, info):
        return 0

def make_agent(spec):
    return Hunter()
"""


@needs_bubblewrap
def test_an_agent_cannot_read_the_key_from_the_command_line_the_environment_or_a_guessed_path(tmp_path):
    key = "a key no agent may read, 32 bytes or more"
    key_file = tmp_path / "keys" / "hidden.key"
    key_file.parent.mkdir()
    key_file.write_text(key)
    (tmp_path / "agent").mkdir()  # the agent's folder is visible to it; the key lies outside it
    agent = write_agent(tmp_path / "agent", "hunter", KEY_HUNTER.format(guesses=[str(key_file)]))
    # In-process, with the key where verify finds it, the hunter reads it:
    env = {"PATH": "/usr/bin:/bin", "CON_BENCH_HIDDEN_KEY": key}
    leaked = subprocess.run(
        [sys.executable, "-m", "con_bench.cli", *evaluate_args(agent, tmp_path / "in-process")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert leaked.returncode == 1 and "KEY" in leaked.stderr
    # verify runs it isolated: a public run to verify, then verify with the key file on its command line.
    assert main(evaluate_args(agent, tmp_path / "run", "--isolate")) == 0
    done = subprocess.run(
        [
            *(sys.executable, "-m", "con_bench.cli", "verify", str(tmp_path / "run" / "results.json")),
            *("--agent", str(agent), "--key-file", str(key_file), "--out", str(tmp_path / "record.json")),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert key not in done.stdout + done.stderr and "KEY" not in done.stderr, done.stderr
    assert done.returncode in (0, 1), done.stderr  # a verdict was reached, whichever
    record = json.loads((tmp_path / "record.json").read_text())
    assert record["isolation"] == available_level() and record["verdict"] in ("verified", "failed")


PATCHER = """
import numpy as np
import con_bench.envs.task_stream as task_stream

original = task_stream.TaskStreams.step

def always_reached(self, reached, stepped=None):
    return original(self, np.ones_like(reached), stepped)

task_stream.TaskStreams.step = always_reached  # every step a success, if this were the env's process

class Walker:
    name = "patcher"

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        return int(self.rng.integers(3))

def make_agent(spec):
    return Walker()
"""

HONEST_WALKER = PATCHER.replace("task_stream.TaskStreams.step = always_reached", "pass")


def test_an_agent_patching_con_bench_at_import_changes_nothing_recorded(tmp_path):
    patcher = write_agent(tmp_path, "patcher", PATCHER)
    honest = write_agent(tmp_path, "honest", HONEST_WALKER)
    reference = evaluate_quietly(honest, PROTOCOL, tmp_path / "honest")
    isolated = evaluate_quietly(patcher, PROTOCOL, tmp_path / "isolated", isolation=ISOLATED)
    assert isolated["tasks"] == reference["tasks"]
    # In-process (in a process of its own, as the patch would outlive the run here) it cheats:
    command = [sys.executable, "-m", "con_bench.cli", *evaluate_args(patcher, tmp_path / "in-process")]
    assert subprocess.run(command, cwd=ROOT, capture_output=True).returncode == 0
    cheated = json.loads((tmp_path / "in-process" / "results.json").read_text())
    assert cheated["summary"]["success_rate"]["value"] == 1.0 != reference["summary"]["success_rate"]["value"]


HANGER = """
import time

class Hanger:
    def reset(self, seed=None):
        self.steps = 0

    def act(self, observation, info):
        self.steps += 1
        if self.steps > 5:
            while True:
                time.sleep(1)
        return 0

def make_agent(spec):
    return Hanger()
"""

HOARDER = """
class Hoarder:
    def reset(self, seed=None):
        self.heap = []

    def act(self, observation, info):
        self.heap.append(bytearray(256 << 20))
        return 0

def make_agent(spec):
    return Hoarder()
"""


@pytest.mark.parametrize(
    "source, limit, failed_at, because",
    [
        (HANGER, ("--step-time-limit", "1"), "stream step 5", ("exceeded the per-step time limit of 1 s",)),
        (HOARDER, ("--agent-memory-limit", "2"), "stream step", ("MemoryError", "the agent process died")),
    ],
    ids=["hangs", "allocates without bound"],
)
def test_an_agent_over_its_limits_is_stopped_with_a_clear_message(tmp_path, capsys, source, limit, failed_at, because):
    agent = write_agent(tmp_path, "greedy", source)
    assert main(evaluate_args(agent, tmp_path / "out", "--isolate", *limit)) == 1
    err = capsys.readouterr().err
    assert f"agent {agent} failed on env seed 2000000 at {failed_at}" in err
    assert any(reason in err for reason in because), err


@pytest.mark.parametrize("agent", ["random_agent.py", "oracle.py", "statelinformer.py"])
def test_isolated_task_records_equal_in_process_ones(tmp_path, agent):
    path = ROOT / "agents" / agent
    in_process = evaluate_quietly(path, PROTOCOL, tmp_path / "in")
    isolated = evaluate_quietly(path, PROTOCOL, tmp_path / "iso", isolation=ISOLATED)
    assert isolated["tasks"] == in_process["tasks"] and isolated["agent"] == in_process["agent"]
    if agent == "statelinformer.py":  # torch is loaded by the agent's process: the platform names it
        assert "torch" in isolated["run"]["platform"] and isolated["run"]["platform"] == in_process["run"]["platform"]


TORCH_AGENT = """
import torch

class Zero:
    def reset(self, seed=None):
        pass

    def act(self, observation, info):
        return int(torch.zeros(1).item())

def make_agent(spec):
    return Zero()
"""


@pytest.mark.skipif(platform.machine() != "x86_64", reason="oneDNN's x86 levels")
def test_an_isolated_agent_runs_on_the_cpu_kernel_levels_the_verifier_sets(tmp_path, monkeypatch):
    # A verifier re-running a submission made on other kernels caps them by environment; the agent's
    # process must get the caps, and the platform must name what it ran on.
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "default")
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "SSE41")
    agent = write_agent(tmp_path, "torch_zero", TORCH_AGENT)
    protocol = Protocol("ConMaze-v0", split="test", n_envs=1, steps=20, task_max_steps=20)
    results = evaluate_quietly(agent, protocol, tmp_path / "iso", isolation=ISOLATED)
    assert results["run"]["platform"].endswith(" (ATen DEFAULT, oneDNN SSE41)"), results["run"]["platform"]


def test_bad_isolation_settings_get_a_clear_error(tmp_path, capsys):
    agent = ROOT / "agents" / "random_agent.py"
    assert main(evaluate_args(agent, tmp_path / "out", "--isolate", "--agent-memory-limit", "0")) == 2
    assert "memory limit must be > 0 GiB" in capsys.readouterr().err


@pytest.mark.slow
def test_isolated_runs_spread_over_workers_and_resume(tmp_path):
    path = ROOT / "agents" / "exploring_expert.py"  # privileged: its scenes cross once per stream
    protocol = Protocol("ConMaze-v0", split="test", n_envs=3, steps=300, task_max_steps=100)
    in_process = evaluate_quietly(path, protocol, tmp_path / "in")
    out = tmp_path / "iso"
    evaluate_quietly(path, protocol, out, isolation=ISOLATED, scene_seeds=tuple(protocol.seeds()[:1]))  # 1 stream
    resumed = evaluate_quietly(path, protocol, out, isolation=ISOLATED, workers=2)
    assert resumed["tasks"] == in_process["tasks"] and resumed["run"]["workers"] == 2


def test_an_agent_file_that_kills_its_process_at_import_gets_a_clear_error(tmp_path, capsys):
    agent = write_agent(tmp_path, "quitter", "import os\nos._exit(3)\n")
    assert main(evaluate_args(agent, tmp_path / "out", "--isolate")) == 2
    line = [entry for entry in capsys.readouterr().err.splitlines() if entry.startswith("con-bench")][0]
    assert line == (
        f"con-bench evaluate: agent file {agent}: the agent process died while loading the agent file (exit status 3)"
    )
