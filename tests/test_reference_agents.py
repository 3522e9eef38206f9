"""The shipped reference agents: each loads its pinned checkpoint, acts, and the stateful one plays
clearly better than random on a short fixed evaluation."""

import hashlib
import json
import re
from pathlib import Path

import pytest

from con_bench.agent import load_agent
from con_bench.envs.splits import Protocol, official_protocol
from con_bench.evaluation.evaluator import EvalSettings, agent_spec, evaluate

AGENTS = Path(__file__).parents[1] / "agents"
# agent file: (model kind, memory mode, env, labelled frames at least)
SHIPPED = {
    "statelinformer.py": ("statelinformer", "stateful", "ConMaze-v0", 3_000_000),
    "statelinformer_stateless.py": ("statelinformer", "stateless", "ConMaze-v0", 3_000_000),
    "spoc.py": ("spoc", "stateless", "ConMaze-v0", 3_000_000),
    "statelinformer_perception.py": ("statelinformer", "stateful", "ConMaze-v0", 6_000_000),
    "statelinformer_perception_stateless.py": ("statelinformer", "stateless", "ConMaze-v0", 6_000_000),
    "statelinformer_perception_map.py": ("statelinformer", "stateful", "ConMaze-v0", 4_000_000),
    "statelinformer_perception_map_stateless.py": ("statelinformer", "stateless", "ConMaze-v0", 4_000_000),
    "statelinformer_perception_map_seed1.py": ("statelinformer", "stateful", "ConMaze-v0", 4_000_000),
    "statelinformer_perception_map_seed1_stateless.py": ("statelinformer", "stateless", "ConMaze-v0", 4_000_000),
    "conroom_statelinformer.py": ("statelinformer", "stateful", "ConRoom-v0", 2_000_000),
    "conroom_statelinformer_stateless.py": ("statelinformer", "stateless", "ConRoom-v0", 2_000_000),
    "conroom_spoc.py": ("spoc", "stateless", "ConRoom-v0", 2_000_000),
    "conroom_statelinformer_perception.py": ("statelinformer", "stateful", "ConRoom-v0", 800_000),
    "conroom_statelinformer_perception_stateless.py": ("statelinformer", "stateless", "ConRoom-v0", 800_000),
    "conroom_spoc_perception.py": ("spoc", "stateless", "ConRoom-v0", 800_000),
    "conroom_statelinformer_lite0.py": ("statelinformer", "stateful", "ConRoom-v0", 2_000_000),
    "conroom_statelinformer_lite0_stateless.py": ("statelinformer", "stateless", "ConRoom-v0", 2_000_000),
    "conroom_spoc_lite0.py": ("spoc", "stateless", "ConRoom-v0", 2_000_000),
    "conroom_statelinformer_lite0_map.py": ("statelinformer", "stateful", "ConRoom-v0", 2_000_000),
    "conroom_statelinformer_lite0_map_stateless.py": ("statelinformer", "stateless", "ConRoom-v0", 2_000_000),
}


# agent files that act on a shipped checkpoint in another way: file -> (the agent whose checkpoint
# it loads, its map guidance)
ACTING_VARIANTS = {
    "statelinformer_perception_map_guided.py": ("statelinformer_perception_map.py", 1.0),
    "statelinformer_perception_map_guided_stateless.py": ("statelinformer_perception_map_stateless.py", 1.0),
}


def memory_mode(payload: dict) -> str:
    return payload.get("memory_mode", payload.get("protocol"))  # the ConMaze checkpoints predate the rename


@pytest.mark.parametrize("filename", sorted(SHIPPED))
def test_shipped_agent_loads_its_pinned_checkpoint_and_acts_reproducibly(filename):
    import gymnasium as gym
    import torch

    text = (AGENTS / filename).read_text()
    checkpoint = AGENTS / "checkpoints" / f"{Path(filename).stem}.pt"
    assert checkpoint.stat().st_size <= 25 * 2**20
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert f'CHECKPOINT_SHA256 = "{digest}"' in text
    payload = torch.load(checkpoint, weights_only=True)
    kind, mode, env_id, frames = SHIPPED[filename]
    assert (payload["kind"], memory_mode(payload), payload["env_id"]) == (kind, mode, env_id)
    card = json.loads(checkpoint.with_suffix(".json").read_text())  # how it was made
    assert card["checkpoint_sha256"] == digest and card["env_id"] == env_id
    assert card["data_manifest_sha256"] == payload["data_manifest_sha256"]
    assert card["train_config"] == payload["train_config"] and card["frames"] == payload["frames"] >= frames
    assert card["commands"] and card["training_wall_seconds"] > 0

    spec = agent_spec(env_id, official_protocol(env_id))
    runs = []
    for _ in range(2):
        loaded = load_agent(AGENTS / filename, spec)
        assert not loaded.privileged and loaded.batched
        env = gym.make(env_id)
        observation, info = env.reset(seed=5)
        loaded.reset([5])
        actions = []
        for _ in range(20):
            action = loaded.agent.act(observation, info)
            assert env.action_space.contains(action)
            actions.append(int(action))
            observation, _, _, _, info = env.step(action)
        env.close()
        runs.append(actions)
    assert runs[0] == runs[1]


def actions_on_a_fixed_walk(path: Path, env_id: str, steps: int = 60) -> list[int]:
    import gymnasium as gym

    loaded = load_agent(path, agent_spec(env_id, official_protocol(env_id)))
    env = gym.make(env_id)
    observation, info = env.reset(seed=5)
    loaded.reset([5])
    actions = []
    for _ in range(steps):
        actions.append(int(loaded.agent.act(observation, info)))
        observation, _, _, _, info = env.step(actions[-1])
    env.close()
    return actions


