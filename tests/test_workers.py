"""con_bench.parallel.local: every worker gets its share of the cores, and a stopped run leaves no worker."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.parallel import local as workers

ROOT = Path(__file__).resolve().parent.parent


def _threads_seen() -> tuple[int, dict]:
    import torch  # loaded after the worker started, as an agent file loads it

    return torch.get_num_threads(), {name: os.environ.get(name) for name in workers.THREAD_VARIABLES}


def _clear_thread_variables(monkeypatch):
    for name in workers.THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)


# torch takes OMP_NUM_THREADS only up to the machine's cores, so the shares tested are real ones: on
# 2+ cores, 2 workers get fewer threads each than a process would by default.
needs_two_cores = pytest.mark.skipif(workers.available_cores() < 2, reason="a share differs from all cores on 2+")


@needs_two_cores
def test_each_worker_gets_its_share_of_the_cores_and_the_parent_keeps_its_environment(monkeypatch):
    _clear_thread_variables(monkeypatch)
    share = workers.available_cores() // 2
    with workers.worker_pool(2) as pool:
        seen = [f.result() for f in [pool.submit(_threads_seen) for _ in range(4)]]
    assert seen == [(share, {name: str(share) for name in workers.THREAD_VARIABLES})] * 4
    assert not any(name in os.environ for name in workers.THREAD_VARIABLES)


@needs_two_cores
def test_a_thread_count_the_user_set_is_kept(monkeypatch):
    _clear_thread_variables(monkeypatch)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    cores = workers.available_cores()
    with workers.worker_pool(1) as pool:  # its share would be every core
        torch_threads, variables = pool.submit(_threads_seen).result()
    assert torch_threads == 1 and variables["OMP_NUM_THREADS"] == "1"
    # MKL and OpenBLAS fall back to the user's OMP_NUM_THREADS; numba does not, so it gets the share.
    assert variables == {**variables, "MKL_NUM_THREADS": None, "OPENBLAS_NUM_THREADS": None}
    assert variables["NUMBA_NUM_THREADS"] == str(cores)
    assert os.environ["OMP_NUM_THREADS"] == "1"


@needs_two_cores
def test_evaluate_workers_run_the_agent_with_their_share(tmp_path, monkeypatch):
    # The agent refuses to act unless torch has the share, so the run completes only if it got it.
    agent = tmp_path / "thread_checking_agent.py"
    agent.write_text(
        "import os\nimport torch\n\n\nclass Agent:\n    def reset(self):\n        pass\n\n"
        "    def act(self, observation, info):\n"
        "        expected = int(os.environ['EXPECTED_THREADS'])\n"
        "        assert torch.get_num_threads() == expected, (torch.get_num_threads(), expected)\n"
        "        return 0\n\n\ndef make_agent(spec):\n    return Agent()\n"
    )
    _clear_thread_variables(monkeypatch)
    monkeypatch.setenv("EXPECTED_THREADS", str(workers.available_cores() // 2))
    protocol = Protocol("ConMaze-v0", "test", n_envs=2, steps=3, task_max_steps=500)
    results = evaluate(EvalSettings(agent, protocol, tmp_path / "run", workers=2), show_progress=False)
    assert results["complete"] and results["finished_seeds"] == protocol.seeds()


def test_leaving_the_pool_by_an_exception_ends_its_workers(monkeypatch):
    _clear_thread_variables(monkeypatch)
    with pytest.raises(workers.Stopped):
        with workers.worker_pool(2) as pool:
            futures = [pool.submit(time.sleep, 60) for _ in range(2)]
            while len(pool._processes) < 2 or not all(f.running() for f in futures):
                time.sleep(0.05)
            processes = list(pool._processes.values())
            raise workers.Stopped(signal.SIGTERM)
    assert not any(p.is_alive() for p in processes)


SLOW_AGENT = """import os
import time

import numpy as np


class Slow:
    name = "slow-random"

    def __init__(self, actions):
        self.actions = actions

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info):
        time.sleep(float(os.environ.get("SLOW_AGENT_SLEEP", "0")))
        return int(self.rng.integers(self.actions))


def make_agent(spec):
    return Slow(spec.action_space.n)
"""


def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        found.update(int(c) for c in (task / "children").read_text().split())
    return found


def _running(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status  # a zombie runs nothing; only its exit status is left


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
def test_sigterm_ends_the_workers_keeps_the_finished_streams_and_the_same_command_resumes(tmp_path):
    agent = tmp_path / "slow_agent.py"
    agent.write_text(SLOW_AGENT)
    args = ["evaluate", str(agent), "--n-envs", "4", "--steps", "150", "--workers", "2"]
    assert main([*args[:-2], "--out", str(tmp_path / "whole")]) == 0  # in this process, at full speed
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())

    out = tmp_path / "stopped"
    env = {**os.environ, "SLOW_AGENT_SLEEP": "0.01"}  # 1.5 s a stream: the stop comes mid-run
    process = subprocess.Popen(
        [sys.executable, "-m", "con_bench.cli", *args, "--out", str(out)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    journal = out / "journal.jsonl"
    deadline = time.monotonic() + 120
    while not (journal.exists() and len(journal.read_text().splitlines()) >= 2):  # a header and one stream
        assert process.poll() is None and time.monotonic() < deadline, "the run ended before a stream finished"
        time.sleep(0.05)
    children = _children(process.pid)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)

    assert process.returncode == 128 + signal.SIGTERM
    assert "stopped by SIGTERM" in stderr and "run the same command again to resume" in stderr
    assert "Traceback" not in stderr
    assert len(children) >= 2  # the two workers (and multiprocessing's resource tracker)
    deadline = time.monotonic() + 10
    while any(_running(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [c for c in children if _running(c)], "workers outlived the stopped run"
    kept = len(journal.read_text().splitlines()) - 1
    assert 1 <= kept < 4

    assert main([*args, "--out", str(out)]) == 0  # the same command, resumed
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["tasks"] == whole["tasks"] and resumed["complete"]
