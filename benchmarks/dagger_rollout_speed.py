"""A DAgger round's rollouts (``con-bench generate --behaviour-agent``), one trajectory at a time
against a batched group in lockstep, side by side in one run.

    pip install -e ".[models]" && python benchmarks/dagger_rollout_speed.py [--env ConRoom-v0] [--repeats 3]

Each repeat generates the same ``--n-envs`` trajectories of ``--traj-len`` steps (train scenes from
``--seed-offset``) twice, in rotating order, with one worker: at ``--behaviour-batch-size 1`` (the
agent's ``act_batch`` called with one stream per step, as every round ran before the batch existed)
and at ``--batch`` (one env per scene, stepped in lockstep, one ``act_batch`` call per step for all
of them). Both run ``generate`` in this process (agent load, envs, labels, compression, shard writes
all counted) with the threads torch is given (set ``OMP_NUM_THREADS``). Figures: trajectory-steps
per second (steps of all trajectories over wall time), medians over the repeats, and whether the two
settings wrote the same shards (a batched model computes each stream's row as it does alone).
The machine may be shared: the load average is printed; compare the ratio, not the rates across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from con_bench.training.datasets import GenerateSettings, generate

AGENTS = {
    "ConMaze-v0": "agents/statelinformer_perception.py",
    "ConRoom-v0": "agents/conroom_statelinformer_lite0.py",
}


def rollouts(args: argparse.Namespace, agent: Path, out: Path, batch: int) -> tuple[float, dict[int, str]]:
    """(trajectory-steps per second, shard SHA-256 per seed) of one generate run."""
    settings = GenerateSettings(
        args.env,
        out,
        n_envs=args.n_envs,
        traj_len=args.traj_len,
        seed_offset=args.seed_offset,
        behaviour_agent=agent,
        behaviour_batch_size=batch,
    )
    start = time.perf_counter()
    generate(settings, show_progress=False)
    wall = time.perf_counter() - start
    records = json.loads((out / "manifest.json").read_text())["trajectories"]
    return args.n_envs * args.traj_len / wall, {r["seed"]: r["sha256"] for r in records}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=sorted(AGENTS), default="ConRoom-v0")
    parser.add_argument("--agent", help="the behaviour agent file (default: the env's shipped stateful model)")
    parser.add_argument("--n-envs", type=int, default=8, help="trajectories per setting")
    parser.add_argument("--traj-len", type=int, default=200, help="steps of each")
    parser.add_argument("--batch", type=int, default=8, help="the batched setting's --behaviour-batch-size")
    parser.add_argument("--seed-offset", type=int, default=1000, help="first train scene (after the base data's)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if min(args.n_envs, args.traj_len, args.batch, args.repeats) < 1:
        parser.error("--n-envs, --traj-len, --batch and --repeats must be >= 1")
    agent = Path(args.agent or Path(__file__).resolve().parents[1] / AGENTS[args.env])
    settings = {"one at a time (batch 1)": 1, f"lockstep (batch {args.batch})": args.batch}
    rates: dict[str, list[float]] = {name: [] for name in settings}
    shards: dict[str, dict[int, str]] = {}
    print(
        f"{args.env}, {agent.name}: {args.n_envs} trajectories x {args.traj_len} steps per setting, "
        f"{args.repeats} repeats, load average {os.getloadavg()[0]:.2f}, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}"
    )
    names = list(settings)
    with tempfile.TemporaryDirectory(prefix="dagger-rollout-speed-") as tmp:
        for r in range(args.repeats):
            for name in names[r % 2 :] + names[: r % 2]:  # rotating order
                rate, shards[name] = rollouts(args, agent, Path(tmp) / f"{r}-{settings[name]}", settings[name])
                rates[name].append(rate)
    base = statistics.median(rates[names[0]])
    print(f"{'setting':<28}{'traj-steps/s (median)':>24}{'runs':>34}{'ratio':>8}")
    for name in names:
        runs, median = ", ".join(f"{x:.1f}" for x in rates[name]), statistics.median(rates[name])
        print(f"{name:<28}{median:>24.1f}{runs:>34}{median / base:>7.2f}x")
    same = shards[names[0]] == shards[names[1]]
    print(f"same shards in both settings: {'yes' if same else 'no (the batch changed the model rounding)'}")


if __name__ == "__main__":
    main()
