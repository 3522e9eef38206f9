"""benchmarks/goal_recency.py: each reached task is filed by how long before it began its goal was
last in view, counted as stated on a hand-made trajectory, and a dataset without the view labels is
refused by name."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from con_bench.training.datasets import GenerateSettings, generate
from tests.helpers import load_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def script():
    return load_module(ROOT / "benchmarks" / "goal_recency.py")


def trajectory():
    """12 steps, 2 goals. Task 0 (goal 0, steps 0-3): goal 0 comes into view at step 2, goal 1 at
    step 1. Task 1 (goal 1, steps 4-8): goal 1 was last in view at step 1, 3 steps before. Task 2
    (goal 0, steps 9-11) is still running when the trajectory ends."""
    visible = np.zeros((12, 2), dtype=bool)
    visible[1, 1] = visible[2, 0] = visible[3, 0] = visible[7, 1] = True
    task_index = np.array([0] * 4 + [1] * 5 + [2] * 3)
    success = np.zeros(12, dtype=bool)
    success[3] = success[8] = True
    goals = np.array([0] * 4 + [1] * 5 + [0] * 3, dtype=np.int16)
    return {"goals": goals, "task_index": task_index, "task_success": success, "goal_visible": visible}


def test_tasks_are_filed_by_when_their_goal_was_last_in_view(script):
    records = script.task_records(trajectory())
    assert records == [
        {"steps": 4, "last_in_view": None, "steps_until_in_view": 2},
        {"steps": 5, "last_in_view": 3, "steps_until_in_view": None},
    ]
    result = script.summary(records)
    assert result["tasks"] == 2
    assert result["by_last_in_view"] == [{"last_in_view": [1, 16], "tasks": 1, "mean_steps": 5.0, "median_steps": 5.0}]
    assert result["not_seen_before"] == {
        "tasks": 1,
        "mean_steps": 4.0,
        "median_steps": 4.0,
        "mean_steps_until_in_view": 2.0,
    }


def test_a_goal_in_view_at_its_tasks_first_step_counts_zero(script):
    data = trajectory()
    data["goal_visible"][4, 1] = True
    assert script.task_records(data)[1]["last_in_view"] == 0


def test_a_dataset_without_view_labels_is_refused_naming_the_flag(script, tmp_path, monkeypatch, capsys):
    generate(GenerateSettings("ConMaze-v0", tmp_path / "plain", n_envs=1, traj_len=40))
    monkeypatch.setattr(sys, "argv", ["goal_recency.py", str(tmp_path / "plain")])
    assert script.main() == 2
    assert "--perception-labels" in capsys.readouterr().err


def test_it_reads_a_generated_dataset_and_writes_its_figures(script, tmp_path, monkeypatch):
    generate(GenerateSettings("ConMaze-v0", tmp_path / "labelled", n_envs=2, traj_len=300, perception_labels=True))
    out = tmp_path / "recency.json"
    monkeypatch.setattr(sys, "argv", ["goal_recency.py", str(tmp_path / "labelled"), "--out", str(out)])
    assert script.main() == 0
    result = json.loads(out.read_text())[str(tmp_path / "labelled")]
    counted = sum(row["tasks"] for row in result["by_last_in_view"]) + result.get("not_seen_before", {}).get("tasks", 0)
    assert counted == result["tasks"] > 0
