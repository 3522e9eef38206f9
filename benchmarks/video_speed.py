"""What a stream video costs: env steps/s with and without ``StreamVideo``, and frames/s of writing.

    pip install -e ".[video]" && python benchmarks/video_speed.py

For each env the same random-action stream (same seed, same actions) runs --repeats times bare and
--repeats times with each of two video recorders stepping beside it (frame composition: view,
top-down map, trail, caption; then H.264 encoding through imageio-ffmpeg, or GIF when it is missing):

- old: the recorder as it was before the static map was cached: the whole map drawn anew for every
  frame, the caption drawn whole, RGB frames down the pipe (ffmpeg converting them), libx264 at its
  default preset ("medium") on its default threads;
- new: ``StreamVideo`` as it is (``--x264="-preset ultrafast -threads 1"`` tries other libx264
  options for it).

Both make the same frames, byte for byte (tests/test_video_frames.py). The three runs of a repeat
are interleaved, in a rotating order, so that a noisy machine slows them alike. Figures are medians
over the repeats, measured in this one process; a ratio (the cost of filming) is bare / with video.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
from reference_renderers import full_redraws

import con_bench  # noqa: F401  (registers the envs)
from con_bench.streams.video import (
    CAPTION_HEIGHT,
    TRAIL_RGB,
    X264_OPTIONS,
    StreamVideo,
    VideoWriter,
    _even,
    _fit_height,
)


class OldStreamVideo(StreamVideo):
    """The frame composition as it was: map redrawn (under ``full_redraws()``), caption drawn whole."""

    def _frame(self, scene, observation: dict, info: dict) -> np.ndarray:
        height = self.view_height
        view = _fit_height(np.asarray(observation["image"]), height)
        top_down = np.ascontiguousarray(scene.render_top_down())
        if len(self.trail) > 1:
            cv2.polylines(top_down, [np.array(self.trail, dtype=np.int32)], False, TRAIL_RGB, 2, cv2.LINE_AA)
        top_down = _fit_height(top_down, height)
        if self.flash_left:
            colour, label = self.flash
            cv2.rectangle(view, (0, 0), (view.shape[1] - 1, view.shape[0] - 1), colour, max(4, height // 32))
            origin, scale = (12, 12 + height // 8), height / 280
            cv2.putText(view, label, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 2, cv2.LINE_AA)
        gap = np.full((height, 6, 3), 255, np.uint8)
        body = np.concatenate([view, gap, top_down], axis=1)
        caption = np.full((CAPTION_HEIGHT, body.shape[1], 3), 250, np.uint8)
        rate = f"{self.successes / self.tasks:.2f} ({self.successes}/{self.tasks})" if self.tasks else "-"
        lines = (
            f"goal: {info['goal_text']}",
            f"task {info['task_index']}  task step {info['task_step']}  stream step {info['stream_step']}"
            f"  success rate {rate}",
        )
        for row, text in enumerate(lines):
            cv2.putText(caption, text, (8, 17 + 20 * row), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        return _even(np.concatenate([body, caption], axis=0))


class OldVideoWriter(VideoWriter):
    """The MP4 writer as it was: RGB frames down the pipe, ffmpeg converting them."""

    def add(self, frame: np.ndarray) -> None:
        if self.gif:
            self._frames.append(frame)
        else:
            if self._ffmpeg is None:
                import imageio_ffmpeg

                height, width = frame.shape[:2]
                self._ffmpeg = imageio_ffmpeg.write_frames(
                    str(self.path),
                    (width, height),
                    fps=self.fps,
                    codec="libx264",
                    pix_fmt_out="yuv420p",
                    macro_block_size=1,
                    quality=7,
                    output_params=["-movflags", "+faststart"],
                )
                self._ffmpeg.send(None)
            self._ffmpeg.send(np.ascontiguousarray(frame))
        self.frames += 1


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the ffmpeg encoders)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def run(env_id: str, steps: int, seed: int, video_path: Path | None, make_video=None) -> tuple[float, int, float]:
    """Steps/s, file bytes and CPU seconds per step of one stream."""
    env = gym.make(env_id, max_steps=steps)
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=steps)
    start, cpu = time.perf_counter(), cpu_seconds()
    env.reset(seed=seed)
    video = None if video_path is None else make_video(video_path, env)
    for action in actions:
        observation, _, _, _, info = env.step(int(action))
        if video is not None:
            video.step(observation, info)
    written = video.close() if video is not None else None
    seconds, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    env.close()
    return steps / seconds, (written.stat().st_size if written else 0), cpu / steps


def run_old(env_id: str, steps: int, seed: int, video_path: Path) -> tuple[float, int, float]:
    def old_video(path: Path, env) -> OldStreamVideo:
        video = OldStreamVideo(path, env)
        video.writer = OldVideoWriter(path, video.writer.fps)
        return video

    with full_redraws():
        return run(env_id, steps, seed, video_path, old_video)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", nargs="+", default=["ConMaze-v0", "ConRoom-v0"])
    parser.add_argument(
        "--x264", default=" ".join(X264_OPTIONS), help="ffmpeg options of the new recorder (default: %(default)s)"
    )
    args = parser.parse_args()
    options = tuple(args.x264.split())

    def new(path: Path, env) -> StreamVideo:
        return StreamVideo(path, env, x264_options=options)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.envs:
            run(env_id, 20, 1, None)  # warm-up: imports, numba compilation
            rates: dict[str, list[float]] = {"bare": [], "old": [], "new": []}
            cpus: dict[str, list[float]] = {"bare": [], "old": [], "new": []}
            sizes = {"old": 0, "new": 0}
            for r in range(args.repeats):
                seed, files = 2000000 + r, {k: Path(tmp) / f"{env_id}-{r}-{k}.mp4" for k in ("old", "new")}
                runs = {
                    "bare": lambda: run(env_id, args.steps, seed, None),
                    "old": lambda: run_old(env_id, args.steps, seed, files["old"]),
                    "new": lambda: run(env_id, args.steps, seed, files["new"], new),
                }
                order = list(runs)[r % 3 :] + list(runs)[: r % 3]
                for kind in order:
                    rate, size, cpu = runs[kind]()
                    rates[kind].append(rate)
                    cpus[kind].append(cpu)
                    if kind != "bare":
                        sizes[kind] = size
            median = {k: statistics.median(v) for k, v in rates.items()}
            rows.append((env_id, median, {k: statistics.median(v) for k, v in cpus.items()}, sizes))
    print(f"{args.steps}-step random streams, median of {args.repeats} interleaved repeats; new: x264 {args.x264}")
    print(
        f"{'env':<12} {'bare steps/s':>13} {'old frames/s':>13} {'new frames/s':>13} {'old ratio':>10} "
        f"{'new ratio':>10} {'old KB':>7} {'new KB':>7}"
    )
    for env_id, rate, _, size in rows:
        print(
            f"{env_id:<12} {rate['bare']:>13.1f} {rate['old']:>13.1f} {rate['new']:>13.1f} "
            f"{rate['bare'] / rate['old']:>10.2f} {rate['bare'] / rate['new']:>10.2f} "
            f"{size['old'] / 1024:>7.0f} {size['new'] / 1024:>7.0f}"
        )
    # CPU time hardly depends on what else the machine runs: the cost of filming on a busy machine
    print("CPU ms per step (this process and its ffmpeg), medians; ratio: over bare")
    print(f"{'env':<12} {'bare':>8} {'old':>8} {'new':>8} {'old ratio':>10} {'new ratio':>10}")
    for env_id, _, cpu, _ in rows:
        print(
            f"{env_id:<12} {1e3 * cpu['bare']:>8.3f} {1e3 * cpu['old']:>8.3f} {1e3 * cpu['new']:>8.3f} "
            f"{cpu['old'] / cpu['bare']:>10.2f} {cpu['new'] / cpu['bare']:>10.2f}"
        )


if __name__ == "__main__":
    main()
