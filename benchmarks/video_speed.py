"""What a stream video costs: env steps/s with and without ``StreamVideo``, and frames/s of writing.

    pip install -e ".[video]" && python benchmarks/video_speed.py

For each env the same random-action stream (same seed, same actions) runs --repeats times bare and
--repeats times with a video recorder stepping beside it (frame composition: view, top-down map,
trail, caption; then H.264 encoding through imageio-ffmpeg, or GIF when it is missing). Figures are
medians over the repeats, measured in this one process; the ratio is bare / with video.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import con_bench  # noqa: F401  (registers the envs)
from con_bench.video import StreamVideo


def run(env_id: str, steps: int, seed: int, video_path: Path | None) -> tuple[float, int]:
    env = gym.make(env_id, max_steps=steps)
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=steps)
    start = time.perf_counter()
    env.reset(seed=seed)
    video = None if video_path is None else StreamVideo(video_path, env)
    for action in actions:
        observation, _, _, _, info = env.step(int(action))
        if video is not None:
            video.step(observation, info)
    written = video.close() if video is not None else None
    seconds = time.perf_counter() - start
    env.close()
    return steps / seconds, (written.stat().st_size if written else 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", nargs="+", default=["ConMaze-v0", "ConRoom-v0"])
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.envs:
            run(env_id, 20, 1, None)  # warm-up: imports, numba compilation
            bare, video, size = [], [], 0
            for r in range(args.repeats):
                bare.append(run(env_id, args.steps, 2000000 + r, None)[0])
                rate, size = run(env_id, args.steps, 2000000 + r, Path(tmp) / f"{env_id}-{r}.mp4")
                video.append(rate)
            rows.append((env_id, statistics.median(bare), statistics.median(video), size))
    print(f"{args.steps}-step random streams, median of {args.repeats}")
    print(f"{'env':<12} {'bare steps/s':>13} {'with video (frames/s)':>22} {'ratio':>6} {'file KB':>8}")
    for env_id, bare, video, size in rows:
        print(f"{env_id:<12} {bare:>13.1f} {video:>22.1f} {bare / video:>6.2f} {size / 1024:>8.0f}")


if __name__ == "__main__":
    main()
