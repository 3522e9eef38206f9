"""benchmarks/memory_horizon.py names each agent's runs so that no two agents share a folder."""

import re
from pathlib import Path

import pytest

from con_bench.errors import InvalidInput
from tests.helpers import load_module

memory_horizon = load_module(Path(__file__).parents[1] / "benchmarks" / "memory_horizon.py", "memory_horizon")


def test_agents_are_named_by_their_stem_when_it_is_unique():
    names = memory_horizon.agent_names([Path("agents/statelinformer.py"), Path("agents/statelinformer_stateless.py")])
    assert names == ["statelinformer", "statelinformer_stateless"]


def test_run_folder_agents_of_one_name_get_as_many_path_parts_as_tell_them_apart():
    agents = [
        Path("runs/seed2/stateful/agent.py"),
        Path("runs/seed2/stateless/agent.py"),
        Path("runs/seed3/stateful/agent.py"),
        Path("agents/oracle.py"),
    ]
    assert memory_horizon.agent_names(agents) == [
        "seed2-stateful-agent",
        "stateless-agent",
        "seed3-stateful-agent",
        "oracle",
    ]


def test_an_agent_given_twice_is_refused_naming_it():
    with pytest.raises(InvalidInput, match=re.escape("more than once: agents/../agents/oracle.py, agents/oracle.py")):
        memory_horizon.agent_names([Path("agents/oracle.py"), Path("agents/../agents/oracle.py")])


def test_a_run_without_a_finished_task_leaves_a_gap_in_the_plot_not_an_error(tmp_path):
    figures = {"value": 100.0, "ci": [90.0, 110.0]}
    empty = {"value": None, "ci": None}
    rows = [
        {"agent": "a", "forget": forget, "every": every, "steps_to_goal": f, "spl": f, "success_rate": f, "tasks": n}
        for forget, every, f, n in (
            (memory_horizon.KEPT, None, figures, 3),
            ("100", 100, empty, 0),
            ("1000", 1000, figures, 2),
            (memory_horizon.TASK_START, None, empty, 0),
        )
    ]
    memory_horizon.plot(rows, [100, 1000], tmp_path / "horizon.png")
    assert (tmp_path / "horizon.png").stat().st_size > 0
    assert "| a | every 100 steps | — | — | — | 0 |" in memory_horizon.markdown_table(rows)
