"""SB3 on ConMaze: ``con_bench.training.vec_env.make_vec_env`` (the native batched core) beside ``DummyVecEnv``.

    pip install -e ".[dev]" && python benchmarks/sb3_speed.py

Two figures per vector env, both medians over --repeats runs in this one process: env steps/s of
random actions through the VecEnv interface (step_async/step_wait, auto-resets included), and PPO
(``MultiInputPolicy``, CPU) learning timesteps/s. Ratios are native / DummyVecEnv. Both vector
envs are in SB3's ``VecMonitor`` (episode statistics), as ``make_vec_env`` gives them, and the
repeats alternate between the two, so a load that comes and goes touches both alike.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from con_bench.training.vec_env import make_vec_env


def dummy(n_envs: int, seed: int) -> VecMonitor:
    vec = DummyVecEnv([lambda: gym.make("ConMaze-v0") for _ in range(n_envs)])
    vec.seed(seed)
    return VecMonitor(vec)


def env_rate(vec, steps: int) -> float:
    actions = np.random.default_rng(0).integers(3, size=(steps, vec.num_envs))
    vec.reset()
    start = time.perf_counter()
    for a in actions:
        vec.step_async(a)
        vec.step_wait()
    return steps * vec.num_envs / (time.perf_counter() - start)


def ppo_rate(vec, timesteps: int) -> float:
    model = PPO("MultiInputPolicy", vec, n_steps=128, batch_size=256, n_epochs=2, seed=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return model.num_timesteps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=2000, help="VecEnv steps per env-speed run")
    parser.add_argument("--ppo-timesteps", type=int, default=8192)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    makers = {
        "con_bench.training.vec_env (native)": lambda: make_vec_env("ConMaze-v0", args.n_envs, seed=0),
        "DummyVecEnv(gym.make)": lambda: dummy(args.n_envs, 0),
    }
    env_rates: dict[str, list[float]] = {name: [] for name in makers}
    ppo_rates: dict[str, list[float]] = {name: [] for name in makers}
    for _ in range(args.repeats):
        for name, make in makers.items():
            env_rates[name].append(env_rate(make(), args.steps))
            ppo_rates[name].append(ppo_rate(make(), args.ppo_timesteps))
    rows = {name: (statistics.median(env_rates[name]), statistics.median(ppo_rates[name])) for name in makers}
    base = rows["DummyVecEnv(gym.make)"]
    print(f"ConMaze-v0, {args.n_envs} envs, median of {args.repeats}")
    print(f"{'vec env':<24} {'env steps/s':>12} {'ratio':>6} {'PPO timesteps/s':>16} {'ratio':>6}")
    for name, (env_steps, ppo_steps) in rows.items():
        ratios = env_steps / base[0], ppo_steps / base[1]
        print(f"{name:<24} {env_steps:>12.0f} {ratios[0]:>6.2f} {ppo_steps:>16.0f} {ratios[1]:>6.2f}")


if __name__ == "__main__":
    main()
