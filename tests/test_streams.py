"""The one stream loop: its single and vector forms agree, and it ends records as a truncation does."""

import gymnasium as gym
import numpy as np
import pytest

from con_bench.envs.maze import ConMazeEnv, ConMazeVectorEnv
from con_bench.streams.runner import TASK_FIELDS, TaskRecord, run_streams

SEEDS = [11, 12, 13]


def scripted(step: int, stream: int) -> int:
    """A deterministic walk that differs per stream, so no two streams see the same actions."""
    return (step * 7 + stream * 3 + step // 5) % 3


def test_vector_streams_equal_single_streams_record_for_record():
    vector = ConMazeVectorEnv(len(SEEDS), max_steps=600, task_max_steps=60)
    batched = run_streams(
        vector, SEEDS, lambda step, obs, infos: np.array([scripted(step, i) for i in range(len(infos))])
    )
    for i, seed in enumerate(SEEDS):
        single = run_streams(
            ConMazeEnv(max_steps=600, task_max_steps=60), [seed], lambda step, obs, info, i=i: scripted(step, i)
        )[0]
        assert single == batched[i]
        assert len(single) > 5 and all(r.env_seed == seed for r in single)
    assert batched[0] != batched[1]


def test_a_step_count_ends_the_records_like_a_truncation():
    env = ConMazeEnv(max_steps=None, task_max_steps=50)
    calls = []
    records = run_streams(env, [5], lambda step, o, i: scripted(step, 0), steps=333, on_step=lambda *a: calls.append(a))
    records = records[0]
    assert [c[0] for c in calls] == list(range(333))  # on_step sees every step, in order
    assert sum(r.steps for r in records) == 333
    assert records[-1].cut_off and not any(r.cut_off for r in records[:-1])
    assert [r.task_index for r in records] == list(range(len(records)))
    assert all(r.steps == 50 for r in records[:-1] if r.timeout)

    truncated = run_streams(ConMazeEnv(max_steps=333, task_max_steps=50), [5], lambda step, o, i: scripted(step, 0))
    assert truncated[0] == records  # the same records as the env's own end at 333 steps


def test_records_serialise_to_the_results_file_fields():
    record = TaskRecord(1, 0, 2, "red ball", 0, 14, True, False, 12)
    assert tuple(record.to_dict()) == TASK_FIELDS
    assert TASK_FIELDS[0] == "env_seed"


def test_a_single_env_takes_one_seed():
    with pytest.raises(ValueError, match="one stream"):
        run_streams(gym.make("ConMaze-v0"), [1, 2], lambda *a: 0)
