"""benchmarks/seed_pairs.py: the stateful/stateless comparison pooled over training seeds."""

import json
from pathlib import Path

import pytest

from con_bench.envs.splits import Protocol
from con_bench.errors import InvalidInput
from con_bench.evaluation.scoring import paired_comparison
from tests.helpers import evaluate_quietly, load_module

ROOT = Path(__file__).parents[1]
seed_pairs = load_module(ROOT / "benchmarks" / "seed_pairs.py", "seed_pairs")


def task(scene: int, steps: int, success: bool = True, shortest: int = 10, cut_off: bool = False) -> dict:
    return {"env_seed": scene, "steps": steps, "success": success, "shortest_path_length": shortest, "cut_off": cut_off}


def test_the_pooled_figures_are_each_modes_tasks_over_all_its_seeds():
    stateful = [[task(1, 10), task(2, 20)], [task(1, 30, success=False), task(2, 40, cut_off=True)]]
    stateless = [[task(1, 40)], [task(1, 20), task(2, 20)]]
    pooled = seed_pairs.pooled_comparison(stateful, stateless, [1, 2], stream_steps=1000)
    # stateful: steps 10, 20, 30 (the cut-off task is left out), 2 of 3 reached; stateless: 40, 20, 20, all
    assert pooled["steps_to_goal"]["stateful"] == pytest.approx(20.0)
    assert pooled["steps_to_goal"]["stateless"] == pytest.approx(80 / 3)
    assert pooled["steps_to_goal"]["ratio"]["value"] == pytest.approx(4 / 3)
    assert pooled["success_rate"]["difference"]["value"] == pytest.approx(1 - 2 / 3)
    # SPL per task: shortest / max(shortest, steps) when reached: stateful 1, 0.5, 0; stateless 0.25, 0.5, 0.5
    assert pooled["spl"]["difference"]["value"] == pytest.approx(1.25 / 3 - 1.5 / 3)
    for figure in seed_pairs.FIGURES:
        for kind in ("difference", "ratio"):
            for ci in ("ci", "ci_seeds"):
                low, high = pooled[figure][kind][ci]
                assert low <= high


def test_seeds_that_trained_alike_add_nothing_to_the_ci():
    stateful = [task(s, 10 + 7 * s + k) for s in range(6) for k in range(3)]
    stateless = [task(s, 30 - 3 * s + 2 * k) for s in range(6) for k in range(2)]
    pooled = seed_pairs.pooled_comparison(
        [stateful, stateful], [stateless, stateless], list(range(6)), stream_steps=1000
    )
    for figure in seed_pairs.FIGURES:
        for kind in ("difference", "ratio"):
            assert pooled[figure][kind]["ci_seeds"] == pytest.approx(pooled[figure][kind]["ci"])


def test_one_seed_pooled_is_that_seeds_paired_comparison_and_its_seed_ci_adds_nothing():
    stateful = [[task(s, 10 + 7 * s + k) for s in range(6) for k in range(3)]]
    stateless = [[task(s, 30 - 3 * s + 2 * k) for s in range(6) for k in range(2)]]
    pooled = seed_pairs.pooled_comparison(stateful, stateless, list(range(6)), stream_steps=1000)
    paired = paired_comparison(stateful[0], stateless[0], list(range(6)), stream_steps=1000)
    for figure in seed_pairs.FIGURES:
        assert pooled[figure]["stateful"] == pytest.approx(paired[figure]["reference"])
        assert pooled[figure]["stateless"] == pytest.approx(paired[figure]["other"])
        assert pooled[figure]["ratio"]["ci_seeds"] == pooled[figure]["ratio"]["ci"]


def test_unequal_seed_counts_are_refused_naming_the_flags(tmp_path):
    with pytest.raises(InvalidInput, match="as many stateless runs"):
        seed_pairs.pooled_comparison([[task(1, 10)]], [], [1], stream_steps=1000)
    with pytest.raises(InvalidInput, match="--stateful and --stateless"):
        seed_pairs.load_pairs([tmp_path / "a.json"], [])


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("seed-pairs")
    protocol = Protocol("ConMaze-v0", "val", n_envs=2, steps=300, task_max_steps=150)
    other = Protocol("ConMaze-v0", "val", n_envs=3, steps=300, task_max_steps=150)
    runs = {}
    for name, agent, proto in (
        ("a", "random_agent.py", protocol),
        ("b", "forward_until_stuck.py", protocol),
        ("elsewhere", "random_agent.py", other),
    ):
        evaluate_quietly(ROOT / "agents" / agent, proto, out / name)
        runs[name] = out / name / "results.json"
    return runs


def test_the_command_prints_each_seed_and_the_pool_and_writes_them(short_runs, tmp_path, capsys):
    a, b = short_runs["a"], short_runs["b"]
    figures_file = tmp_path / "pairs.json"
    assert (
        seed_pairs.main(["--stateful", str(a), str(b), "--stateless", str(b), str(a), "--out", str(figures_file)]) == 0
    )
    printed = capsys.readouterr().out
    assert "pair 0 (a / b)" in printed and "pair 1 (b / a)" in printed and "pooled over the 2 seeds" in printed
    figures = json.loads(figures_file.read_text())
    # the two seed pairs are mirror images, so pooled the modes hold the same tasks and tie exactly
    first, second = figures["per_seed"]
    assert first["steps_to_goal"]["ratio"]["value"] == pytest.approx(1 / second["steps_to_goal"]["ratio"]["value"])
    assert figures["pooled"]["steps_to_goal"]["ratio"]["value"] == pytest.approx(1.0)
    assert figures["pooled"]["success_rate"]["difference"]["value"] == pytest.approx(0.0)


def test_runs_on_other_scenes_are_refused_naming_the_file(short_runs, capsys):
    a, elsewhere = short_runs["a"], short_runs["elsewhere"]
    assert seed_pairs.main(["--stateful", str(a), "--stateless", str(elsewhere)]) == 2
    error = capsys.readouterr().err
    assert str(elsewhere) in error and "different scenes" in error
