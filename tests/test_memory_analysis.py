"""con-bench analyze-memory: the recorded norms, their RSD, and agents it must refuse."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.cli import main
from con_bench.models.encoders import encoder_for
from con_bench.models.policy import build_model, checkpoint_payload
from con_bench.training.imitation import write_agent_file


def _agent_dir(tmp_path, kind):
    torch.manual_seed(0)
    extra = {"head_size": 16} if kind == "statelinformer" else {"n_head": 4}
    model = build_model(kind, "small", encoder_for((64, 64, 3), 15, 3), d_model=32, n_layer=2, **extra)
    directory = tmp_path / kind
    directory.mkdir()
    torch.save(checkpoint_payload(model, protocol="stateful", env_id="ConMaze-v0"), directory / "model.pt")
    return write_agent_file(directory, kind)


def test_rsd_is_recomputed_from_the_recorded_norms(tmp_path, capsys):
    agent = _agent_dir(tmp_path, "statelinformer")
    out = tmp_path / "memory"
    code = main(
        ["analyze-memory", str(agent), "--n-envs", "2", "--steps", "60", "--long-steps", "90", "--out", str(out)]
    )
    assert code == 0
    report = json.loads((out / "memory.json").read_text())
    arrays = np.load(out / "memory_norms.npz")
    norms = arrays["agent0_norms"]
    assert norms.shape == (60, 2, 2)  # steps, layers, streams
    assert (norms > 0).all()
    by_hand = norms.std(axis=0) / norms.mean(axis=0)  # per layer and stream
    entry = report["agents"][0]
    np.testing.assert_allclose(entry["rsd_per_layer_and_stream"], by_hand, rtol=1e-9)
    np.testing.assert_allclose(entry["rsd_per_layer"], by_hand.mean(axis=1), rtol=1e-9)
    long = arrays["agent0_long_norms"]
    assert long.shape == (90, 2, 1)
    np.testing.assert_allclose(entry["long_stream"]["rsd_per_layer"], long.std(0)[:, 0] / long.mean(0)[:, 0])
    assert (out / "memory_norms.png").stat().st_size > 1000
    assert "RSD" in capsys.readouterr().out


def test_the_norms_are_those_of_the_agents_state(tmp_path):
    """The recorded norm is the Frobenius norm of each layer's WKV matrix after the step."""
    from con_bench.analysis.memory_norms import load_recurrent_agent, record_norms
    from con_bench.envs.splits import Protocol

    protocol = Protocol("ConMaze-v0", "test", 2, 5, 500)
    loaded = load_recurrent_agent(_agent_dir(tmp_path, "statelinformer"), "ConMaze-v0", protocol)
    norms = record_norms(loaded, "ConMaze-v0", protocol, protocol.seeds())
    wkv = loaded.agent.context.wkv  # the state after the last step, (layers, streams, heads, K, V)
    by_hand = [[float(wkv[layer, b].norm()) for b in range(2)] for layer in range(wkv.shape[0])]
    np.testing.assert_allclose(norms[-1], by_hand, rtol=1e-6)
    assert not np.allclose(norms[-1, :, 0], norms[-1, :, 1])  # two streams, two memories


@pytest.mark.parametrize("agent", ["spoc", "agents/random_agent.py"])
def test_agents_without_a_recurrent_state_are_refused(tmp_path, capsys, agent):
    path = _agent_dir(tmp_path, "spoc") if agent == "spoc" else Path(__file__).parents[1] / agent
    assert main(["analyze-memory", str(path), "--steps", "5", "--long-steps", "0", "--out", str(tmp_path / "m")]) == 2
    error = capsys.readouterr().err
    assert "no recurrent memory state" in error
    assert not (tmp_path / "m" / "memory.json").exists()
