"""``con-bench evaluate --workers`` for a torch agent that steps one stream at a time.

    python benchmarks/worker_threads.py [--n-envs 4] [--steps 1000]

A wrapper agent file around ``agents/statelinformer.py`` without ``act_batch`` (the common case of a
user's own torch agent) is evaluated on ``--n-envs`` test mazes x ``--steps`` steps, in the same run:

- ``--workers 1`` (in this process: torch may use every core);
- ``--workers 2`` with each worker's share of the cores (con_bench.parallel.local: cores // workers threads);
- ``--workers 2`` without the share: the thread variables set to the number of cores, as each worker
  had before the share (a user who sets them keeps them), so two workers oversubscribe the cores.

Every run is a fresh ``con-bench evaluate`` process; the wall time includes starting it and loading
the agent. The task records of all runs must be identical (the thread count must not change results).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from con_bench.parallel.base import THREAD_VARIABLES
from con_bench.parallel.local import available_cores

ROOT = Path(__file__).resolve().parent.parent

WRAPPER = '''"""agents/statelinformer.py stepped one stream at a time: act(), no act_batch."""

import importlib.util

spec = importlib.util.spec_from_file_location("statelinformer_agent", {agent!r})
inner_module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(inner_module)


class OneStream:
    def __init__(self, inner):
        self.inner, self.name = inner, inner.name + "-one-stream"

    def reset(self, seed=None):
        self.inner.reset(seed=seed)

    def act(self, observation, info):
        return self.inner.act(observation, info)


def make_agent(spec):
    return OneStream(inner_module.make_agent(spec))
'''


def run(agent: Path, out: Path, workers: int, n_envs: int, steps: int, threads: int | None) -> tuple[float, list]:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    if threads is not None:
        env.update({name: str(threads) for name in THREAD_VARIABLES})
    command = [sys.executable, "-m", "con_bench.cli", "evaluate", str(agent), "--env", "ConMaze-v0"]
    command += ["--n-envs", str(n_envs), "--steps", str(steps), "--workers", str(workers), "--out", str(out)]
    started = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    return wall, json.loads((out / "results.json").read_text())["tasks"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    cores = available_cores()
    with tempfile.TemporaryDirectory(prefix="worker-threads-") as work:
        work = Path(work)
        agent = work / "one_stream_agent.py"
        agent.write_text(WRAPPER.format(agent=str(ROOT / "agents" / "statelinformer.py")))
        runs = [
            ("--workers 1", 1, None),
            (f"--workers 2, share ({max(1, cores // 2)} thread(s) each)", 2, None),
            (f"--workers 2, no share ({cores} threads each)", 2, cores),
        ]
        print(f"{cores} cores; {args.n_envs} test mazes x {args.steps} steps; agent without act_batch")
        walls, tasks = [], []
        for i, (label, workers, threads) in enumerate(runs):
            wall, records = run(agent, work / f"run{i}", workers, args.n_envs, args.steps, threads)
            walls.append(wall)
            tasks.append(records)
            print(f"{label:<40} {wall:7.1f} s  ({wall / walls[0]:.2f}x the --workers 1 time)", flush=True)
        same = all(t == tasks[0] for t in tasks)
        print(f"task records identical across the runs: {same} ({len(tasks[0])} tasks)")
        if not same:
            sys.exit(1)


if __name__ == "__main__":
    main()
