"""con-bench train-rl: PPO and recurrent PPO train on train scenes, checkpoint, resume and evaluate;
the shipped RL agents load and act."""

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from con_bench.agent import load_agent
from con_bench.cli import main
from con_bench.envs.splits import SPLITS, Protocol
from con_bench.evaluation.evaluator import EvalSettings, agent_spec, evaluate
from con_bench.training.rl import (
    RLAgent,
    RLSettings,
    StepPenalty,
    binned_task_metrics,
    read_metrics,
    scenes_started,
    train_rl,
    train_scene_seeds,
)
from con_bench.training.vec_env import make_vec_env

# 256 timesteps per rollout; a training stream is one 500-step task cap long, so every stream ends at
# least one task (reached, or timed out on its last step).
TINY = dict(n_envs=4, n_steps=64, n_epochs=1, stream_steps=500, checkpoint_every=512)
AGENTS = Path(__file__).resolve().parents[1] / "agents"


def test_training_scenes_are_train_split_and_fixed_by_the_seed():
    first = list(itertools.islice(train_scene_seeds(3), 50))
    assert first == list(itertools.islice(train_scene_seeds(3), 50)) != list(itertools.islice(train_scene_seeds(4), 50))
    assert all(s in SPLITS["train"] for s in first) and len(set(first)) == 50


def test_a_resumed_run_starts_its_streams_on_the_scenes_after_those_it_had_begun():
    settings = RLSettings("ppo", "unused", n_envs=4, stream_steps=100)
    # 4 streams begun at the start, 4 more after every 100 steps of each env (400 timesteps)
    assert [scenes_started(settings, t) for t in (4, 396, 400, 1200, 1204)] == [4, 4, 8, 16, 16]
    order = list(itertools.islice(train_scene_seeds(3), 30))
    assert list(itertools.islice(train_scene_seeds(3, start=8), 22)) == order[8:]


def test_new_streams_take_the_next_training_scene():
    seeds = iter([5, 6, 7, 8, 9, 10])
    vec = make_vec_env("ConMaze-v0", 2, scene_seeds=seeds, max_steps=10)
    vec.reset()
    for _ in range(10):
        vec.step_async(np.zeros(2, dtype=int))
        vec.step_wait()
    assert next(seeds) == 9  # 5, 6 at reset, 7, 8 when both streams ended at step 10


def test_the_step_penalty_shapes_every_reward():
    plain = make_vec_env("ConMaze-v0", 2, seed=1, max_steps=30)
    shaped = StepPenalty(make_vec_env("ConMaze-v0", 2, seed=1, max_steps=30), 0.01)
    plain.reset(), shaped.reset()
    for a in np.random.default_rng(0).integers(3, size=(30, 2)):
        plain.step_async(a), shaped.step_async(a)
        assert np.allclose(plain.step_wait()[1] - 0.01, shaped.step_wait()[1])


def agent_file(tmp_path, checkpoint, algo):
    agent = tmp_path / f"{algo}_agent.py"
    agent.write_text(
        "from con_bench.training.rl import RLAgent\n"
        f"def make_agent(spec):\n    return RLAgent({str(checkpoint)!r}, {algo!r}, 'tiny {algo}')\n"
    )
    return agent


def test_ppo_trains_checkpoints_resumes_and_evaluates_reproducibly(tmp_path):
    out = tmp_path / "ppo"
    summary = train_rl(RLSettings("ppo", out, timesteps=1024, **TINY), show_progress=False)
    assert summary["timesteps"] == 1024 and (out / "latest.zip").exists()
    assert json.loads((out / "config.json").read_text())["algo"] == "ppo"
    with pytest.raises(ValueError, match="--resume"):
        train_rl(RLSettings("ppo", out, timesteps=2048, **TINY), show_progress=False)
    with pytest.raises(ValueError, match="holds a run with another"):
        train_rl(RLSettings("ppo", out, timesteps=2048, seed=9, **TINY), resume=True, show_progress=False)
    # A run stopped after its last checkpoint logged rollouts it will train again: they are dropped.
    with open(out / "metrics.csv", "a", newline="") as f:
        csv.writer(f).writerow([1280, 3, 0.5, 100.0, 9.0])
    resumed = train_rl(RLSettings("ppo", out, timesteps=2048, **TINY), resume=True, show_progress=False)
    assert resumed["timesteps"] == 2048
    rows = read_metrics(out)
    assert [int(r["timesteps"]) for r in rows] == list(range(256, 2049, 256))
    assert all(float(a["wall_seconds"]) < float(b["wall_seconds"]) for a, b in zip(rows, rows[1:]))
    # Every stream ends a task within its 500 steps; a task's length is counted, not read from the
    # info (which already shows the next task, at step 0).
    ended = [r for r in rows if int(r["tasks"])]
    assert sum(int(r["tasks"]) for r in ended) >= 4
    assert all(1 <= float(r["mean_task_steps"]) <= 500 for r in ended)
    card = json.loads((out / "summary.json").read_text())
    assert card["timesteps"] == 2048 and card["config"]["algo"] == "ppo"
    assert card["wall_seconds"] == float(rows[-1]["wall_seconds"])

    # The whole model and the policy alone (policy.pt, what agents ship) act the same.
    model, policy = agent_file(tmp_path, out / "latest.zip", "ppo"), agent_file(tmp_path, out / "policy.pt", "ppo")
    assert (out / "policy.pt").stat().st_size < (out / "latest.zip").stat().st_size / 2
    protocol = Protocol("ConMaze-v0", n_envs=2, steps=100, task_max_steps=50)
    runs = [
        evaluate(EvalSettings(agent_path=agent, protocol=protocol, out_dir=tmp_path / f"eval{i}"), show_progress=False)
        for i, agent in enumerate([model, model, policy])
    ]
    assert runs[0]["complete"] and runs[0]["agent"]["batched"]
    assert runs[0]["tasks"] == runs[1]["tasks"] == runs[2]["tasks"]  # sampled, but seeded per stream


