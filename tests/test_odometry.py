"""Dead reckoning (con_bench.models.odometry): the pose an agent tracks from its own actions and frames
is the env's true pose, seen from where the stream began."""

import copy

import gymnasium as gym
import numpy as np
import pytest

import con_bench  # noqa: F401 - registers the envs
from con_bench.models.odometry import MAX_OFFSET, Odometer, poses_along


def rotate_right(offset: np.ndarray, quarter_turns: int) -> np.ndarray:
    """(d_row, d_col) turned clockwise on the map: a step north becomes a step east."""
    row, col = offset
    for _ in range(quarter_turns % 4):
        row, col = col, -row
    return np.array([row, col])


def test_the_dead_reckoned_pose_is_the_true_pose_from_the_stream_start():
    env = gym.make("ConMaze-v0", privileged=True)
    observation, info = env.reset(seed=11)
    rng = np.random.default_rng(0)
    start_cell, start_heading = np.array(info["privileged"]["cell"]), info["privileged"]["heading"]
    odometer, previous, bumps = Odometer(1), -1, 0
    for _ in range(600):
        ids = odometer.step(np.array([previous]), observation["image"][None])[0]
        offset, heading = ids[:2] - MAX_OFFSET, ids[2]
        cell, true_heading = np.array(info["privileged"]["cell"]), info["privileged"]["heading"]
        np.testing.assert_array_equal(rotate_right(offset, start_heading), cell - start_cell)
        assert (heading + start_heading) % 4 == true_heading
        previous = int(rng.choice(3, p=[0.6, 0.2, 0.2]))
        before = info["privileged"]["cell"]
        observation, _, _, _, info = env.step(previous)
        bumps += previous == 0 and info["privileged"]["cell"] == before
    assert bumps > 10  # the walk ran into walls, and a bump was read as no move


def test_poses_along_a_recording_are_the_odometer_stepped_over_it():
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (7, 4, 4, 3), dtype=np.uint8)
    frames[3] = frames[2]  # the forward move into frame 3 hit a wall
    actions = np.array([-1, 0, 0, 0, 1, 0, 2])  # previous_actions[t] led into frames[t]
    m = MAX_OFFSET
    # facing the start frame's "north" (row - 1): two moves, a bump, a left turn, a move west, a right turn
    assert poses_along(actions, frames).tolist() == [
        [m, m, 0], [m - 1, m, 0], [m - 2, m, 0], [m - 2, m, 0], [m - 2, m, 3], [m - 2, m - 1, 3], [m - 2, m - 1, 0]
    ]  # fmt: skip


def test_a_forgotten_stream_starts_again_from_the_origin_and_others_go_on():
    rng = np.random.default_rng(2)
    odometer = Odometer(2)
    odometer.step(np.array([-1, -1]), rng.integers(0, 256, (2, 4, 4, 3), dtype=np.uint8))
    moved = odometer.step(np.array([0, 0]), rng.integers(0, 256, (2, 4, 4, 3), dtype=np.uint8))
    assert moved[:, 0].tolist() == [MAX_OFFSET - 1] * 2
    odometer.forget(np.array([True, False]))
    after = odometer.step(np.array([2, 2]), rng.integers(0, 256, (2, 4, 4, 3), dtype=np.uint8))
    # the forgotten stream's first step after the wipe reads no move, as a fresh stream's does
    assert after.tolist() == [[MAX_OFFSET, MAX_OFFSET, 0], [MAX_OFFSET - 1, MAX_OFFSET, 1]]


def test_odometry_refuses_frames_that_are_not_rendered_pixels():
    odometer = Odometer(2)
    with pytest.raises(ValueError, match=r"uint8 \(B, H, W, 3\) for 2 streams; got float32"):
        odometer.step(np.zeros(2), np.zeros((2, 4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="for 2 streams"):
        odometer.step(np.zeros(1), np.zeros((1, 4, 4, 3), dtype=np.uint8))


def test_the_agent_wrapper_tracks_each_streams_pose_and_a_wipe_resets_only_its_own():
    import torch

    from con_bench.models import statelinformer
    from con_bench.models.policy import PolicyAgent

    torch.manual_seed(0)
    model = statelinformer.StateLinFormer(
        statelinformer.preset("small", d_model=64, n_layer=2, head_size=16, pose_input=True)
    ).eval()
    agent = PolicyAgent(model, "pose")
    agent.reset(seed=0)
    env = gym.make_vec("ConMaze-v0", num_envs=2, vectorization_mode="sync")
    observations, infos = env.reset(seed=[3, 4])
    for _ in range(40):
        actions = agent.act_batch(observations, [{"task_step": 0}] * 2)
        observations, *_ = env.step(actions)
    agent.act_batch(observations, [{"task_step": 0}] * 2)
    moved = agent.odometer.pose_ids().copy()
    assert (moved != [MAX_OFFSET, MAX_OFFSET, 0]).any(axis=1).all(), "both streams moved or turned in 40 steps"
    untouched = copy.deepcopy(agent.odometer)
    agent.forget([1])
    untouched.step(agent.previous_actions.numpy(), observations["image"])
    agent.act_batch(observations, [{"task_step": 0}] * 2)
    after = agent.odometer.pose_ids()
    assert after[1].tolist() == [MAX_OFFSET, MAX_OFFSET, 0]
    assert after[0].tolist() == untouched.pose_ids()[0].tolist()  # the other stream goes on
