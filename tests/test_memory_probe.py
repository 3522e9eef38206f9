"""The memory probes and the label-memory analysis (con_bench/analysis/memory_probe.py,
benchmarks/memory_probe.py): hand-made cases for each part, and the figures recomputed from a tiny
recorded run."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from con_bench.analysis.memory_probe import (
    DIRECTIONS,
    ProbeRecording,
    WindowedExplorer,
    balanced_accuracy,
    egocentric_direction,
    label_memory_needs,
    probe,
    probe_figures,
    recency_bin,
    record_probe_run,
)
from con_bench.envs.experts import ExploringExpert
from con_bench.models import gru, statelinformer
from con_bench.models.policy import PolicyAgent
from con_bench.streams.runner import run_streams


@pytest.mark.parametrize(
    "heading, target, expected",
    [
        (0, (2, 5), "ahead"),  # heading 0 faces north (row - 1): a target two rows up is ahead
        (0, (5, 8), "right"),  # east of a north-facing agent
        (0, (9, 5), "behind"),
        (0, (5, 1), "left"),
        (1, (5, 8), "ahead"),  # facing east
        (1, (8, 5), "right"),  # south is right of east
        (2, (3, 5), "behind"),
        (0, (3, 7), "ahead"),  # on a diagonal: ahead
    ],
)
def test_egocentric_direction_on_hand_made_cases(heading, target, expected):
    assert DIRECTIONS[egocentric_direction((5, 5), heading, target)] == expected


def test_the_probe_finds_a_linear_code_and_reports_chance_on_noise():
    rng = np.random.default_rng(0)
    streams = np.repeat(np.arange(8), 40)
    labels = rng.integers(0, 2, len(streams))
    coded = rng.normal(size=(len(streams), 200))
    coded += 0.5 * (2 * labels - 1)[:, None] * rng.normal(size=200)  # a direction in feature space carries it
    found = probe(coded, labels, streams)
    assert found["balanced_accuracy"] > 0.95 and found["test_samples"] == 160
    noise = probe(rng.normal(size=(len(streams), 200)), labels, streams)
    assert 0.35 < noise["balanced_accuracy"] < 0.65
    assert balanced_accuracy(np.array([0, 0, 0, 1]), np.array([0, 0, 0, 0])) == 0.5  # the majority guess


def test_a_window_cut_explorer_keeps_only_the_last_steps_and_an_uncut_one_is_the_label_expert():
    env = gym.make("ConMaze-v0", max_steps=300, privileged=True)
    full, uncut = ExploringExpert(keep_ratio=1.0), WindowedExplorer(window=None)
    long_window, view_only = WindowedExplorer(window=10_000), WindowedExplorer(window=0)
    for policy in (full, uncut, long_window, view_only):
        policy.reset(seed=3)
    known = []

    def act(t, observation, info):
        a = full.act(observation, info)
        assert uncut.act(observation, info) == a and long_window.act(observation, info) == a
        view_only.act(observation, info)
        belief, _ = view_only.observe(info["privileged"])
        known.append(set(np.flatnonzero(belief[:-1] != 0)))
        assert known[-1] == set(info["privileged"]["visible_cells"].tolist())  # the view, nothing older
        return a

    run_streams(env, [1000001], act, steps=300)


def test_recency_bins():
    assert [recency_bin(a) for a in (0, 64, 65, 256, 257, 1000, 1001)] == [
        "<=64",
        "<=64",
        "65-256",
        "65-256",
        "257-1000",
        "257-1000",
        ">1000",
    ]


def test_label_needs_count_every_step_once():
    needs = label_memory_needs([1000001], 200, (0, 64))
    assert needs["steps"] == 200 and sum(needs["needed"]) == 200
    assert needs["fraction_needing_more_than"]["0"] >= needs["fraction_needing_more_than"]["64"]


@pytest.mark.parametrize("kind, state_size", [("statelinformer", 2 * 16 * 16), ("gru", 16)])
def test_probe_figures_are_recomputed_from_a_saved_recording(tmp_path, kind, state_size):
    torch.manual_seed(0)
    if kind == "statelinformer":
        model = statelinformer.StateLinFormer(statelinformer.preset("small", d_model=32, n_layer=2, head_size=16))
    else:
        model = gru.GruNavigator(gru.preset("small", d_model=32, hidden=16, n_layer=2))
    agent = PolicyAgent(model.eval(), "tiny")
    seeds = [3000000 + i for i in range(4)]
    recording = record_probe_run(agent, seeds, steps=400, task_max_steps=60)
    n = len(recording.seen)
    assert n > 0 and recording.states.shape == (n, 2, state_size)
    assert len(recording.step_agrees) == 4 * 400
    assert set(recording.stream.tolist()) <= set(range(4))
    assert ((recording.direction >= 0) == recording.seen).all()
    assert ((recording.seen_ago >= 0) == recording.seen).all()
    recording.save(tmp_path / "tiny.npz")
    again = ProbeRecording.load(tmp_path / "tiny.npz")
    assert probe_figures(again) == probe_figures(recording)
    agreement = probe_figures(recording)["agreement"]
    later = ~recording.step_first_task
    assert agreement["goal seen before the task"]["steps"] == int((later & recording.step_seen).sum())
    assert agreement["first task of a stream"]["agreement"] == pytest.approx(
        recording.step_agrees[recording.step_first_task].mean()
    )
