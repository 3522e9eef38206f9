"""The cost of running the agent in its own confined process: wall time of the same evaluation with
the agent in the evaluator's process and isolated (``con-bench evaluate --isolate``, as verify runs it).

    python benchmarks/isolation_overhead.py [--env ConMaze-v0] [--agent agents/statelinformer.py]
        [--n-envs 16] [--steps 5000] [--workers 2] [--repeats 3]

The defaults are the official ConMaze protocol of the bundled StateLinFormer. The two modes alternate,
repeat after repeat, in this one process; the figures are medians, and the ratio is isolated / in-process.
Task records must be identical in both modes (exit status 1 otherwise); ``--repeats 0`` skips the runs.

First it times the transfer alone (``--round-trips``, 0 skips): a do-nothing batched agent answering
``act_batch`` for a batch of ``min(n_envs, 16)`` of the env's frames, with the frames in the shared-memory
file and, for comparison, pickled down the pipe with the rest of the request.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from con_bench.envs.splits import official_protocol
from con_bench.evaluation.evaluator import EvalSettings, agent_spec, evaluate
from con_bench.evaluation.isolation import Isolation, available_level, load_isolated_agent

DO_NOTHING = """
class DoNothing:
    def reset(self, seeds=None):
        pass

    def act(self, observation, info):
        return 0

    def act_batch(self, observations, infos):
        return [0] * len(infos)

def make_agent(spec):
    return DoNothing()
"""


def round_trip_ms(protocol, batch: int, calls: int) -> dict[str, float]:
    """Milliseconds per act_batch round trip, frames shared and frames pickled."""
    spec = agent_spec(protocol.env_id, protocol)
    space = spec.observation_space
    observations = {
        "goal": np.zeros(batch, dtype=np.int64),
        "image": np.zeros((batch, *space["image"].shape), np.uint8),
    }
    infos = [{"goal_text": "", "task_index": 0, "task_step": 0, "stream_step": 0} for _ in range(batch)]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "do_nothing.py"
        path.write_text(DO_NOTHING)
        loaded = load_isolated_agent(path, spec, None, Isolation())
        frames = loaded.agent._process.frames
        timings = {}
        for mode in ("shared memory", "pickled"):
            shared_fd = frames.fd
            if mode == "pickled":
                frames.fd = None  # pack() then leaves the arrays in the request
            started = time.perf_counter()
            for _ in range(calls):
                loaded.agent.act_batch(observations, infos)
            timings[mode] = (time.perf_counter() - started) / calls * 1000
            frames.fd = shared_fd
        loaded.agent.close()
    return timings


def run(agent: Path, protocol, workers: int, isolation: Isolation | None) -> tuple[float, list]:
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        results = evaluate(
            EvalSettings(agent_path=agent, protocol=protocol, out_dir=Path(out), workers=workers, isolation=isolation),
            show_progress=False,
        )
        return time.perf_counter() - started, results["tasks"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="ConMaze-v0")
    parser.add_argument("--agent", default="agents/statelinformer.py")
    parser.add_argument("--n-envs", type=int, help="streams (default: the official protocol's)")
    parser.add_argument("--steps", type=int, help="steps per stream (default: the official protocol's)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--round-trips", type=int, default=500, help="act_batch calls per transfer timing")
    args = parser.parse_args()
    official = official_protocol(args.env)
    protocol = type(official)(
        args.env, "test", args.n_envs or official.n_envs, args.steps or official.steps, official.task_max_steps, 0
    )
    print(f"isolation here: {available_level()}")
    if args.round_trips:
        batch = min(protocol.n_envs, 16)
        timings = round_trip_ms(protocol, batch, args.round_trips)
        shown = ", ".join(f"{mode} {ms:.2f} ms" for mode, ms in timings.items())
        print(f"act_batch round trip, {batch} frames of {args.env}: {shown}")
    if not args.repeats:
        return 0
    seconds: dict[str, list[float]] = {"in-process": [], "isolated": []}
    records = {}
    for _ in range(args.repeats):
        for mode, isolation in (("in-process", None), ("isolated", Isolation())):
            wall, records[mode] = run(Path(args.agent), protocol, args.workers, isolation)
            seconds[mode].append(wall)
    base, isolated = statistics.median(seconds["in-process"]), statistics.median(seconds["isolated"])
    print(f"{args.env} {args.agent}: {protocol.n_envs} streams x {protocol.steps} steps, {args.workers} workers")
    print(f"{'mode':<12} {'median s':>9}  runs")
    for mode, walls in seconds.items():
        print(f"{mode:<12} {statistics.median(walls):>9.1f}  {', '.join(f'{w:.1f}' for w in walls)}")
    same = records["in-process"] == records["isolated"]
    print(f"isolated / in-process: {isolated / base:.2f}x; task records identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
