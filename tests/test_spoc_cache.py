"""SPOC's key/value cache against the full recompute it replaces (con_bench/models/spoc.py's docstring
says why a growing window is served from the cache and a sliding one is recomputed): the logits over a
few hundred steps, across task starts (the window clears) and past the 100-step slide, and the shipped
agent's actions on real ConMaze streams."""

from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.models.policy import load_model

CHECKPOINT = Path(__file__).parents[1] / "agents" / "checkpoints" / "spoc.pt"


def _schedule(task_lengths: list[int], steps: int) -> list[int]:
    """Task steps of a stream whose tasks last ``task_lengths`` steps (then more one-step tasks)."""
    task_steps = [t for length in task_lengths for t in range(length)]
    return (task_steps + [0] * steps)[:steps]


# Row by row: a task ending mid-window, then one sliding for 60 steps and one just past the slide;
# tasks of 100, 101 and 99 steps (the window fills, slides once, fills); task starts back to back, then
# a task sliding for ~200 steps.
STREAMS = [[37, 160, 103], [100, 101, 99], [1, 2, 297]]
STEPS = 300


def _inputs(batch: int, steps: int, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (steps, batch, 64, 64, 3), dtype=torch.uint8, generator=generator)
    goals = torch.randint(0, 15, (steps, batch), generator=generator)
    previous = torch.randint(0, 3, (steps, batch), generator=generator)
    return images, goals, previous


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_cached_logits_equal_the_full_recompute(dtype):
    model, _ = load_model(CHECKPOINT)
    model = model.to(dtype)
    window = model.config.window
    task_steps = torch.tensor([_schedule(lengths, STEPS) for lengths in STREAMS]).T  # (steps, B)
    images, goals, previous = _inputs(len(STREAMS), STEPS)
    cached = model.initial_context(len(STREAMS), cache=True)
    full = model.initial_context(len(STREAMS), cache=False)
    assert cached.keys is not None and full.keys is None
    phases = {"task start": 0, "growing": 0, "sliding": 0}
    worst = 0.0
    for t in range(STEPS):
        held = torch.where(task_steps[t] == 0, 0, full.length)
        for h in held.tolist():
            phases["task start" if h == 0 else "growing" if h < window else "sliding"] += 1
        a, cached = model.act_step(cached, images[t], goals[t], previous[t], task_steps[t], cache=True)
        b, full = model.act_step(full, images[t], goals[t], previous[t], task_steps[t], cache=False)
        assert torch.equal(cached.length, full.length)
        valid = torch.arange(window)[None, :] < full.length[:, None]
        assert torch.equal(cached.tokens[valid], full.tokens[valid])  # the same windows, step for step
        if dtype == torch.float64:
            worst = max(worst, float((a - b).abs().max()))
        else:
            # float32, as the agent runs: only rounding differs (matrix products of other shapes), up to
            # ~2e-5 on logits of magnitude ~10; the full recompute itself moves by up to ~1e-4 between
            # one stream alone and the same stream batched with others (padding changes the shapes).
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    assert phases["task start"] >= 9 and phases["growing"] > 300 and phases["sliding"] > 250, phases
    if dtype == torch.float64:
        assert worst < 1e-5, worst
        assert worst < 1e-10, worst  # the same arithmetic: only rounding differs


def test_cache_context_cannot_be_mixed_with_the_recompute():
    model, _ = load_model(CHECKPOINT)
    images, goals, previous = _inputs(1, 1)
    context = model.initial_context(1, cache=False)
    _, context = model.act_step(
        context, images[0], goals[0], previous[0], torch.zeros(1, dtype=torch.long), cache=False
    )
    with pytest.raises(ValueError, match="without the cache"):
        model.act_step(context, images[0], goals[0], previous[0], torch.ones(1, dtype=torch.long), cache=True)


def test_a_window_longer_than_the_task_cap_still_matches():
    """A small model whose window is shorter than the tasks, with several task starts in one batch step."""
    from con_bench.models import spoc

    torch.manual_seed(0)
    config = spoc.preset("small", d_model=64, n_layer=3, n_head=4, window=8)
    model = spoc.SpocPolicy(config).double().eval()
    schedule = [[5, 20, 3, 12], [8, 9, 30], [1] * 40, [40]]
    task_steps = torch.tensor([_schedule(lengths, 40) for lengths in schedule]).T
    images, goals, previous = _inputs(4, 40, seed=1)
    cached, full = model.initial_context(4, cache=True), model.initial_context(4, cache=False)
    for t in range(40):
        a, cached = model.act_step(cached, images[t], goals[t], previous[t], task_steps[t], cache=True)
        b, full = model.act_step(full, images[t], goals[t], previous[t], task_steps[t], cache=False)
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_shipped_agent_acts_the_same_with_and_without_the_cache():
    """agents/spoc.py on real ConMaze streams, batched as the evaluator does: tasks capped at 150 steps so
    that windows clear at task starts and slide past 100 within 400 steps; every action identical."""
    import gymnasium as gym

    from con_bench.agent import load_agent
    from con_bench.envs.splits import official_protocol
    from con_bench.evaluation.evaluator import agent_spec

    spec = agent_spec("ConMaze-v0", official_protocol("ConMaze-v0"))
    agents = [load_agent(Path(__file__).parents[1] / "agents" / "spoc.py", spec) for _ in range(2)]
    agents[1].agent.model.use_cache = False
    assert agents[0].agent.model.use_cache
    seeds = [2000000, 2000001]
    envs = [gym.make("ConMaze-v0", task_max_steps=150) for _ in seeds]
    observations, infos = zip(*(env.reset(seed=s) for env, s in zip(envs, seeds)))
    for agent in agents:
        agent.reset(seeds)
    task_starts, sliding_steps = 0, 0
    for _ in range(400):
        batch = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
        task_starts += sum(int(i["task_step"]) == 0 for i in infos)
        sliding_steps += sum(int(i["task_step"]) >= 100 for i in infos)
        actions = [agent.agent.act_batch(batch, list(infos)) for agent in agents]
        np.testing.assert_array_equal(actions[0], actions[1])
        stepped = [env.step(int(a)) for env, a in zip(envs, actions[0])]
        observations = [s[0] for s in stepped]
        infos = [s[4] for s in stepped]
    assert task_starts >= 4 and sliding_steps >= 50, (task_starts, sliding_steps)
