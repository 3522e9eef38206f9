from pathlib import Path

import numpy as np
import pytest

from con_bench.agent import load_agent
from con_bench.envs.experts import ExploringExpert, OracleExpert
from con_bench.envs.room.env import ConRoomEnv
from con_bench.envs.room.navigation import STOP
from con_bench.envs.splits import official_protocol
from con_bench.evaluation.evaluator import agent_spec
from con_bench.streams.runner import run_stream


def _records(make_agent, seeds, steps, **env_kwargs):
    out = []
    for seed in seeds:
        env = ConRoomEnv(privileged=True, max_steps=steps, **env_kwargs)
        out.append([r for r in run_stream(env, make_agent(seed), 100 + seed) if not r.cut_off])
        env.close()
    return out


@pytest.mark.slow
def test_oracle_finds_nearly_every_goal():
    streams = _records(OracleExpert, range(8), 500)
    done = [r for stream in streams for r in stream]
    assert len(done) > 50  # 8 houses x 500 steps; goals are at least 4 m away
    assert np.mean([r.success for r in done]) >= 0.98
    # The lattice path is an idealisation of the continuous motion: the oracle stays close to it.
    ratio = np.mean([r.steps / r.shortest_path_length for r in done if r.success])
    assert 0.8 < ratio < 1.5, ratio


@pytest.mark.slow
def test_exploring_expert_succeeds_and_gets_faster_on_later_tasks():
    streams = _records(lambda seed: ExploringExpert(seed=seed), range(8), 600)
    done = [r for stream in streams for r in stream]
    assert np.mean([r.success for r in done]) >= 0.90
    first = np.mean([stream[0].steps for stream in streams])
    later = np.mean([r.steps for stream in streams for r in stream[5:]])
    assert later < 0.85 * first, (first, later)


def test_oracle_claims_with_stop():
    env = ConRoomEnv(privileged=True, max_steps=300, require_stop=True)
    obs, info = env.reset(seed=5)
    oracle = OracleExpert(seed=0)
    successes = 0
    for _ in range(300):
        action = oracle.act(obs, info)
        obs, reward, _, truncated, info = env.step(action)
        if info["task_success"]:
            assert action == STOP
            successes += 1
        if truncated:
            break
    assert successes >= 5
    env.close()


def test_exploring_expert_only_knows_what_it_has_seen():
    env = ConRoomEnv(privileged=True)
    obs, info = env.reset(seed=3)
    expert = ExploringExpert(seed=0)
    expert.reset()
    seen = set()
    for _ in range(40):
        seen |= set(info["privileged"]["visible_cells"].tolist())
        obs, _, _, _, info = env.step(expert.act(obs, info))
        assert set(np.flatnonzero(expert.memory[:-1]).tolist()) <= seen
        assert set(np.flatnonzero(expert.memory_object).tolist()) <= seen
    assert len(seen) < env.lattice.num_cells
    env.close()


@pytest.mark.slow
def test_a_random_walker_rarely_finds_a_goal():
    """A regression guard on the houses' difficulty: the random walker's success over a few test
    houses stays under the 15% the benchmark is built for (0.0 on the official 16 houses)."""
    spec = agent_spec("ConRoom-v0", official_protocol("ConRoom-v0"))
    loaded = load_agent(Path(__file__).parents[1] / "agents" / "random_agent.py", spec)
    outcomes = []
    for seed in (2_000_000, 2_000_001, 2_000_002):
        env = ConRoomEnv(max_steps=3000)
        observation, info = env.reset(seed=seed)
        loaded.reset([seed])
        truncated = False
        while not truncated:
            observation, _, _, truncated, info = env.step(loaded.agent.act(observation, info))
            if info["task_success"] or info["task_timeout"]:
                outcomes.append(info["task_success"])
        env.close()
    assert len(outcomes) >= 6
    assert np.mean(outcomes) <= 0.15, np.mean(outcomes)
