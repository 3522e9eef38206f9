"""``--backend ray`` beside the local process pool: the same work, in the same run, on this machine.

    pip install -e ".[ray]" && python benchmarks/ray_overhead.py [--n-envs 4] [--steps 1000] [--traj-len 500]

For ``evaluate`` (``agents/random_agent.py`` on ``--n-envs`` ConMaze test scenes x ``--steps``) and
``generate`` (``--n-envs`` trajectories x ``--traj-len``), each of

- the local backend with ``--workers 1`` (in the command's own process, as today) and ``--workers 2``;
- ``--backend ray`` with ``--workers 1`` and ``--workers 2`` (the most tasks at once), each command
  starting its own local Ray cluster (no ``RAY_ADDRESS``), as a user's first command on a machine does;

is a fresh ``con-bench`` process, and its wall time includes starting it (and the cluster, and Ray's
workers). The overhead is Ray's wall time over the pool's with the same ``--workers``; the speed-up is
the wall time with 1 worker over that with 2. The outputs of all runs of a command must be identical
(task records; the manifest's SHA-256), which the script checks.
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

from con_bench.training.datasets import manifest_sha256

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = (("local", 1), ("local", 2), ("ray", 1), ("ray", 2))


def run(command: list[str]) -> float:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "con_bench.cli", *command], check=True, env=env, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--traj-len", type=int, default=500)
    args = parser.parse_args()
    agent = ROOT / "agents" / "random_agent.py"
    times: dict[tuple[str, str, int], float] = {}
    with tempfile.TemporaryDirectory(prefix="con-bench-ray-bench-") as work:
        tasks, manifests = [], []
        for backend, workers in CONFIGS:
            out = Path(work) / f"eval-{backend}-{workers}"
            flags = ["--n-envs", str(args.n_envs), "--steps", str(args.steps), "--out", str(out)]
            times["evaluate", backend, workers] = run(
                ["evaluate", str(agent), *flags, "--backend", backend, "--workers", str(workers)]
            )
            tasks.append(json.loads((out / "results.json").read_text())["tasks"])
            out = Path(work) / f"gen-{backend}-{workers}"
            flags = ["--n-envs", str(args.n_envs), "--traj-len", str(args.traj_len), "--out", str(out)]
            times["generate", backend, workers] = run(
                ["generate", *flags, "--backend", backend, "--workers", str(workers)]
            )
            manifests.append(manifest_sha256(out))
        assert all(t == tasks[0] for t in tasks), "evaluate: the task records differ between runs"
        assert len(set(manifests)) == 1, "generate: the manifests differ between runs"
    print(
        f"{os.cpu_count()} cores; evaluate: {args.n_envs} streams x {args.steps} steps (random agent, ConMaze-v0); "
        f"generate: {args.n_envs} trajectories x {args.traj_len} steps; outputs identical across runs"
    )
    print(f"{'command':<9} {'workers':>7} {'local s':>8} {'ray s':>8} {'ray/local':>9}")
    for command in ("evaluate", "generate"):
        for workers in (1, 2):
            local, ray = times[command, "local", workers], times[command, "ray", workers]
            print(f"{command:<9} {workers:>7} {local:>8.1f} {ray:>8.1f} {ray / local:>9.2f}")
        for backend in ("local", "ray"):
            one, two = times[command, backend, 1], times[command, backend, 2]
            print(f"{command:<9} {backend}: 1 -> 2 workers, wall time x{two / one:.2f} (speed-up {one / two:.2f})")


if __name__ == "__main__":
    main()
