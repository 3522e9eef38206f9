"""The scorer on hand-computed task lists."""

import pytest

from con_bench.evaluation.scoring import prior_visits, score, task_spl


def task(seed, index, goal, start, steps, success, shortest, cut_off=False):
    return {
        "env_seed": seed,
        "task_index": index,
        "goal": goal,
        "goal_text": "",
        "start_step": start,
        "steps": steps,
        "success": success,
        "timeout": not success and not cut_off,
        "shortest_path_length": shortest,
        "cut_off": cut_off,
    }


TASKS = [
    task(1, 0, 3, 0, 10, True, 5),  # SPL 0.5
    task(1, 1, 4, 10, 500, False, 20),  # timeout: counts the cap, SPL 0
    task(1, 2, 3, 510, 4, True, 4),  # SPL 1
    task(1, 3, 4, 514, 6, False, 9, cut_off=True),
    task(2, 0, 7, 0, 8, True, 8),  # SPL 1
]


def test_summary_on_a_hand_computed_list():
    summary = score(TASKS, [1, 2], stream_steps=520, context_bin=500)["summary"]
    assert summary["tasks"] == 4 and summary["cut_off_tasks"] == 1 and summary["environments"] == 2
    assert summary["success_rate"]["value"] == pytest.approx(0.75)
    assert summary["steps_to_goal"]["value"] == pytest.approx((10 + 500 + 4 + 8) / 4)
    assert summary["spl"]["value"] == pytest.approx((0.5 + 0 + 1 + 1) / 4)
    for metric in ("success_rate", "steps_to_goal", "spl"):
        low, high = summary[metric]["ci"]
        assert low <= summary[metric]["value"] <= high


def test_context_curve_groups_tasks_by_start_step():
    curves = score(TASKS, [1, 2], stream_steps=1000, context_bin=500)["curves"]
    first, second = curves["by_context"]
    assert (first["start"], first["end"], second["start"], second["end"]) == (0, 500, 500, 1000)
    assert first["tasks"] == 3 and second["tasks"] == 1  # the cut-off task is in no bin
    assert first["success_rate"]["value"] == pytest.approx(2 / 3)
    assert second["steps_to_goal"]["value"] == 4


def test_prior_visits_count_earlier_successes_on_the_same_goal():
    assert prior_visits(TASKS) == [0, 0, 1, 0, 0]
    revisit = score(TASKS, [1, 2], stream_steps=520)["curves"]["by_prior_visits"]
    assert revisit[0]["tasks"] == 3 and revisit[1]["tasks"] == 1
    assert revisit[1]["steps_to_goal"]["value"] == 4
    assert revisit[4]["or_more"] and revisit[4]["tasks"] == 0


def test_no_completed_tasks():
    result = score([task(1, 0, 3, 0, 50, False, 5, cut_off=True)], [1], stream_steps=50)
    summary = result["summary"]
    assert summary["tasks"] == 0 and summary["cut_off_tasks"] == 1
    assert summary["success_rate"] == {"value": None, "ci": None}
    assert all(b["tasks"] == 0 for b in result["curves"]["by_context"])
    assert score([], [1, 2], stream_steps=100)["summary"]["spl"]["value"] is None


def test_all_timeouts():
    tasks = [task(1, i, i % 2, i * 500, 500, False, 30) for i in range(4)]
    summary = score(tasks, [1], stream_steps=2000)["summary"]
    assert summary["success_rate"]["value"] == 0.0 and summary["spl"]["value"] == 0.0
    assert summary["steps_to_goal"]["value"] == 500
    assert summary["steps_to_goal"]["ci"] == [500.0, 500.0]


def test_bootstrap_is_over_environments_and_deterministic():
    tasks = [task(s, i, i % 3, i * 10, 10, s % 2 == 0, 10) for s in range(6) for i in range(5)]
    a = score(tasks, list(range(6)), stream_steps=100)["summary"]["success_rate"]
    b = score(tasks, list(range(6)), stream_steps=100)["summary"]["success_rate"]
    assert a == b and a["value"] == 0.5
    low, high = a["ci"]
    assert low < 0.5 < high  # envs disagree completely, so the interval is wide
    one_env = score([task(1, 0, 0, 0, 10, True, 10)], [1], stream_steps=100)["summary"]["success_rate"]
    assert one_env["ci"] == [1.0, 1.0]


def test_spl_edge_cases():
    assert task_spl(True, 5, 5) == 1.0 and task_spl(True, 5, 20) == 0.25 and task_spl(False, 5, 5) == 0.0
    assert task_spl(True, 5, 3) == 1.0  # never above 1


def test_unknown_env_seed_is_an_error():
    with pytest.raises(ValueError, match="env seeds not in the run"):
        score(TASKS, [1], stream_steps=520)
