"""The SB3 vector env over ConMaze's batched core: it is DummyVecEnv, only faster."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from con_bench.training.vec_env import NativeVecEnv, make_vec_env

STREAM = 40  # short streams, so the run crosses several auto-resets


def dummy(n: int, seed: int) -> DummyVecEnv:
    vec = DummyVecEnv([lambda: gym.make("ConMaze-v0", max_steps=STREAM, task_max_steps=15) for _ in range(n)])
    vec.seed(seed)
    return vec


def test_native_vec_env_equals_dummy_vec_env_step_for_step():
    n, seed = 3, 2000
    native, reference = make_vec_env("ConMaze-v0", n, seed=seed, max_steps=STREAM, task_max_steps=15), dummy(n, seed)
    assert isinstance(native, VecMonitor) and isinstance(native.venv, NativeVecEnv)
    a, b = native.reset(), reference.reset()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(3 * STREAM + 7):
        actions = rng.integers(3, size=n)
        native.step_async(actions)
        reference.step_async(actions)
        (oa, ra, da, ia), (ob, rb, db, ib) = native.step_wait(), reference.step_wait()
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert np.array_equal(ra, rb) and np.array_equal(da, db)
        for i in np.flatnonzero(da):
            ends += 1
            assert ia[i]["TimeLimit.truncated"] == ib[i]["TimeLimit.truncated"] is True
            final_a, final_b = ia[i]["terminal_observation"], ib[i]["terminal_observation"]
            assert all(np.array_equal(final_a[k], final_b[k]) for k in final_a)
        assert [i["task_index"] for i in ia] == [i["task_index"] for i in ib]
    assert ends == 3 * n
    native.close()


def test_sb3_checks_the_env_and_ppo_learns_through_the_native_vec_env(tmp_path):
    check_env(gym.make("ConMaze-v0", max_steps=STREAM))
    vec = make_vec_env("ConMaze-v0", 4, seed=0, max_steps=STREAM)
    model = PPO("MultiInputPolicy", vec, n_steps=32, batch_size=64, n_epochs=1, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=256)
    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", device="cpu")
    actions, _ = loaded.predict(vec.reset(), deterministic=True)
    assert actions.shape == (4,) and vec.action_space.contains(int(actions[0]))


def test_envs_without_a_native_batched_form_get_dummy_vec_env():
    vec = make_vec_env("ConRoom-v0", 1, seed=0, max_steps=5)
    assert isinstance(vec, VecMonitor) and isinstance(vec.venv, DummyVecEnv)
    vec.close()
    with pytest.raises(ValueError, match="n_envs"):
        make_vec_env("ConMaze-v0", 0)
