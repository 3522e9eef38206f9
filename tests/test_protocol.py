"""The CON protocol rules on ConMaze-v0."""

import numpy as np
import pytest

from con_bench.envs.experts import OracleExpert
from con_bench.envs.maze import ConMazeEnv
from con_bench.envs.maze.core import MOVE_FORWARD, STOP, TURN_LEFT


def test_timeout_exactly_at_task_max_steps():
    env = ConMazeEnv(task_max_steps=37)
    obs, info = env.reset(seed=1)
    for task in range(3):
        goal = obs["goal"]
        for step in range(1, 38):
            obs, reward, terminated, truncated, info = env.step(TURN_LEFT)  # spinning never arrives
            if step < 37:
                assert not info["task_timeout"] and info["task_step"] == step and obs["goal"] == goal
        assert info["task_timeout"] and not info["task_success"] and reward == 0.0
        assert info["task_index"] == task + 1 and info["task_step"] == 0
        assert obs["goal"] != goal


def test_truncation_at_max_steps_and_never_terminated():
    env = ConMazeEnv(max_steps=250, task_max_steps=40)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for t in range(1, 251):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(3)))
        assert terminated is False
        assert truncated == (t == 250)
        assert info["stream_step"] == t


def test_unbounded_stream_never_truncates():
    env = ConMazeEnv(max_steps=None, task_max_steps=50)
    env.reset(seed=3)
    for _ in range(6000):
        _, _, terminated, truncated, _ = env.step(TURN_LEFT)
        assert not terminated and not truncated


def test_goal_never_repeats_back_to_back_and_changes_only_when_a_task_ends():
    env = ConMazeEnv(task_max_steps=15, max_steps=None)
    obs, info = env.reset(seed=4)
    rng = np.random.default_rng(1)
    goals, previous = [obs["goal"]], obs["goal"]
    for _ in range(3000):
        obs, _, _, _, info = env.step(int(rng.integers(3)))
        ended = info["task_success"] or info["task_timeout"]
        if ended:
            assert obs["goal"] != previous
            goals.append(obs["goal"])
        else:
            assert obs["goal"] == previous
        previous = obs["goal"]
    assert len(goals) > 150
    scene_goals = set(env.core.layouts[0].landmark_ids.tolist())
    assert set(goals) == scene_goals  # every landmark gets asked for; goals do repeat over time


def test_success_when_the_agent_enters_the_goal_cell():
    env = ConMazeEnv(privileged=True, max_steps=3000)
    obs, info = env.reset(seed=5)
    oracle = OracleExpert()
    successes = 0
    for _ in range(3000):
        goal = obs["goal"]
        obs, reward, terminated, truncated, info = env.step(oracle.act(obs, info))
        priv = info["privileged"]
        cell = priv["cell"][0] * 15 + priv["cell"][1]
        on_goal = cell in priv["scene"].object_cells[goal]
        assert info["task_success"] == on_goal
        assert reward == float(on_goal)
        successes += on_goal
        if truncated:
            break
    assert successes > 50


def test_moving_into_a_wall_leaves_the_agent_in_place(maze):
    core = maze.core
    walls = core.layouts[0].walls.ravel()
    blocked = np.flatnonzero(~walls[core.state_cell] & walls[core.state_cell[core.free_next_pose[:, MOVE_FORWARD]]])
    core.pose[0] = blocked[0]
    _, _, _, _, info = maze.step(MOVE_FORWARD)
    assert info["privileged"]["pose"] == blocked[0]


def test_no_task_starts_on_its_goal():
    env = ConMazeEnv(task_max_steps=8, max_steps=4000)
    obs, info = env.reset(seed=6)
    rng = np.random.default_rng(2)
    assert info["shortest_path_length"] > 0
    for _ in range(4000):
        obs, _, _, truncated, info = env.step(int(rng.integers(3)))
        if info["task_success"] or info["task_timeout"]:
            assert info["shortest_path_length"] > 0
        if truncated:
            break


def test_require_stop_semantics():
    env = ConMazeEnv(require_stop=True, privileged=True)
    obs, info = env.reset(seed=8)
    scene = info["privileged"]["scene"]
    # Stop away from the goal: nothing happens but a step.
    pose = info["privileged"]["pose"]
    obs, reward, _, _, info = env.step(STOP)
    assert not info["task_success"] and reward == 0.0 and info["privileged"]["pose"] == pose
    assert info["task_step"] == 1
    # Walk to the goal cell: arriving is not success, stopping there is.
    goal = obs["goal"]
    distance = scene.goal_distance[goal]
    while distance[info["privileged"]["pose"]] > 1:
        action = OracleExpert().act(obs, info)
        assert action != STOP
        obs, reward, _, _, info = env.step(action)
        assert not info["task_success"]
    assert info["privileged"]["cell"][0] * 15 + info["privileged"]["cell"][1] in scene.object_cells[goal]
    obs, reward, _, _, info = env.step(TURN_LEFT)
    assert not info["task_success"]
    obs, reward, _, _, info = env.step(STOP)
    assert info["task_success"] and reward == 1.0 and obs["goal"] != goal


def test_shortest_path_length_counts_the_stop_action():
    plain = ConMazeEnv(privileged=True)
    stop = ConMazeEnv(privileged=True, require_stop=True)
    _, info_plain = plain.reset(seed=9)
    _, info_stop = stop.reset(seed=9)
    assert info_stop["shortest_path_length"] == info_plain["shortest_path_length"] + 1


@pytest.mark.parametrize("privileged", [False, True])
def test_privileged_info_only_when_asked(privileged):
    env = ConMazeEnv(privileged=privileged)
    _, info = env.reset(seed=0)
    _, _, _, _, step_info = env.step(0)
    assert ("privileged" in info) == privileged and ("privileged" in step_info) == privileged
    if privileged:
        priv = step_info["privileged"]
        assert set(priv) == {"pose", "cell", "heading", "visible_cells", "scene"}
        assert not priv["scene"].goal_distance.flags.writeable
        assert not priv["scene"].nav_graph.next_state.flags.writeable
