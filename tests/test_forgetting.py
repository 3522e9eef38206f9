"""Forced forgetting (con_bench/evaluation/forgetting.py, ``con-bench evaluate --forget-every/--forget-at-task-start``):
when the evaluator wipes, what a wipe does to the trained agents' memory, and that such runs are
analyses that cannot be submitted."""

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

import con_bench
from con_bench.agent import AgentError
from con_bench.cli import main
from con_bench.evaluation.forgetting import ForgetSchedule, streams_due
from con_bench.evaluation.results import ResultsError
from con_bench.leaderboard.board import LeaderboardError, check_results
from con_bench.models import spoc, statelinformer
from con_bench.models.policy import PolicyAgent

AGENTS = Path(__file__).resolve().parent.parent / "agents"


def test_the_schedule_wipes_at_multiples_of_n_and_at_task_starts_but_never_at_the_stream_start():
    every = ForgetSchedule(every=64)
    assert [s for s in range(300) if every.due(s, task_step=5)] == [64, 128, 192, 256]
    starts = ForgetSchedule(at_task_start=True)
    assert not starts.due(0, 0) and starts.due(17, 0) and not starts.due(17, 3)
    both = ForgetSchedule(every=10, at_task_start=True)
    assert streams_due(
        both,
        [{"stream_step": 20, "task_step": 4}, {"stream_step": 21, "task_step": 0}, {"stream_step": 22, "task_step": 1}],
    ) == [0, 1]
    assert not ForgetSchedule().active and ForgetSchedule().describe() == "memory kept"
    assert both.describe() == "memory wiped every 10 steps and at task starts"
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="forget every"):
            ForgetSchedule(every=bad)


class _BatchedSpy:
    """Records the stream steps at which it is told to forget, and which streams."""

    name = "spy"

    def __init__(self):
        self.forgotten: list[tuple[list[int], list[int]]] = []

    def reset(self):
        self.steps = None

    def act(self, observation, info):
        return 0

    def act_batch(self, observations, infos):
        self.steps = [i["stream_step"] for i in infos]
        return np.zeros(len(infos), dtype=np.int64)

    def forget(self, streams):
        self.forgotten.append((list(streams), None if self.steps is None else [s + 1 for s in self.steps]))


def test_a_batched_agent_is_told_to_forget_every_n_steps_before_it_acts():
    spy = _BatchedSpy()
    results = con_bench.evaluate_agent(spy, "ConMaze-v0", n_envs=2, steps=130, forget_every=50)
    # Both streams are due at once; the steps are those of the observation the agent acts on next.
    assert spy.forgotten == [([0, 1], [50, 50]), ([0, 1], [100, 100])]
    assert results["agent"]["forget"] == {"every": 50, "at_task_start": False, "wiped_by": "forget"}
    assert results["official_protocol"] is False


class _SingleStream:
    name = "single"

    def __init__(self):
        self.resets: list[int | None] = []
        self.step = 0

    def reset(self, seed=None):
        self.resets.append(self.step)

    def act(self, observation, info):
        self.step = info["stream_step"] + 1
        return 0


def test_a_single_stream_agent_without_forget_is_reset_at_each_task_start():
    agent = _SingleStream()
    results = con_bench.evaluate_agent(agent, "ConMaze-v0", n_envs=1, steps=400, forget_at_task_start=True)
    task_starts = [t["start_step"] for t in results["tasks"]]
    assert agent.resets == [0] + task_starts[1:]


def test_a_batched_agent_without_forget_is_refused_with_a_reason():
    class NoForget(_BatchedSpy):
        forget = None

    with pytest.raises(AgentError, match="no forget"):
        con_bench.evaluate_agent(NoForget(), "ConMaze-v0", n_envs=1, steps=10, forget_every=5)


def _tiny(kind: str):
    if kind == "statelinformer":
        model = statelinformer.StateLinFormer(statelinformer.preset("small", d_model=64, n_layer=2, head_size=16))
    else:
        model = spoc.SpocPolicy(spoc.preset("small", d_model=64, n_layer=2, n_head=4, window=8))
    return model.eval()


@pytest.mark.parametrize("kind", ["statelinformer", "spoc"])
def test_a_forgotten_stream_acts_as_a_fresh_one_and_the_others_keep_their_memory(kind):
    torch.manual_seed(0)
    model = _tiny(kind)
    rng = np.random.default_rng(0)

    def observations(batch):
        return {"image": rng.integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8), "goal": rng.integers(0, 15, batch)}

    agent = PolicyAgent(model, "tiny", sample=False)
    for t in range(6):
        agent.act_batch(observations(2), [{"task_step": t + 1}] * 2)
    before = copy.deepcopy((agent.context, agent.previous_actions))
    agent.forget([1])
    assert agent.previous_actions[1] == model.encoder.no_action
    assert agent.previous_actions[0] == before[1][0]

    probe = observations(2)
    after = _next_logits(model, agent.context, agent.previous_actions, probe)
    remembered = _next_logits(model, *before, probe)
    fresh_context = model.initial_context(1)
    fresh = _next_logits(
        model, fresh_context, torch.tensor([model.encoder.no_action]), {k: v[1:] for k, v in probe.items()}
    )
    assert torch.allclose(after[1], fresh[0], atol=1e-5)  # the wiped stream: as on a fresh stream
    assert torch.allclose(after[0], remembered[0], atol=1e-5)  # the other: its memory untouched
    assert not torch.allclose(remembered[1], fresh[0], atol=1e-3)  # and the wipe changed something


def _next_logits(model, context, previous_actions, observations) -> torch.Tensor:
    batch = len(observations["goal"])
    logits, _ = model.act_step(
        copy.deepcopy(context),  # SPOC's cached step writes into its context
        torch.as_tensor(observations["image"]),
        torch.as_tensor(observations["goal"]),
        previous_actions,
        torch.full((batch,), 7),
    )
    return logits


def test_a_run_with_forgetting_cannot_be_submitted_or_resumed_as_another_run(tmp_path, capsys):
    out = tmp_path / "run"
    results = con_bench.evaluate_agent(
        AGENTS / "random_agent.py", "ConMaze-v0", n_envs=1, steps=50, forget_every=10, out_dir=out
    )
    with pytest.raises(LeaderboardError, match="memory analysis"):
        check_results(results, "forgetful run")
    with pytest.raises(ResultsError, match="forget"):
        con_bench.evaluate_agent(AGENTS / "random_agent.py", "ConMaze-v0", n_envs=1, steps=50, out_dir=out)
    assert main(["evaluate", str(AGENTS / "random_agent.py"), "--forget-every", "0", "--out", str(tmp_path / "x")]) == 2
    assert "forget every must be a whole number of steps >= 1" in capsys.readouterr().err


def test_the_recurrent_ppo_agent_forgets_one_streams_lstm_state():
    from con_bench.agent import load_agent
    from con_bench.api import make_spec

    agent = load_agent(AGENTS / "recurrent_ppo.py", make_spec("ConMaze-v0")).agent
    agent.reset(seeds=[1, 2])
    rng = np.random.default_rng(0)
    observations = {"image": rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8), "goal": np.array([0, 3])}
    for _ in range(3):
        agent.act_batch(observations, [{}, {}])
    before = [state.clone() for state in agent.lstm_states]
    agent.forget([1])
    for old, new in zip(before, agent.lstm_states):
        assert torch.equal(new[:, 0], old[:, 0]) and old[:, 1].abs().sum() > 0
        assert new[:, 1].abs().sum() == 0