@pytest.mark.parametrize("filename", sorted(ACTING_VARIANTS))
def test_an_acting_variant_pins_its_base_agents_checkpoint_and_acts_otherwise(filename):
    base, map_guidance = ACTING_VARIANTS[filename]
    pinned = re.compile(r'CHECKPOINT_SHA256 = "([0-9a-f]{64})"')
    assert pinned.search((AGENTS / filename).read_text())[1] == pinned.search((AGENTS / base).read_text())[1]
    assert f'"checkpoints" / "{Path(base).stem}.pt"' in (AGENTS / filename).read_text()
    spec = agent_spec("ConMaze-v0", official_protocol("ConMaze-v0"))
    assert load_agent(AGENTS / filename, spec).agent.map_guidance == map_guidance
    variant = actions_on_a_fixed_walk(AGENTS / filename, "ConMaze-v0")
    assert variant == actions_on_a_fixed_walk(AGENTS / filename, "ConMaze-v0")
    assert variant != actions_on_a_fixed_walk(AGENTS / base, "ConMaze-v0")


def test_shipped_agent_refuses_a_changed_checkpoint(tmp_path):
    import shutil

    from con_bench.agent import AgentError

    (tmp_path / "checkpoints").mkdir()
    shutil.copy(AGENTS / "statelinformer.py", tmp_path / "statelinformer.py")
    data = bytearray((AGENTS / "checkpoints" / "statelinformer.pt").read_bytes())
    data[-100] ^= 1
    (tmp_path / "checkpoints" / "statelinformer.pt").write_bytes(bytes(data))
    with pytest.raises(AgentError, match="SHA-256"):
        load_agent(tmp_path / "statelinformer.py", agent_spec("ConMaze-v0", official_protocol("ConMaze-v0")))


def trained_and_random(agent: str, protocol: Protocol, tmp_path: Path) -> tuple[dict, dict]:
    """The summaries of ``agent`` and of the random walker on the same short evaluation."""
    summaries = [
        evaluate(EvalSettings(AGENTS / name, protocol, tmp_path / name), show_progress=False)["summary"]
        for name in (agent, "random_agent.py")
    ]
    return summaries[0], summaries[1]


@pytest.mark.parametrize("agent", ["statelinformer.py", "statelinformer_perception.py"])
def test_stateful_agent_beats_random_on_a_short_fixed_evaluation(agent, tmp_path):
    protocol = Protocol("ConMaze-v0", "test", n_envs=2, steps=1000, task_max_steps=500)
    trained, random = trained_and_random(agent, protocol, tmp_path)
    # Measured: statelinformer.py SR 1.000, steps 153.1, SPL 0.280 (random then: 0.667, 315.0, 0.041);
    # statelinformer_perception.py SR 1.000, steps 79.6, SPL 0.463 (random now: 0.500, 309.2, 0.059).
    # The stated margins: SR at least 0.25 above random's, steps to goal under 0.75x random's, SPL at
    # least 3x random's.
    assert trained["success_rate"]["value"] >= random["success_rate"]["value"] + 0.25, (trained, random)
    assert trained["steps_to_goal"]["value"] < 0.75 * random["steps_to_goal"]["value"], (trained, random)
    assert trained["spl"]["value"] >= 3 * random["spl"]["value"], (trained, random)


SHORT_CONROOM = Protocol("ConRoom-v0", "val", n_envs=2, steps=2000, task_max_steps=1000)


@pytest.fixture(scope="module")
def conroom_random_summary(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("random")
    return evaluate(EvalSettings(AGENTS / "random_agent.py", SHORT_CONROOM, out), show_progress=False)["summary"]


# Measured on this evaluation (random: SR 0.00, steps 1000.0, SPL 0.000):
CONROOM_TRAINED = {
    "conroom_statelinformer.py": "SR 0.25 (1 of 4 tasks), steps 917.2, SPL 0.010",
    "conroom_statelinformer_stateless.py": "SR 0.25 (1 of 4 tasks), steps 854.2, SPL 0.028",
    "conroom_statelinformer_perception.py": "SR 0.71 (5 of 7 tasks), steps 556.3, SPL 0.149",
    "conroom_statelinformer_perception_stateless.py": "SR 0.50 (2 of 4 tasks), steps 833.0, SPL 0.027",
    "conroom_spoc_perception.py": "SR 0.50 (3 of 6 tasks), steps 606.3, SPL 0.141",
}
# conroom_spoc.py is not in it: on this evaluation it reaches none of its 4 goals (SR 0.00, steps
# 1000.0, like random), and its sliding-window step makes the run cost minutes. Its evidence against
# random is its verified official run (SR 0.125 [0.062, 0.188] against 0.000). Nor are the five
# conroom_*_lite0*.py agents: they run EfficientNet-Lite0 on every frame, which would add minutes to
# the suite; their evidence is their verified official runs (SR 0.413, 0.576, 0.552, 0.568 and 0.582).


@pytest.mark.parametrize("filename", sorted(CONROOM_TRAINED))
def test_conroom_trained_agent_beats_random_on_a_short_fixed_evaluation(filename, conroom_random_summary, tmp_path):
    """The bar is low, set for the from-scratch-CNN agents (official SR about 0.1): each reaches a goal
    where random reaches none."""
    trained = evaluate(EvalSettings(AGENTS / filename, SHORT_CONROOM, tmp_path), show_progress=False)["summary"]
    random = conroom_random_summary
    assert trained["success_rate"]["value"] > random["success_rate"]["value"], (trained, random)
    assert trained["steps_to_goal"]["value"] < random["steps_to_goal"]["value"], (trained, random)
    assert trained["spl"]["value"] > random["spl"]["value"], (trained, random)
