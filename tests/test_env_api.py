import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import con_bench  # noqa: F401  (registers the envs)
from con_bench.envs.maze import PUBLIC_INFO_KEYS, ConMazeEnv, ConMazeVectorEnv


def test_gymnasium_check_env():
    check_env(gym.make("ConMaze-v0", render_mode="rgb_array").unwrapped, skip_render_check=False)
    check_env(gym.make("ConMaze-v0", require_stop=True, image_size=(48, 80)).unwrapped)


def test_stable_baselines3_check_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(ConMazeEnv(), warn=True)


def test_registered_id_works_without_import():
    code = (
        "import gymnasium as gym, sys\n"
        "env = gym.make('con_bench:ConMaze-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs['image'].shape == (64, 64, 3), obs['image'].shape\n"
        "print(type(env.unwrapped).__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ConMazeEnv"


def test_spaces_and_info_keys():
    env = gym.make("ConMaze-v0")
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.observation_space["image"].shape == (64, 64, 3)
    assert env.observation_space["goal"].n >= 12
    obs, info = env.reset(seed=3)
    assert obs in env.observation_space
    assert set(info) == set(PUBLIC_INFO_KEYS)
    assert info["goal_text"].startswith("go to the ")
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        assert set(info) == set(PUBLIC_INFO_KEYS)
        assert "privileged" not in info
        assert reward in (0.0, 1.0) and terminated is False


def test_image_size_is_configurable():
    env = ConMazeEnv(image_size=128, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (128, 128, 3)
    np.testing.assert_array_equal(env.render(), obs["image"])
    env = ConMazeEnv(image_size=(40, 72))
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (40, 72, 3)


def test_top_down_render():
    env = ConMazeEnv()
    env.reset(seed=0)
    image = env.render_top_down(cell_pixels=10)
    assert image.shape == (150, 150, 3) and image.dtype == np.uint8
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 5


@pytest.mark.parametrize("bad", [3, -1, 1.5, "left", None, np.array([0, 1])])
def test_invalid_action_raises_clear_error(bad):
    env = ConMazeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action .* Discrete\(3\).*move_forward"):
        env.step(bad)


def test_stop_action_only_with_require_stop():
    env = ConMazeEnv(require_stop=True)
    env.reset(seed=0)
    assert env.action_space.n == 4
    env.step(3)
    with pytest.raises(ValueError, match="stop"):
        env.step(4)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        ConMazeEnv().step(0)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        ConMazeEnv(render_mode="human")
    with pytest.raises(ValueError, match="task_max_steps"):
        ConMazeEnv(task_max_steps=0)
    with pytest.raises(ValueError, match="max_steps"):
        ConMazeEnv(max_steps=0)


def test_vector_env_via_make_vec():
    envs = gym.make_vec("ConMaze-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, ConMazeVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs["image"].shape == (8, 64, 64, 3) and obs["goal"].shape == (8,)
    assert obs in envs.observation_space
    obs, rewards, terminations, truncations, info = envs.step(envs.action_space.sample())
    assert rewards.shape == terminations.shape == truncations.shape == (8,)
    for key in PUBLIC_INFO_KEYS:
        assert info[key].shape == (8,) and info[f"_{key}"].all()
    with pytest.raises(ValueError, match="invalid action"):
        envs.step(np.full(8, 5))
    with pytest.raises(ValueError, match="8 integers"):
        envs.step(np.zeros(3, dtype=int))


def test_an_old_privileged_scene_never_sees_the_next_maze():
    env = ConMazeEnv(privileged=True)
    _, info = env.reset(seed=1)
    scene = info["privileged"]["scene"]
    next_state, distances = scene.nav_graph.next_state.copy(), scene.goal_distance.copy()
    layout = scene.layout
    for seed in range(2, 6):  # the next mazes reuse the env's buffers
        env.reset(seed=seed)
    assert scene.layout is layout
    assert np.array_equal(scene.nav_graph.next_state, next_state)
    assert np.array_equal(scene.goal_distance, distances)
    assert not scene.goal_distance.flags.writeable and not scene.nav_graph.next_state.flags.writeable
