"""con-bench train-rl: PPO and recurrent PPO train on train scenes, checkpoint, resume and evaluate."""

import itertools
import json

import numpy as np
import pytest

from con_bench.cli import main
from con_bench.evaluate import EvalSettings, evaluate
from con_bench.rl import RLSettings, StepPenalty, read_metrics, train_rl, train_scene_seeds
from con_bench.sb3 import make_vec_env
from con_bench.splits import SPLITS, Protocol

TINY = dict(n_envs=4, n_steps=32, n_epochs=1, stream_steps=100, checkpoint_every=128)


def test_training_scenes_are_train_split_and_fixed_by_the_seed():
    first = list(itertools.islice(train_scene_seeds(3), 50))
    assert first == list(itertools.islice(train_scene_seeds(3), 50)) != list(itertools.islice(train_scene_seeds(4), 50))
    assert all(s in SPLITS["train"] for s in first) and len(set(first)) == 50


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
        "from con_bench.rl import RLAgent\n"
        f"def make_agent(spec):\n    return RLAgent({str(checkpoint)!r}, {algo!r}, 'tiny {algo}')\n"
    )
    return agent


def test_ppo_trains_checkpoints_resumes_and_evaluates_reproducibly(tmp_path):
    out = tmp_path / "ppo"
    summary = train_rl(RLSettings("ppo", out, timesteps=256, **TINY), show_progress=False)
    assert summary["timesteps"] == 256 and (out / "latest.zip").exists()
    assert json.loads((out / "config.json").read_text())["algo"] == "ppo"
    with pytest.raises(ValueError, match="--resume"):
        train_rl(RLSettings("ppo", out, timesteps=512, **TINY), show_progress=False)
    with pytest.raises(ValueError, match="other settings"):
        train_rl(RLSettings("ppo", out, timesteps=512, seed=9, **TINY), resume=True, show_progress=False)
    resumed = train_rl(RLSettings("ppo", out, timesteps=512, **TINY), resume=True, show_progress=False)
    assert resumed["timesteps"] == 512
    assert [int(r["timesteps"]) for r in read_metrics(out)] == [128, 256, 384, 512]

    agent = agent_file(tmp_path, out / "latest.zip", "ppo")
    protocol = Protocol("ConMaze-v0", n_envs=2, steps=100, task_max_steps=50)
    runs = [
        evaluate(EvalSettings(agent_path=agent, protocol=protocol, out_dir=tmp_path / f"eval{i}"), show_progress=False)
        for i in range(2)
    ]
    assert runs[0]["complete"] and runs[0]["agent"]["batched"]
    assert runs[0]["tasks"] == runs[1]["tasks"]  # sampled, but seeded per stream


def test_recurrent_ppo_trains_and_its_agent_keeps_the_lstm_state_over_the_stream(tmp_path):
    out = tmp_path / "rppo"
    assert train_rl(RLSettings("recurrent-ppo", out, timesteps=128, **TINY), show_progress=False)["timesteps"] == 128
    agent = agent_file(tmp_path, out / "latest.zip", "recurrent-ppo")
    protocol = Protocol("ConMaze-v0", n_envs=1, steps=40, task_max_steps=20)
    results = evaluate(EvalSettings(agent_path=agent, protocol=protocol, out_dir=tmp_path / "e"), show_progress=False)
    assert results["complete"] and sum(t["steps"] for t in results["tasks"]) == 40


def test_cli_reports_bad_settings(tmp_path, capsys):
    assert main(["train-rl", "--algo", "ppo", "--out", str(tmp_path / "x"), "--timesteps", "0"]) == 2
    assert "timesteps must be >= 1" in capsys.readouterr().err
    assert main(["train-rl", "--algo", "ppo", "--out", str(tmp_path / "y"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
