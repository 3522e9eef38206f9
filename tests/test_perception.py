"""Dense perception targets (con_bench.envs.perception), their dataset arrays, and the encoder pretrained on them."""

import argparse
import csv
import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import con_bench  # noqa: F401
from con_bench.cli import build_parser, main
from con_bench.cli.train import _recipe
from con_bench.envs.perception import PerceptionLabeller
from con_bench.envs.planning import UNREACHABLE, greedy_action
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.training.cards import CardError, write_card
from con_bench.training.datasets import (
    ARRAYS,
    PERCEPTION_ARRAYS,
    DatasetError,
    GenerateSettings,
    generate,
    load_trajectory,
)
from con_bench.training.imitation import TrainConfig, train
from con_bench.training.perception import PretrainConfig, pretrain, read_encoder_file


def _walk(env_id, steps, seed=3, **kwargs):
    """(env, observation, info) along a random walk that mostly moves forward, with the action taken next."""
    env = gym.make(env_id, privileged=True, **kwargs)
    observation, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    forward = env.unwrapped.action_names.index("move_forward")
    for _ in range(steps):
        action = forward if rng.random() < 0.6 else int(rng.integers(env.action_space.n))
        yield env, observation, info, action
        observation, _, _, _, info = env.step(action)
    env.close()


def test_conmaze_targets_match_the_ground_truth_read_one_goal_at_a_time():
    seen_goal = blocked_once = False
    labeller = None
    for env, _, info, _ in _walk("ConMaze-v0", 300):
        priv = info["privileged"]
        scene, state = priv["scene"], priv["pose"]
        num_goals = env.observation_space["goal"].n
        labeller = labeller or PerceptionLabeller(num_goals, 0)
        visible, steps, actions, blocked = labeller(priv)
        nav = scene.nav_graph
        for goal in range(num_goals):
            cells = scene.object_cells.get(goal, ())
            assert visible[goal] == any(c in set(priv["visible_cells"].tolist()) for c in cells)
            table = scene.goal_distance[goal]
            if not cells:
                assert steps[goal] == -1 and actions[goal] == -1 and not visible[goal]
                continue
            assert steps[goal] == (table[state] if table[state] < UNREACHABLE else -1)
            expected = greedy_action(nav.next_state, table, state, nav.move_actions)
            assert actions[goal] == (-1 if table[state] >= UNREACHABLE else expected)
        assert blocked == (nav.next_state[state, 0] == state)
        seen_goal |= bool(visible.any())
        blocked_once |= blocked
    assert seen_goal and blocked_once  # the walk met both cases


def test_conroom_forward_blocked_says_whether_the_next_forward_move_goes_nowhere():
    env = gym.make("ConRoom-v0", privileged=True)
    _, info = env.reset(seed=1)
    forward = env.unwrapped.action_names.index("move_forward")
    labeller = PerceptionLabeller(env.observation_space["goal"].n, forward)
    rng = np.random.default_rng(0)
    outcomes = set()
    for _ in range(150):
        priv = info["privileged"]
        visible, steps, actions, blocked = labeller(priv)
        present = sorted(priv["scene"].object_cells)
        absent = [g for g in range(len(visible)) if g not in present]
        assert not visible[absent].any() and (steps[absent] == -1).all() and (actions[absent] == -1).all()
        assert (steps[present] >= 0).all()  # every category in the house is reachable
        action = forward if rng.random() < 0.8 else int(rng.integers(env.action_space.n))
        before = tuple(priv["exact_pose"])
        _, _, _, _, info = env.step(action)
        if action == forward and not (info["task_success"] or info["task_timeout"]):
            assert blocked == (tuple(info["privileged"]["exact_pose"]) == before)
            outcomes.add(blocked)
    env.close()
    assert outcomes == {True, False}  # the walk met a wall and open floor


