"""End-to-end ``con-bench generate`` speed on ConRoom-v0 (394x224), before and after the fast shard writer.

    pip install -e . && python benchmarks/generate_speed.py [--repeats 3] [--traj-len 2000]

Every repeat runs, in rotating order, one trajectory of --traj-len steps on train scene ``r`` as a
fresh process (Python start-up, imports, the rasteriser's cached compile, the reset, recording,
compression and the shard's atomic write all counted: what a new user waits for) in three settings:

- ``before``: the code before this benchmark's change, recording then ``np.savez_compressed`` (deflate
  level 6) on the same core, as ``generate`` did (its ``generate_trajectory`` patched back in);
- ``level 6, streamed``: ``--compress-level 6``: the same bytes, compressed on the writer thread
  while the trajectory records;
- ``new default``: ``con-bench generate`` as shipped: level 1, streamed.

and, in this process, the env's own rate (uniformly random actions, privileged off, reset excluded)
and the recorder's alone (``record_trajectory``: the env and both explorers, no compression). Figures
are medians over the repeats; "CPU s / 1000" is the process's user + system time (above the wall
time when the writer thread has a core of its own). The machine may be shared with other jobs: the
load average is printed, and only ratios from one run should be compared.
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ENV = "ConRoom-v0"


def before_generate_trajectory(settings, index: int, seed: int) -> tuple[bytes, dict]:
    """datasets.generate_trajectory as it was: record, then compress on the same core."""
    from con_bench.training.datasets import record_trajectory, shard_record

    arrays, behaviour = record_trajectory(settings, seed)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    data = buffer.getvalue()
    return data, shard_record(index, seed, settings.traj_len, arrays, behaviour, data)


def run_before(out: str, traj_len: int, seed_offset: int) -> None:
    """The ``before`` setting, in the fresh process this script starts for it."""
    import con_bench.training.datasets as datasets

    datasets.generate_trajectory = before_generate_trajectory
    settings = datasets.GenerateSettings(
        ENV, Path(out), n_envs=1, traj_len=traj_len, seed_offset=seed_offset, compress_level=6
    )
    datasets.generate(settings, show_progress=False)


SETTINGS = {
    "before (level 6, after recording)": lambda out, n, r: [
        sys.executable,
        __file__,
        "--before-into",
        out,
        "--traj-len",
        str(n),
        "--seed-offset",
        str(r),
    ],
    "level 6, streamed": lambda out, n, r: [*GENERATE, "--compress-level", "6", *_args(out, n, r)],
    "new default (level 1, streamed)": lambda out, n, r: [*GENERATE, *_args(out, n, r)],
}
GENERATE = [sys.executable, "-c", "import sys; from con_bench.cli import main; sys.exit(main())", "generate"]


def _args(out: str, n: int, r: int) -> list[str]:
    return ["--env", ENV, "--n-envs", "1", "--traj-len", str(n), "--seed-offset", str(r), "--out", out]


def timed(command: list[str], out: Path, traj_len: int) -> tuple[float, float, float]:
    """(labelled steps/s end to end, CPU s per 1000 steps, shard bytes per 1000 frames) of one run."""
    shutil.rmtree(out, ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    (shard,) = out.glob("traj_*.npz")
    return traj_len / wall, cpu / traj_len * 1000, shard.stat().st_size / traj_len * 1000


def env_steps_per_second(steps: int, seed: int) -> float:
    from con_bench.envs.room.env import ConRoomEnv

    env = ConRoomEnv()
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=steps)
    start = time.perf_counter()
    for a in actions:
        env.step(int(a))
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def recorder_steps_per_second(steps: int, seed: int) -> float:
    from con_bench.envs.splits import split_seeds
    from con_bench.training.datasets import GenerateSettings, record_trajectory

    settings = GenerateSettings(ENV, Path("unused"), n_envs=1, traj_len=steps)
    start = time.perf_counter()
    record_trajectory(settings, split_seeds("train", 1, seed)[0])
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (train scenes 0, 1, ...)")
    parser.add_argument("--traj-len", type=int, default=2000, help="steps of each generated trajectory")
    parser.add_argument("--env-steps", type=int, default=1000, help="steps of the env and recorder rates")
    parser.add_argument("--before-into", help=argparse.SUPPRESS)  # the 'before' setting's own process
    parser.add_argument("--seed-offset", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.before_into:
        run_before(args.before_into, args.traj_len, args.seed_offset)
        return
    if args.repeats < 1 or args.traj_len < 1 or args.env_steps < 1:
        parser.error("--repeats, --traj-len and --env-steps must be >= 1")

    load = os.getloadavg()[0]
    env_rates, recorder_rates = [], []
    figures: dict[str, list[tuple[float, float, float]]] = {name: [] for name in SETTINGS}
    names = list(SETTINGS)
    recorder_steps_per_second(10, 0)  # compiles (or loads) the rasteriser outside the timings
    with tempfile.TemporaryDirectory(prefix="generate-speed-") as tmp:
        for r in range(args.repeats):
            env_rates.append(env_steps_per_second(args.env_steps, 1000 + r))
            recorder_rates.append(recorder_steps_per_second(args.env_steps, r))
            for name in names[r % len(names) :] + names[: r % len(names)]:  # rotating: noise hits all alike
                out = Path(tmp) / "d"
                figures[name].append(timed(SETTINGS[name](str(out), args.traj_len, r), out, args.traj_len))
                print(f"  repeat {r}: {name}: {figures[name][-1][0]:.1f} labelled steps/s", flush=True)

    print(f"{ENV} at 394x224, medians of {args.repeats} interleaved repeats (train scenes 0..{args.repeats - 1})")
    print(f"load average (1 min) at start {load:.2f}, at end {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"env alone, random actions ({args.env_steps} steps): {statistics.median(env_rates):.1f} steps/s")
    print(f"recorder alone, no compression ({args.env_steps} steps): {statistics.median(recorder_rates):.1f} steps/s")
    print(f"generate, one {args.traj_len}-step trajectory per process, start-up included:")
    print(f"{'':36s} {'labelled steps/s':>17s} {'CPU s / 1000':>13s} {'MB / 1000 frames':>17s}")
    base = statistics.median(f[0] for f in figures[names[0]])
    for name in names:
        rate = statistics.median(f[0] for f in figures[name])
        cpu = statistics.median(f[1] for f in figures[name])
        size = statistics.median(f[2] for f in figures[name])
        print(f"{name:36s} {rate:12.1f} {rate / base:4.2f}x {cpu:13.2f} {size / 1e6:17.2f}")


if __name__ == "__main__":
    main()
