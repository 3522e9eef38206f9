"""Env throughput: ConMaze-v0 (single and natively batched) beside MiniGrid FourRooms (RGB view).

    pip install -e ".[bench]" && python benchmarks/env_throughput.py

Every figure is the median over --repeats runs in this one process, with uniformly random actions.
ConMaze runs are whole 5000-step streams including their resets (maze generation and rendering of
every pose), so the figures are what a user gets over a real evaluation, not a warm best case.
MiniGrid uses gym.make("MiniGrid-FourRooms-v0") with RGBImgPartialObsWrapper (56x56 RGB partial
view), reset whenever an episode ends. Ratios are to the MiniGrid figure from the same run.

Rows marked "(numpy reference renderer)" load mazes with ``reference_renderers.ReferenceMazeRenderer``, the
all-numpy renderer that the compiled one replaced and must equal bit for bit
(tests/test_speed_equivalence.py): the before and after figures of the same run, side by side.
"""

from __future__ import annotations

import argparse
import statistics
import time
from contextlib import nullcontext

import gymnasium as gym
import numpy as np
from reference_renderers import ReferenceMazeRenderer, reference_renderer

import con_bench  # noqa: F401  (registers ConMaze-v0)


def random_steps_per_second(env: gym.Env, actions: np.ndarray, seed: int) -> float:
    """Step ``env`` through ``actions``, resetting whenever an episode ends; reset time counts."""
    start = time.perf_counter()
    env.reset(seed=seed)
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def conmaze_single(steps: int, image_size: int, rng: np.random.Generator, reference: bool = False) -> float:
    env = gym.make("ConMaze-v0", image_size=image_size)
    with reference_renderer(env) if reference else nullcontext():
        return random_steps_per_second(env, rng.integers(3, size=steps), int(rng.integers(1 << 30)))


def conmaze_vector(
    num_envs: int, stream_steps: int, image_size: int, rng: np.random.Generator, reference: bool = False
) -> float:
    envs = gym.make_vec(
        "ConMaze-v0",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        image_size=image_size,
        max_steps=stream_steps,
    )
    actions = rng.integers(envs.single_action_space.n, size=(stream_steps, num_envs))
    with reference_renderer(envs) if reference else nullcontext():
        envs.reset(seed=0)  # first touch of the view tables, not counted
        start = time.perf_counter()
        envs.reset(seed=int(rng.integers(1 << 30)))
        for a in actions:
            envs.step(a)
    return stream_steps * num_envs / (time.perf_counter() - start)


def conmaze_renderer(views: int, image_size: int, reference: bool = False) -> float:
    from con_bench.envs.maze.core import ConMazeCore

    core = ConMazeCore(1, (image_size, image_size), 90.0, 500, 5000, False)
    core.load(np.arange(1), [np.random.default_rng(0)])
    if reference:
        core.renderer.__class__ = ReferenceMazeRenderer
    cells = np.resize(np.flatnonzero(~core.walls[0].ravel()), views)
    headings = np.arange(views) % 4
    rep = lambda a: np.repeat(a[:1], views, axis=0)  # noqa: E731
    start = time.perf_counter()
    core.renderer.render(
        rep(core.walls),
        rep(core.textures),
        rep(core.backgrounds),
        rep(core.landmark_ids),
        rep(core.landmark_cells),
        cells,
        headings,
    )
    return views / (time.perf_counter() - start)


def conmaze_reset_ms(image_size: int, resets: int = 5) -> tuple[float, float]:
    """Median times (numpy reference renderer, compiled renderer) of reset() to a new maze
    (generation, goal distances, every pose's view), interleaved."""
    env = gym.make("ConMaze-v0", image_size=image_size)
    env.reset(seed=0)
    times: dict[bool, list[float]] = {True: [], False: []}
    for seed in range(1, resets + 1):
        for reference in (True, False):
            with reference_renderer(env) if reference else nullcontext():
                start = time.perf_counter()
                env.reset(seed=seed)
                times[reference].append(time.perf_counter() - start)
    return 1000 * statistics.median(times[True]), 1000 * statistics.median(times[False])


def minigrid_rgb(steps: int, rng: np.random.Generator) -> float:
    import minigrid  # noqa: F401  (registers the MiniGrid envs)
    from minigrid.wrappers import RGBImgPartialObsWrapper

    env = RGBImgPartialObsWrapper(gym.make("MiniGrid-FourRooms-v0"))
    # Actions 0-2 are left, right, forward: the same three moves as ConMaze.
    return random_steps_per_second(env, rng.integers(3, size=steps), int(rng.integers(1 << 30)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single-steps", type=int, default=20_000, help="ConMaze single-env steps per repeat")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--stream-steps", type=int, default=5000, help="vector env: one stream of this length")
    parser.add_argument("--minigrid-steps", type=int, default=10_000)
    parser.add_argument("--image-size", type=int, default=64)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    conmaze_renderer(16, args.image_size)  # loads the compiled kernels (compiles them on a first run), untimed

    runs: dict[str, list[float]] = {}
    for _ in range(args.repeats):  # interleaved, so machine noise hits every env alike
        runs.setdefault("MiniGrid-FourRooms-v0, RGB partial view 56x56", []).append(
            minigrid_rgb(args.minigrid_steps, rng)
        )
        for reference in (True, False):
            tag = " (numpy reference renderer)" if reference else ""
            runs.setdefault(f"ConMaze-v0 single env (gym.make), {args.image_size}x{args.image_size}{tag}", []).append(
                conmaze_single(args.single_steps, args.image_size, rng, reference)
            )
            runs.setdefault(f"ConMaze-v0 vector env x{args.num_envs} (one process){tag}", []).append(
                conmaze_vector(args.num_envs, args.stream_steps, args.image_size, rng, reference)
            )
            runs.setdefault(f"ConMaze renderer alone, uncached views/s{tag}", []).append(
                conmaze_renderer(512, args.image_size, reference)
            )

    baseline = statistics.median(next(iter(runs.values())))
    width = max(len(name) for name in runs)
    print(f"{'environment':<{width}}  {'steps/s (median)':>16}  {'min':>9}  {'max':>9}  {'x MiniGrid':>10}")
    for name, values in runs.items():
        median = statistics.median(values)
        print(
            f"{name:<{width}}  {median:>16,.0f}  {min(values):>9,.0f}  {max(values):>9,.0f}  {median / baseline:>10.1f}"
        )
    print(f"({args.repeats} repeats; ConMaze figures include every reset; renderer row is views rendered per second)")
    for size in (64, 128):
        before, after = conmaze_reset_ms(size)
        print(
            f"ConMaze-v0 reset to a new maze at {size}x{size}: {after:.0f} ms "
            f"({before:.0f} ms with the numpy reference renderer; medians of 5, interleaved)"
        )


if __name__ == "__main__":
    main()