LENGTH = 150


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The same three ConMaze trajectories without and with perception targets, and an encoder
    pretrained on the labelled ones."""
    root = tmp_path_factory.mktemp("perception")
    made = {}
    for name, labels in (("plain", False), ("labelled", True)):
        settings = GenerateSettings("ConMaze-v0", root / name, n_envs=3, traj_len=LENGTH, perception_labels=labels)
        made[name] = (generate(settings, show_progress=False), root / name)
    return made


def test_perception_arrays_round_trip_and_leave_the_base_arrays_as_they_were(datasets):
    (plain, plain_dir), (labelled, labelled_dir) = datasets["plain"], datasets["labelled"]
    assert plain["arrays"] == list(ARRAYS) and labelled["arrays"] == [*ARRAYS, *PERCEPTION_ARRAYS]
    for a, b in zip(plain["trajectories"], labelled["trajectories"]):
        base = load_trajectory(plain_dir, a)  # a dataset without the targets loads as before
        more = load_trajectory(labelled_dir, b, (*ARRAYS, *PERCEPTION_ARRAYS))
        for name in ARRAYS:
            np.testing.assert_array_equal(base[name], more[name])
        assert more["goal_visible"].shape == (LENGTH, 15) and more["goal_visible"].dtype == bool
        assert more["goal_steps"].dtype == np.int16 and more["goal_action"].dtype == np.int8
        assert more["forward_blocked"].shape == (LENGTH,)
        # the goal in progress is in the scene and not yet reached: at least one step away
        assert (more["goal_steps"][np.arange(LENGTH), more["goals"]] >= 1).all()
    # replayed: each step's targets are the labeller's at the same state
    env = gym.make("ConMaze-v0", privileged=True)
    _, info = env.reset(seed=0)
    data = load_trajectory(labelled_dir, labelled["trajectories"][0], (*ARRAYS, *PERCEPTION_ARRAYS))
    labeller = PerceptionLabeller(15, 0)
    for t in range(LENGTH):
        visible, steps, actions, blocked = labeller(info["privileged"])
        np.testing.assert_array_equal(visible, data["goal_visible"][t])
        np.testing.assert_array_equal(steps, data["goal_steps"][t])
        np.testing.assert_array_equal(actions, data["goal_action"][t])
        assert blocked == data["forward_blocked"][t]
        _, _, _, _, info = env.step(int(data["behaviour_actions"][t]))


def test_pretraining_learns_resumes_exactly_and_refuses_a_dataset_without_targets(datasets, tmp_path, monkeypatch):
    with pytest.raises(DatasetError, match="--perception-labels"):
        pretrain(PretrainConfig(data=str(datasets["plain"][1]), out=str(tmp_path / "x")), show_progress=False)
    base = dict(data=str(datasets["labelled"][1]), steps=30, batch_size=32, log_every=10, val_trajectories=1)
    straight = pretrain(PretrainConfig(out=str(tmp_path / "straight"), **base), show_progress=False)
    rows = list(csv.DictReader((tmp_path / "straight" / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [10, 20, 30]
    assert float(rows[-1]["train_visible"]) < float(rows[0]["train_visible"])
    assert float(rows[-1]["train_blocked"]) < float(rows[0]["train_blocked"])
    assert 0 <= straight["visible_balanced_accuracy"] <= 1 and 0 <= straight["blocked_accuracy"] <= 1

    import con_bench.training.perception as perception

    calls = {"n": 0}
    original = perception.losses

    def crash_after_15(*args):
        calls["n"] += 1
        if calls["n"] > 15:
            raise KeyboardInterrupt
        return original(*args)

    monkeypatch.setattr(perception, "losses", crash_after_15)
    with pytest.raises(KeyboardInterrupt):
        pretrain(PretrainConfig(out=str(tmp_path / "resumed"), **base), show_progress=False)
    monkeypatch.setattr(perception, "losses", original)
    resumed = pretrain(PretrainConfig(out=str(tmp_path / "resumed"), **base), show_progress=False)
    assert resumed == straight  # taken up at step 10, it ends where the straight run did
    a = read_encoder_file(tmp_path / "straight" / "encoder.pt")["image_encoder"]
    b = read_encoder_file(tmp_path / "resumed" / "encoder.pt")["image_encoder"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="other settings"):
        pretrain(PretrainConfig(out=str(tmp_path / "straight"), **{**base, "lr": 0.5}), show_progress=False)


def test_a_pretrained_trunk_is_loaded_frozen_and_a_mismatched_one_is_refused(datasets, tmp_path):
    data = datasets["labelled"][1]
    pretrain(PretrainConfig(data=str(data), out=str(tmp_path / "pre"), steps=5, batch_size=16), show_progress=False)
    encoder_file = tmp_path / "pre" / "encoder.pt"
    trunk = read_encoder_file(encoder_file)["image_encoder"]
    out = tmp_path / "run"
    config = TrainConfig(
        data=str(data), out=str(out), epochs=1, segment_len=40, batch_size=2, image_encoder=str(encoder_file)
    )
    train(config, show_progress=False)
    state = torch.load(out / "model.pt", map_location="cpu", weights_only=False)["state_dict"]
    conv = {k[len("encoder.image.") :]: v for k, v in state.items() if k.startswith("encoder.image.conv.")}
    assert conv and all(torch.equal(v, trunk[k]) for k, v in conv.items())  # frozen: unchanged by training

    pretrain(
        PretrainConfig(data=str(data), out=str(tmp_path / "wide"), steps=1, batch_size=8, channels=(16, 32, 32)),
        show_progress=False,
    )
    with pytest.raises(ValueError, match="channels"):
        train(
            dataclasses.replace(config, out=str(tmp_path / "bad"), image_encoder=str(tmp_path / "wide" / "encoder.pt")),
            show_progress=False,
        )
    with pytest.raises(ValueError, match="not a con-bench pretrained image encoder|unreadable"):
        read_encoder_file(out / "model.pt")

    # Shipped as a reference agent: checkpoint, curve, card and agent file, every figure from the run
    agents = tmp_path / "agents"
    long_title = "A reference agent whose title runs far past one line: " + "a frozen perception encoder, " * 8
    card = write_card(out, "maze_perception", agents, title=long_title, notes="a test run")
    agent_text = (agents / "maze_perception.py").read_text()
    lines = [line for line in agent_text.splitlines() if str(agents) not in line]  # not tmp_path's length
    assert max(len(line) for line in lines) <= 100  # the linter's limit is 120
    assert " ".join(agent_text.split('"""')[1].split()).startswith(" ".join(long_title.split()))
    assert (agents / "checkpoints" / "maze_perception.pt").read_bytes() == (out / "model.pt").read_bytes()
    assert (agents / "checkpoints" / "maze_perception.metrics.csv").read_bytes() == (out / "metrics.csv").read_bytes()
    assert card["image_encoder"]["val"] == read_encoder_file(encoder_file)["val"]
    assert card["frames"] > 0 and card["optimizer_steps"] > 0 and card["env_id"] == "ConMaze-v0"
    assert json.loads((agents / "checkpoints" / "maze_perception.json").read_text()) == card
    # the card's command trains the same config again
    args = build_parser().parse_args(card["commands"][0].split()[1:])
    assert dataclasses.asdict(_recipe(args)) == dataclasses.asdict(config)
    assert write_card(out, "maze_perception", agents, title=long_title, notes="a test run") == card  # kept
    with pytest.raises(CardError, match="other contents"):
        write_card(out, "maze_perception", agents, title=long_title, notes="changed")
    results = evaluate(
        EvalSettings(agents / "maze_perception.py", Protocol("ConMaze-v0", n_envs=1, steps=60), tmp_path / "eval"),
        show_progress=False,
    )
    assert results["complete"] and results["agent"]["name"] == "maze-perception"


def test_pretrain_encoder_flags_state_the_config_defaults_and_bad_input_is_named(tmp_path, capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["pretrain-encoder"]
    defaults = {f.name: f.default for f in dataclasses.fields(PretrainConfig)}
    for action in sub._actions:
        name = action.dest
        if name in defaults and action.help and "(default" in action.help:
            stated = action.help.split("(default ")[1].rstrip(")")
            assert float(stated) == float(defaults[name]), name
    assert main(["pretrain-encoder", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["pretrain-encoder", "--data", "d", "--out", "o", "--lr", "-1"]) == 2
    assert "lr must be > 0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="image_encoder"):
        TrainConfig(data="d", out="o", image_encoder="e.pt", features="f").check()
