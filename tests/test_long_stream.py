import tracemalloc

import numpy as np
import pytest

from con_bench.envs.maze import ConMazeEnv


@pytest.mark.slow
def test_200k_step_stream_runs_with_flat_memory():
    env = ConMazeEnv(max_steps=None)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(3, size=200_000)
    for a in actions[:10_000]:
        env.step(int(a))
    tracemalloc.start()
    try:
        warm, _ = tracemalloc.get_traced_memory()
        info = None
        for a in actions[10_000:]:
            _, _, terminated, truncated, info = env.step(int(a))
            assert not terminated and not truncated
        grown = tracemalloc.get_traced_memory()[0] - warm
    finally:
        tracemalloc.stop()
    assert info["stream_step"] == 200_000
    assert info["task_index"] > 100
    assert grown < 256 * 1024, f"memory grew by {grown} bytes over 190k steps"