def test_recurrent_ppo_trains_and_its_agent_keeps_the_lstm_state_over_the_stream(tmp_path):
    out = tmp_path / "rppo"
    assert train_rl(RLSettings("recurrent-ppo", out, timesteps=1024, **TINY), show_progress=False)["timesteps"] == 1024
    resumed = train_rl(RLSettings("recurrent-ppo", out, timesteps=2048, **TINY), resume=True, show_progress=False)
    assert resumed["timesteps"] == 2048
    agent = agent_file(tmp_path, out / "policy.pt", "recurrent-ppo")
    protocol = Protocol("ConMaze-v0", n_envs=1, steps=40, task_max_steps=20)
    results = evaluate(EvalSettings(agent_path=agent, protocol=protocol, out_dir=tmp_path / "e"), show_progress=False)
    assert results["complete"] and sum(t["steps"] for t in results["tasks"]) == 40


def test_cli_reports_bad_settings(tmp_path, capsys):
    assert main(["train-rl", "--algo", "ppo", "--out", str(tmp_path / "x"), "--timesteps", "0"]) == 2
    assert "timesteps must be >= 1" in capsys.readouterr().err
    assert main(["train-rl", "--algo", "ppo", "--out", str(tmp_path / "y"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


@pytest.mark.parametrize("file", ["ppo.py", "recurrent_ppo.py"])
def test_the_shipped_rl_agents_load_and_act(tmp_path, file):
    protocol = Protocol("ConMaze-v0", n_envs=2, steps=60)
    loaded = load_agent(AGENTS / file, agent_spec("ConMaze-v0", protocol))
    assert loaded.batched
    settings = [EvalSettings(agent_path=AGENTS / file, protocol=protocol, out_dir=tmp_path / f"e{i}") for i in range(2)]
    runs = [evaluate(s, show_progress=False) for s in settings]
    assert runs[0]["complete"] and sum(t["steps"] for t in runs[0]["tasks"]) == 2 * 60
    assert runs[0]["tasks"] == runs[1]["tasks"]


def test_an_rl_checkpoint_is_refused_for_other_weights_or_another_env():
    checkpoint = AGENTS / "checkpoints" / "ppo.pt"
    with pytest.raises(ValueError, match="SHA-256"):
        RLAgent(checkpoint, "ppo", "ppo", sha256="0" * 64)
    room = agent_spec("ConRoom-v0", Protocol("ConRoom-v0", n_envs=1, steps=10))
    with pytest.raises(ValueError, match="trained on other spaces than ConRoom-v0's"):
        RLAgent(checkpoint, "ppo", "ppo", spec=room)


@pytest.mark.parametrize("algo, file", [("ppo", "ppo.pt"), ("recurrent-ppo", "recurrent_ppo.pt")])
def test_an_rl_agent_reset_without_seeds_acts_for_every_stream_of_the_batch(algo, file):
    # A user's own loop: reset() names no seeds, then three streams step together.
    env = make_vec_env("ConMaze-v0", 3, seed=0)
    observations = env.reset()
    infos = [{"task_step": 0}] * 3
    agent = RLAgent(AGENTS / "checkpoints" / file, algo, algo)
    agent.reset()
    first = agent.act_batch(observations, infos)
    assert first.shape == (3,)
    agent.reset(seeds=[0, 1, 2])  # stream i without seeds draws as if seeded with i
    assert np.array_equal(agent.act_batch(observations, infos), first)


def test_learning_curve_points_weight_each_stretch_by_its_tasks(tmp_path):
    def row(t, tasks, sr, steps):
        return {"timesteps": str(t), "tasks": str(tasks), "success_rate": sr, "mean_task_steps": steps}

    rows = [row(100, 2, "0.5", "100"), row(200, 0, "", ""), row(300, 1, "1.0", "40"), row(400, 3, "0.0", "500")]
    assert binned_task_metrics(rows, bins=2) == [(100, 0.5, 100.0), (400, 0.25, 385.0)]
    assert binned_task_metrics([row(128, 0, "", "")]) == []
