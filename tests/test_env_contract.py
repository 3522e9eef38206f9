"""The env contract (docs/envs.md), checked on every registered con-bench env the same way, as
MiniGrid runs its checks over every registered spec. Env-specific behaviour lives in the envs' own
test files; ConRoom runs at a small image size here to keep the suite fast."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import con_bench  # noqa: F401  (registers the envs)
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS

ENVS = {"ConMaze-v0": {}, "ConRoom-v0": {"image_size": (56, 98)}}
SPIN = 2  # an action that never moves the agent in either env: turn_left (ConMaze 1, ConRoom 2)


def make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **{**ENVS[env_id], **kwargs}).unwrapped


@pytest.fixture(params=sorted(ENVS))
def env_id(request) -> str:
    return request.param


def _turn(env: gym.Env) -> int:
    return env.action_names.index("turn_left")


def test_gymnasium_checks_pass(env_id):
    env = make(env_id, render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.close()


def test_info_keys_are_the_public_ones_on_reset_and_step(env_id):
    env = make(env_id, max_steps=20)
    _, info = env.reset(seed=0)
    assert tuple(info) == PUBLIC_INFO_KEYS
    _, _, _, _, info = env.step(0)
    assert tuple(info) == PUBLIC_INFO_KEYS
    env = make(env_id, max_steps=20, privileged=True)
    _, info = env.reset(seed=0)
    assert tuple(info) == (*PUBLIC_INFO_KEYS, "privileged")
    assert {"pose", "cell", "heading", "visible_cells", "scene"} <= set(info["privileged"])


def test_action_vocabulary_is_one_scheme(env_id):
    env = make(env_id)
    assert env.action_names[0] == "move_forward" and "turn_left" in env.action_names
    assert "stop" not in env.action_names
    assert make(env_id, require_stop=True).action_names[-1] == "stop"
    assert all(name.split("_")[0] in ("move", "turn") for name in env.action_names)


@pytest.mark.parametrize("bad", [-1, 99, 1.5, "0"])
def test_a_bad_action_is_named_with_the_action_space(env_id, bad):
    env = make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action .* action space Discrete\(\d\) \(0=move_forward"):
        env.step(bad)


@pytest.mark.filterwarnings("ignore:.*render_mode")
def test_step_before_reset_and_a_bad_render_mode_are_refused(env_id):
    with pytest.raises(RuntimeError, match="reset"):
        make(env_id).step(0)
    with pytest.raises(ValueError, match="render_mode"):
        make(env_id, render_mode="ansi")


def test_same_seed_same_stream(env_id):
    rng = np.random.default_rng(0)
    actions = rng.integers(3, size=150)
    runs = []
    for _ in range(2):
        env = make(env_id, max_steps=None)
        obs, info = env.reset(seed=11)
        frames, infos = [obs["image"]], [info]
        for a in actions:
            obs, _, _, _, info = env.step(int(a))
            frames.append(obs["image"])
            infos.append(info)
        runs.append((np.stack(frames), infos))
        env.close()
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1]


def test_timeouts_truncation_and_goal_changes(env_id):
    env = make(env_id, max_steps=90, task_max_steps=30)
    obs, info = env.reset(seed=3)
    goal, turn = obs["goal"], _turn(env)
    for t in range(1, 91):
        obs, reward, terminated, truncated, info = env.step(turn)  # turning on the spot never arrives
        assert terminated is False and truncated == (t == 90) and info["stream_step"] == t
        if t % 30 == 0:
            assert info["task_timeout"] and not info["task_success"] and reward == 0.0
            assert info["task_step"] == 0 and info["task_index"] == t // 30 and obs["goal"] != goal
            goal = obs["goal"]
        else:
            assert not info["task_timeout"] and info["task_step"] == t % 30 and obs["goal"] == goal


@pytest.mark.slow
def test_a_long_stream_keeps_running_and_counting(env_id):
    env = make(env_id, max_steps=None, task_max_steps=200)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    tasks = 0
    for t in range(1, 3001):
        _, _, terminated, truncated, info = env.step(int(rng.integers(3)))
        assert not terminated and not truncated and info["stream_step"] == t
        tasks += info["task_success"] or info["task_timeout"]
    assert tasks >= 3000 // 200 and info["task_index"] == tasks
    env.close()
