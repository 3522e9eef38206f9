"""ConRoom-v0 throughput at 394x224 beside a naive pybullet scene of the same houses, in one run.

    pip install -e . && python benchmarks/room_throughput.py

ConRoom figures are env steps per second with uniformly random actions (collision checks, the
success check over the instance mask and the observation copy included; resets excluded and
reported apart). The naive reference is what one gets from pybullet out of the box: the same
house's walls, furniture and meshes plus pybullet_data's textured plane.urdf as the floor, rendered
by getCameraImage with default settings (TinyRenderer, segmentation mask on), with the same
collision check and a pixel count per step. ``--renderers`` adds ConRoom's own pybullet paths
("tiny": TinyRenderer with shadows off; "egl": the EGL plugin, where a GPU driver loads it).
Every figure is the median over --repeats houses; ratios are to the naive figure of the same run.
The "reference kernels" row is the same env under ``reference_renderers.reference_renderer(env)``: the first
rasteriser kernels, which render the same frames bit for bit (tests/test_speed_equivalence.py), run
on the same houses and actions interleaved with the current ones, so before and after come from one run.

The last figures are the recording of a ``con-bench generate`` trajectory per process: labelled
steps/s of one trajectory of --label-steps steps (``datasets.record_trajectory``: the privileged env,
the noisy behaviour explorer and the label explorer all stepping), beside the env's own rate, and the
seconds a level-6 ``np.savez_compressed`` of it adds afterwards. ``generate`` itself compresses on a
writer thread while it records; ``benchmarks/generate_speed.py`` times it end to end.
"""

from __future__ import annotations

import argparse
import io
import statistics
import time
from pathlib import Path

import numpy as np
import pybullet
from reference_renderers import reference_renderer

from con_bench.envs.room.env import ConRoomEnv
from con_bench.envs.room.house import FAR
from con_bench.envs.room.navigation import HEADING_STEP, MOVE_BACKWARD, MOVE_FORWARD, heading_yaw, move_target
from con_bench.envs.room.scene import HouseScene
from con_bench.training.datasets import GenerateSettings, record_trajectory


def conroom_steps_per_second(env: ConRoomEnv, actions: np.ndarray, seed: int) -> tuple[float, float]:
    """(steps/s, reset seconds) of one house."""
    start = time.perf_counter()
    env.reset(seed=seed)
    reset_s = time.perf_counter() - start
    start = time.perf_counter()
    for a in actions:
        env.step(int(a))
    return len(actions) / (time.perf_counter() - start), reset_s


def naive_steps_per_second(env: ConRoomEnv, actions: np.ndarray, seed: int) -> float:
    """The same house and action sequence in a plain pybullet scene (see the module docstring)."""
    env.reset(seed=seed)
    scene = HouseScene(env.layout, visuals=True, floor="plane")
    cam = env.camera
    x, y, heading = env.x, env.y, env.heading
    proj = pybullet.computeProjectionMatrixFOV(cam.vertical_fov_degrees, cam.width / cam.height, 0.05, FAR)
    try:
        start = time.perf_counter()
        for a in actions:
            a = int(a)
            if a in (MOVE_FORWARD, MOVE_BACKWARD):
                nx, ny = move_target(x, y, heading, a)
                if not scene.collides(nx, ny):
                    x, y = nx, ny
            elif a in HEADING_STEP:
                heading = (heading + HEADING_STEP[a]) % 60
            forward, _, up = cam.basis(heading_yaw(heading))
            eye = np.array([x, y, cam.height_m])
            view = pybullet.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
            _, _, rgba, _, seg = pybullet.getCameraImage(
                cam.width, cam.height, view, proj, physicsClientId=scene.client
            )
            np.bincount(np.asarray(seg, dtype=np.int64).ravel() + 1)
        return len(actions) / (time.perf_counter() - start)
    finally:
        scene.close()


def labelled_steps_per_second(steps: int, seed: int) -> tuple[float, float]:
    """(labelled steps/s, compression seconds) of one ConRoom trajectory."""
    settings = GenerateSettings(env_id="ConRoom-v0", out_dir=Path("unused"), n_envs=1, traj_len=steps)
    start = time.perf_counter()
    arrays, _ = record_trajectory(settings, seed)
    rate = steps / (time.perf_counter() - start)
    start = time.perf_counter()
    np.savez_compressed(io.BytesIO(), **arrays)
    return rate, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="houses (seeds) per figure")
    parser.add_argument("--steps", type=int, default=1000, help="ConRoom steps per house")
    parser.add_argument("--naive-steps", type=int, default=100, help="naive-scene steps per house")
    parser.add_argument("--renderers", nargs="*", default=["tiny", "egl"], choices=["tiny", "egl"])
    parser.add_argument("--label-steps", type=int, default=1000, help="steps of the labelled trajectory (0: skip)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    seeds = [int(s) for s in rng.integers(1 << 30, size=args.repeats)]
    actions = rng.integers(6, size=args.steps)

    env = ConRoomEnv()
    env.reset(seed=0)  # compiles the rasteriser (cached on disk after the first run)
    runs, reference_runs = [], []
    for s in seeds:  # interleaved, so machine noise hits both kernels alike
        with reference_renderer(env):
            reference_runs.append(conroom_steps_per_second(env, actions, s)[0])
        runs.append(conroom_steps_per_second(env, actions, s))
    conroom = statistics.median(r[0] for r in runs)
    reference = statistics.median(reference_runs)
    reset_ms = statistics.median(r[1] for r in runs) * 1000
    naive = statistics.median(naive_steps_per_second(env, actions[: args.naive_steps], s) for s in seeds)

    rows = [
        ("naive pybullet scene (plane.urdf + the house, defaults)", naive),
        ("ConRoom-v0 (rasteriser, reference kernels: before)", reference),
        ("ConRoom-v0 (rasteriser)", conroom),
    ]
    for name in args.renderers:
        try:
            other = ConRoomEnv(renderer=name)
            fig = statistics.median(conroom_steps_per_second(other, actions[: args.naive_steps], s)[0] for s in seeds)
            rows.append((f"ConRoom-v0 renderer={name!r}", fig))
            other.close()
        except RuntimeError as error:
            print(f"renderer={name!r}: not available here ({error})")
    print(f"ConRoom throughput at 394x224, median over {args.repeats} houses ({args.steps} random actions each)")
    print(f"{'':58s} {'steps/s':>9s} {'vs naive':>9s}")
    for name, fig in rows:
        print(f"{name:58s} {fig:9.1f} {fig / naive:8.1f}x")
    print(f"ConRoom-v0 rasteriser, current kernels / reference kernels: {conroom / reference:.2f}x")
    print(f"ConRoom reset (house generation, pybullet scene, lattice, success poses): {reset_ms:.0f} ms median")
    if args.label_steps:
        labelled = [labelled_steps_per_second(args.label_steps, s) for s in seeds[:3]]
        rate = statistics.median(r[0] for r in labelled)
        compress = statistics.median(r[1] for r in labelled)
        print(
            f"generate's recorder, one process, median of 3 trajectories of {args.label_steps} steps: "
            f"{rate:.1f} labelled steps/s ({rate / conroom:.2f}x the env's own {conroom:.1f} steps/s), "
            f"then {compress:.1f} s to compress the trajectory ({args.label_steps / compress:.0f} frames/s)"
        )


if __name__ == "__main__":
    main()
