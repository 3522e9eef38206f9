"""The memoryless heuristic baseline (agents/forward_until_stuck.py): its rule on hand-made views,
reproducible on both envs, and above random on a fixed ConMaze evaluation."""

from pathlib import Path

import numpy as np
import pytest

import con_bench
from con_bench.api import make_spec
from tests.helpers import load_module

AGENT_FILE = Path(__file__).parents[1] / "agents" / "forward_until_stuck.py"


def _module():
    return load_module(AGENT_FILE)


def test_it_walks_while_the_view_changes_and_turns_when_a_move_forward_changes_nothing(monkeypatch):
    module = _module()
    monkeypatch.setattr(module, "RANDOM_TURN_PROBABILITY", 0.0)
    agent = module.make_agent(make_spec("ConMaze-v0"))
    agent.reset(seed=1)
    forward, turns = agent.forward, set(agent.turns)
    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(3)]
    assert agent.act({"image": views[0], "goal": 0}, {}) == forward
    assert agent.act({"image": views[1], "goal": 0}, {}) == forward  # the view changed: keep walking
    assert agent.act({"image": views[1], "goal": 0}, {}) in turns  # it did not: a wall, turn
    assert agent.act({"image": views[1], "goal": 0}, {}) == forward  # after a turn, try forward again
    assert agent.act({"image": views[2], "goal": 0}, {}) == forward


def test_it_turns_at_random_about_as_often_as_it_says():
    module = _module()
    agent = module.make_agent(make_spec("ConMaze-v0"))
    agent.reset(seed=2)
    rng = np.random.default_rng(0)
    actions = [
        agent.act({"image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), "goal": 0}, {}) for _ in range(4000)
    ]
    turned = np.mean([a != agent.forward for a in actions])
    assert abs(turned - module.RANDOM_TURN_PROBABILITY) < 0.02


@pytest.mark.parametrize("env_id, steps", [("ConMaze-v0", 600), ("ConRoom-v0", 150)])
def test_it_is_reproducible_on_both_envs(env_id, steps):
    runs = [con_bench.evaluate_agent(AGENT_FILE, env_id, n_envs=1, steps=steps)["tasks"] for _ in range(2)]
    assert runs[0] == runs[1] and runs[0]


def test_it_beats_random_on_a_fixed_conmaze_evaluation():
    summaries = {
        name: con_bench.evaluate_agent(AGENT_FILE.parent / name, "ConMaze-v0", n_envs=4, steps=5000)["summary"]
        for name in ("forward_until_stuck.py", "random_agent.py")
    }
    heuristic, random = summaries["forward_until_stuck.py"], summaries["random_agent.py"]
    # Measured: SR 0.423 vs 0.273, SPL 0.072 vs 0.022 (official protocol: 0.539 vs 0.288).
    assert heuristic["success_rate"]["value"] >= random["success_rate"]["value"] + 0.1, (heuristic, random)
    assert heuristic["spl"]["value"] >= 2 * random["spl"]["value"], (heuristic, random)
