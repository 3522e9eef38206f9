import numpy as np
import pytest

from con_bench.envs.task_stream import TaskStreams


def test_goal_draws_skip_the_current_and_satisfied_goals():
    streams = TaskStreams(1, task_max_steps=10, max_steps=None)
    rng = np.random.default_rng(0)
    goals = np.array([2, 5, 7])
    streams.restart(0)
    first = streams.begin_task(0, rng, goals)
    assert streams.task_index[0] == 0
    for _ in range(200):
        previous = streams.goal[0]
        satisfied = goals == 7
        goal = streams.begin_task(0, rng, goals, satisfied=satisfied)
        assert goal != previous and goal != 7
    assert first in goals


def test_no_allowed_goal_is_an_error():
    streams = TaskStreams(1, task_max_steps=10, max_steps=None)
    streams.restart(0)
    streams.begin_task(0, np.random.default_rng(0), np.array([3]))
    with pytest.raises(RuntimeError, match="no goal can follow goal 3"):
        streams.begin_task(0, np.random.default_rng(0), np.array([3]))


def test_step_counts_timeouts_and_truncation():
    streams = TaskStreams(2, task_max_steps=3, max_steps=5)
    rng = np.random.default_rng(0)
    for b in range(2):
        streams.restart(b)
        streams.begin_task(b, rng, np.array([0, 1]))
    outcome = streams.step(np.array([True, False]))
    assert outcome.task_success.tolist() == [True, False] and not outcome.task_timeout.any()
    streams.begin_task(0, rng, np.array([0, 1]))
    streams.step(np.array([False, False]))
    outcome = streams.step(np.array([False, False]))
    assert outcome.task_timeout.tolist() == [False, True]  # stream 1 ran 3 steps; stream 0 only 2
    assert not outcome.truncated.any()
    streams.begin_task(1, rng, np.array([0, 1]))
    streams.step(np.array([False, False]))
    outcome = streams.step(np.array([False, False]))
    assert outcome.truncated.tolist() == [True, True]
    assert streams.step_count.tolist() == [5, 5]


def test_step_of_a_subset_leaves_the_others_alone():
    streams = TaskStreams(3, task_max_steps=100, max_steps=100)
    outcome = streams.step(np.array([True, True, True]), stepped=np.array([False, True, False]))
    assert outcome.task_success.tolist() == [False, True, False]
    assert streams.step_count.tolist() == [0, 1, 0]


def test_invalid_settings():
    with pytest.raises(ValueError):
        TaskStreams(1, task_max_steps=0, max_steps=None)
    with pytest.raises(ValueError):
        TaskStreams(1, task_max_steps=5, max_steps=0)
