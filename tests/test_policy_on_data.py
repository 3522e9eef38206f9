"""benchmarks/policy_on_data.py: a model run over recorded trajectories sees what it would see
acting along them (the same frames and previous actions), and its figures are counted as stated."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.errors import InvalidInput
from con_bench.models.policy import load_model
from con_bench.training.datasets import GenerateSettings, generate, load_trajectory, read_manifest

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "agents" / "checkpoints" / "statelinformer_perception.pt"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("policy_on_data", ROOT / "benchmarks" / "policy_on_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_trajectories_are_spread_over_the_dataset_and_actions_counted(script):
    assert script.spread(10, 4) == [0, 3, 6, 9]
    assert script.spread(3, 5) == [0, 1, 2]
    assert script.spread(7, 1) == [0]
    assert script.action_mix(np.array([0, 0, 2, 3]), 4) == [0.5, 0.0, 0.25, 0.25]


def run(script, monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", ["policy_on_data.py", *args])
    return script.main()


def test_the_figures_are_those_of_the_model_acting_along_the_recorded_steps(script, tmp_path, monkeypatch):
    data = tmp_path / "maze"
    generate(GenerateSettings("ConMaze-v0", data, n_envs=2, traj_len=40), show_progress=False)
    out = tmp_path / "report.json"
    assert run(script, monkeypatch, "--model", f"m={CHECKPOINT}", "--data", str(data), "--out", str(out)) == 0
    entry = json.loads(out.read_text())["datasets"][0]

    model, _ = load_model(CHECKPOINT)
    hits, argmaxes, behaviour = 0, [], []
    for record in read_manifest(data)["trajectories"]:
        arrays = load_trajectory(data, record)
        context = model.initial_context(1)
        previous = model.encoder.no_action
        for t in range(len(arrays["label_actions"])):  # the acting path: raw frames, one step at a time
            with torch.no_grad():
                logits, context = model.act_step(
                    context,
                    torch.from_numpy(arrays["images"][t : t + 1]),
                    torch.tensor([int(arrays["goals"][t])]),
                    torch.tensor([previous]),
                    torch.tensor([0]),
                )
            action = int(logits.argmax(-1))
            hits += action == arrays["label_actions"][t]
            argmaxes.append(action)
            previous = int(arrays["behaviour_actions"][t])
        behaviour += arrays["behaviour_actions"].tolist()
    num_actions = model.config.encoder.num_actions
    assert entry["frames"] == 80 and entry["trajectories"] == 2
    assert entry["behaviour_mix"] == script.action_mix(np.array(behaviour), num_actions)
    figures = entry["models"]["m"]
    assert figures["label_accuracy"] == round(hits / 80, 4)
    assert figures["most_likely_mix"] == script.action_mix(np.array(argmaxes), num_actions)
    assert sum(figures["mean_probability"]) == pytest.approx(1.0, abs=1e-3)


def test_bad_arguments_are_refused_by_name(script, tmp_path, monkeypatch):
    with pytest.raises(InvalidInput, match="--trajectories"):
        run(script, monkeypatch, "--model", f"m={CHECKPOINT}", "--data", str(tmp_path), "--trajectories", "0")
    with pytest.raises(InvalidInput, match="NAME=PATH"):
        run(script, monkeypatch, "--model", str(CHECKPOINT), "--data", str(tmp_path))
