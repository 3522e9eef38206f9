import numpy as np
import pytest

from con_bench.envs.maze import ConMazeEnv


def run_until(env, predicate, rng, max_steps=20000):
    """Step ``env`` with random actions until ``predicate(info)``; return the last step's outputs."""
    for _ in range(max_steps):
        out = env.step(int(rng.integers(env.action_space.n)))
        if predicate(out[4]):
            return out
    raise AssertionError("predicate never held")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def maze():
    env = ConMazeEnv(privileged=True)
    env.reset(seed=7)
    return env
