"""docs/agents.md is a contract: its example agent is read from the page itself and run on both envs,
and its table of action names is checked against the specs the evaluator builds."""

import re
from pathlib import Path

import pytest

import con_bench
from tests.helpers import load_module

DOC = Path(__file__).resolve().parent.parent / "docs" / "agents.md"
MOVES = {"move_forward", "turn_left", "turn_right"}  # what the example means to do, on any env


def example_agent_file(tmp_path: Path) -> Path:
    """The page's first Python block that defines make_agent, as the file a reader would save."""
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)
    code = next((b for b in blocks if "def make_agent(spec)" in b), None)
    assert code is not None, f"{DOC} has no python block defining make_agent(spec)"
    path = tmp_path / "my_agent.py"
    path.write_text(code)
    return path


@pytest.mark.parametrize("env_id, steps", [("ConMaze-v0", 300), ("ConRoom-v0", 40)])
def test_the_example_agent_runs_on_both_envs_and_means_the_same_moves(tmp_path, env_id, steps):
    module = load_module(example_agent_file(tmp_path), "docs_my_agent")
    spec = con_bench.make_spec(env_id, n_envs=1, steps=steps)
    agent = module.make_agent(spec)
    used = []
    act = agent.act

    def recording_act(observation, info):
        action = act(observation, info)
        used.append(spec.action_names[action])
        return action

    agent.act = recording_act
    results = con_bench.evaluate_agent(agent, env_id, n_envs=1, steps=steps)
    assert results["complete"] and results["error"] is None
    assert results["agent"]["name"] == "random_walker"
    assert len(used) == steps
    # By name, the example walks and turns on both envs (never backward on ConRoom, whose 1 and 2
    # are move_backward and turn_left), mostly forward.
    assert set(used) == MOVES
    assert used.count("move_forward") > steps / 2


def test_the_example_agent_file_evaluates_as_the_page_says(tmp_path):
    path = example_agent_file(tmp_path)
    first = con_bench.evaluate_agent(path, "ConMaze-v0", n_envs=2, steps=300)
    again = con_bench.evaluate_agent(path, "ConMaze-v0", n_envs=2, steps=300)
    assert first["complete"] and first["agent"]["file"] == "my_agent.py"
    assert first["tasks"] == again["tasks"]  # seeded from reset(seed=...): reproducible, as the comment says


def table_row(label: str) -> list[str]:
    row = next(line for line in DOC.read_text().splitlines() if line.startswith(f"| {label} |"))
    return [cell.strip() for cell in row.strip("|").split("|")][1:]


@pytest.mark.parametrize("column, env_id", [(0, "ConMaze-v0"), (1, "ConRoom-v0")])
def test_the_pages_spec_table_matches_the_evaluators_specs(column, env_id):
    spec = con_bench.make_spec(env_id)
    names = re.findall(r"`(\w+)`", table_row("`spec.action_names`")[column])
    assert tuple(names) == spec.action_names
    assert table_row("`spec.action_space`")[column] == f"`{spec.action_space}`"
    image = spec.observation_space["image"]
    assert f"({', '.join(map(str, image.shape))})" in table_row('`observation["image"]`')[column]
    assert f"`Discrete({spec.observation_space['goal'].n})`" in table_row('`observation["goal"]`')[column]
    assert table_row("official `spec.protocol.task_max_steps`")[column] == str(spec.protocol.task_max_steps)
