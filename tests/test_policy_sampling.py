"""How the trained models choose actions: the sampling temperature and map-guided acting."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.errors import InvalidInput
from con_bench.models import statelinformer
from con_bench.models.policy import PolicyAgent, checkpoint_payload, make_agent_from_checkpoint


def _tiny_model():
    torch.manual_seed(0)
    model = statelinformer.StateLinFormer(statelinformer.preset("small", d_model=64, n_layer=2, head_size=16))
    with torch.no_grad():  # an untrained head's softmax is near uniform; a trained one's is not
        model.head[-1].weight.mul_(4.0)
    return model.eval()


def _steps(agent, n=40, batch=3, seed=0):
    rng = np.random.default_rng(seed)
    agent.reset(seeds=[11, 12, 13][:batch])
    actions = []
    for t in range(n):
        observation = {
            "image": rng.integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8),
            "goal": rng.integers(0, 15, batch),
        }
        actions.append(agent.act_batch(observation, [{"task_step": t + 1}] * batch))
    return np.stack(actions)


def test_temperature_one_draws_exactly_what_the_default_agent_draws():
    model = _tiny_model()
    assert np.array_equal(_steps(PolicyAgent(model, "default")), _steps(PolicyAgent(model, "t1", temperature=1.0)))


def test_a_low_temperature_draws_the_argmax_and_a_high_one_spreads_the_draws():
    model = _tiny_model()
    greedy = _steps(PolicyAgent(model, "greedy", sample=False))
    cold = _steps(PolicyAgent(model, "cold", temperature=1e-4))
    assert np.array_equal(cold, greedy)

    def spread(actions):  # how far from the greedy actions the draws land
        return float((actions != greedy).mean())

    default, hot = _steps(PolicyAgent(model, "default")), _steps(PolicyAgent(model, "hot", temperature=50.0))
    assert spread(hot) > spread(default) > 0


def test_the_temperature_reaches_the_agent_from_its_checkpoint(tmp_path):
    model = _tiny_model()
    path = tmp_path / "model.pt"
    torch.save(checkpoint_payload(model, memory_mode="stateful"), path)
    agent = make_agent_from_checkpoint(path, device="cpu", temperature=0.5)
    assert agent.temperature == 0.5
    assert np.array_equal(_steps(agent), _steps(PolicyAgent(model, "t0.5", temperature=0.5)))


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "0.5", True, None])
def test_a_bad_temperature_is_refused_naming_it(bad, tmp_path):
    with pytest.raises(InvalidInput, match="temperature"):
        PolicyAgent(_tiny_model(), "bad", temperature=bad)
    # refused before the checkpoint is read, so a missing file is not the error reported
    with pytest.raises(InvalidInput, match="temperature"):
        make_agent_from_checkpoint(tmp_path / "absent.pt", temperature=bad)


def _tiny_map_model():
    torch.manual_seed(1)
    model = statelinformer.StateLinFormer(
        statelinformer.preset("small", d_model=64, n_layer=2, head_size=16, map_head=True)
    )
    with torch.no_grad():
        model.head[-1].weight.mul_(4.0)
        model.map_head.weight.mul_(4.0)
    return model.eval()


def test_map_guidance_acts_on_the_policy_logits_plus_the_map_heads_for_each_streams_goal():
    model = _tiny_map_model()
    guided = PolicyAgent(model, "guided", sample=False, map_guidance=2.0)
    rng = np.random.default_rng(3)
    state, previous = model.initial_state(2), torch.full((2,), model.encoder.no_action)
    for t in range(12):
        observation = {"image": rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8), "goal": rng.integers(0, 15, 2)}
        actions = guided.act_batch(observation, [{"task_step": t + 1}] * 2)
        images, goals = torch.as_tensor(observation["image"])[:, None], torch.as_tensor(observation["goal"])
        with torch.no_grad():
            logits, state, map_logits = model(images, goals[:, None], previous[:, None], state, with_map=True)
        expected = (logits[:, 0] + 2.0 * map_logits[torch.arange(2), 0, goals]).argmax(-1)
        assert np.array_equal(actions, expected.numpy())
        previous = expected
    # the map head changes what the agent does: without guidance it acts otherwise on some steps
    plain = _steps(PolicyAgent(model, "plain"))
    assert not np.array_equal(plain, _steps(PolicyAgent(model, "guided", map_guidance=2.0)))
    assert np.array_equal(plain, _steps(PolicyAgent(model, "zero", map_guidance=0.0)))


def test_map_guidance_is_refused_for_a_model_without_a_map_head_and_for_bad_values():
    with pytest.raises(InvalidInput, match="no map head"):
        PolicyAgent(_tiny_model(), "no map", map_guidance=1.0)
    for bad in (-0.5, float("nan"), float("inf"), "1", True):
        with pytest.raises(InvalidInput, match="map guidance"):
            PolicyAgent(_tiny_map_model(), "bad", map_guidance=bad)


def test_the_agent_file_in_models_md_runs_with_map_guidance_on_a_map_loss_checkpoint(tmp_path):
    import con_bench

    page = (Path(__file__).resolve().parents[1] / "docs" / "models.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", page, flags=re.DOTALL) if "map_guidance=" in b)
    torch.save(checkpoint_payload(_tiny_map_model(), memory_mode="stateful"), tmp_path / "model.pt")
    (tmp_path / "agent.py").write_text(code)
    results = con_bench.evaluate_agent(tmp_path / "agent.py", "ConMaze-v0", n_envs=1, steps=30)
    assert results["complete"] and results["error"] is None
    from con_bench.agent import load_agent
    from con_bench.envs.splits import official_protocol
    from con_bench.evaluation.evaluator import agent_spec

    loaded = load_agent(tmp_path / "agent.py", agent_spec("ConMaze-v0", official_protocol("ConMaze-v0")))
    assert (loaded.agent.map_guidance, loaded.agent.temperature) == (1.0, 1.0)
