import numpy as np
import pytest

from con_bench.envs.experts import ExploringExpert, OracleExpert
from con_bench.envs.maze import ConMazeEnv
from con_bench.streams.runner import run_stream
from tests.helpers import load_module


@pytest.mark.parametrize("require_stop", [False, True])
def test_oracle_steps_equal_shortest_path(require_stop):
    for seed in range(4):
        env = ConMazeEnv(privileged=True, max_steps=1500, require_stop=require_stop)
        records = run_stream(env, OracleExpert(), seed)
        done = [r for r in records if not r.cut_off]
        assert len(done) > 50
        assert all(r.success for r in done)
        assert all(r.steps == r.shortest_path_length for r in done)


@pytest.mark.slow
def test_exploring_expert_succeeds_and_gets_faster_with_memory():
    first, later, successes, total = [], [], 0, 0
    for seed in range(16):
        env = ConMazeEnv(privileged=True, max_steps=5000)
        records = [r for r in run_stream(env, ExploringExpert(seed=seed), 1000 + seed) if not r.cut_off]
        successes += sum(r.success for r in records)
        total += len(records)
        first.append(records[0].steps)
        later.extend(r.steps for r in records[9:])
    assert successes / total >= 0.95
    assert np.mean(later) < 0.75 * np.mean(first), (np.mean(first), np.mean(later))


def test_exploring_expert_only_knows_what_it_has_seen():
    env = ConMazeEnv(privileged=True)
    obs, info = env.reset(seed=3)
    expert = ExploringExpert()
    expert.reset()
    seen = set()
    for _ in range(60):
        seen |= set(info["privileged"]["visible_cells"].tolist())
        obs, _, _, _, info = env.step(expert.act(obs, info))
        known = set(np.flatnonzero(expert.memory[:-1]).tolist())
        assert known <= seen
        remembered = set(np.flatnonzero(expert.memory_object != 0).tolist())
        assert remembered <= seen
    assert len(seen) < 225


def test_partial_memory_forgets():
    def known_after(keep_ratio):
        env = ConMazeEnv(privileged=True)
        obs, info = env.reset(seed=4)
        expert = ExploringExpert(keep_ratio=keep_ratio, seed=0)
        expert.reset()
        for _ in range(300):
            obs, _, _, _, info = env.step(expert.act(obs, info))
        return (expert.memory[:-1] > 0).sum()

    assert known_after(0.05) < known_after(1.0)


def test_noise_schedule_and_behaviour_policy():
    expert = ExploringExpert(noise_start=1.2, noise_end=0.2, noise_decay_steps=100)
    assert expert.noise() == 1.0  # clipped
    expert.steps = 50
    assert expert.noise() == pytest.approx(0.7)
    expert.steps = 10_000
    assert expert.noise() == pytest.approx(0.2)
    rng = np.random.default_rng(0)
    policies = [ExploringExpert.behaviour(rng) for _ in range(50)]
    assert all(0.05 <= p.keep_ratio <= 1.0 and 0.5 <= p.noise_start <= 1.5 and p.noise_end <= 0.5 for p in policies)
    env = ConMazeEnv(privileged=True, max_steps=2000)
    records = run_stream(env, policies[0], 0)
    assert sum(r.success for r in records) > 5  # noisy, but still navigates


def test_exploring_expert_with_require_stop():
    env = ConMazeEnv(privileged=True, max_steps=2000, require_stop=True)
    records = [r for r in run_stream(env, ExploringExpert(), 5) if not r.cut_off]
    assert np.mean([r.success for r in records]) >= 0.95


def test_expert_arguments_are_checked():
    with pytest.raises(ValueError, match="keep_ratio"):
        ExploringExpert(keep_ratio=1.5)
    with pytest.raises(ValueError, match="unknown_cost"):
        ExploringExpert(unknown_cost=0.5)


def _load_agent_file(name):
    from pathlib import Path

    return load_module(Path(__file__).parents[1] / "agents" / name).make_agent(None)


def test_episodic_expert_forgets_at_each_task_start_and_pays_for_it():
    episodic = _load_agent_file("exploring_expert_episodic.py")
    env = ConMazeEnv(privileged=True, max_steps=3000)
    obs, info = env.reset(seed=1000)
    episodic.reset()
    task_starts = 0
    for _ in range(3000):
        if info["task_step"] == 0:
            task_starts += 1
            visible = set(info["privileged"]["visible_cells"].tolist())
            obs, _, _, truncated, info = env.step(episodic.act(obs, info))
            # Right after a task start its map holds the current view and nothing older.
            assert set(np.flatnonzero(episodic.memory[:-1]).tolist()) <= visible
        else:
            obs, _, _, truncated, info = env.step(episodic.act(obs, info))
        if truncated:
            break
    assert task_starts > 10
    steps = {}
    for name, agent in (("stream", ExploringExpert()), ("episodic", _load_agent_file("exploring_expert_episodic.py"))):
        records = []
        for s in range(4):
            agent.reset(seed=s)  # its random fallback moves, reproducibly (run_stream's reset keeps them)
            records += run_stream(ConMazeEnv(privileged=True, max_steps=2000), agent, 1000 + s)
        assert all(r.success for r in records if not r.cut_off)
        steps[name] = np.mean([r.steps for r in records if not r.cut_off])
    assert steps["episodic"] > 1.5 * steps["stream"], steps
