"""DAgger rounds: the model drives the env and the expert labels its visits; the rounds' data are
trained on together; a killed run resumes where it stopped, redoing nothing finished."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.training.dagger import DaggerSettings, dagger
from con_bench.training.datasets import GenerateSettings, generate, load_trajectory, read_manifest
from con_bench.training.imitation import TrainConfig, task_steps, train


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "maze"
    generate(GenerateSettings("ConMaze-v0", out, n_envs=2, traj_len=80), show_progress=False)
    return out


def recipe(base) -> TrainConfig:
    return TrainConfig(data=str(base), batch_size=2, segment_len=40, epochs=1, checkpoint_every=1)


@pytest.mark.slow
def test_a_round_labels_the_models_own_visits_and_a_kill_resumes_it(base, tmp_path, monkeypatch):
    settings = DaggerSettings(tmp_path / "dagger", recipe(base), rounds=1, n_envs=2, traj_len=60)
    real_step, calls = torch.optim.AdamW.step, [0]

    def step_until_round_1(self, *args, **kwargs):  # round 0 trains 2 steps; kill round 1 at its 2nd
        calls[0] += 1
        if calls[0] == 4:
            raise KeyboardInterrupt
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", step_until_round_1)
    with pytest.raises(KeyboardInterrupt):
        dagger(settings, show_progress=False)
    monkeypatch.undo()
    round_0 = settings.out_dir / "round_0" / "model"
    assert (round_0 / "done.json").is_file()
    trained_at = (round_0 / "model.pt").stat().st_mtime_ns
    log = dagger(settings, show_progress=False)
    assert (round_0 / "model.pt").stat().st_mtime_ns == trained_at  # not trained again
    assert [r["round"] for r in log["rounds"]] == [0, 1]

    data = read_manifest(settings.out_dir / "round_1" / "data")
    agent_sha = data["behaviour_agent_sha256"]
    assert all(t["behaviour"]["agent_sha256"] == agent_sha for t in data["trajectories"])
    base_indices = {t["index"] for t in read_manifest(base)["trajectories"]}
    assert not base_indices & {t["index"] for t in data["trajectories"]}  # new train scenes
    # the behaviour is the model's own: its actions are not the labels everywhere
    arrays = load_trajectory(settings.out_dir / "round_1" / "data", data["trajectories"][0])
    assert (arrays["behaviour_actions"] != arrays["label_actions"]).any()
    final = json.loads((settings.out_dir / "round_1" / "model" / "done.json").read_text())
    assert final["data"] == [str(base), str(settings.out_dir / "round_1" / "data")]
    assert final["frames"] == 2 * 80 + 2 * 60  # one epoch over both datasets' trajectories


def test_training_on_several_datasets_reads_them_all_and_refuses_mixed_envs(base, tmp_path):
    second = tmp_path / "second"
    generate(GenerateSettings("ConMaze-v0", second, n_envs=1, traj_len=50, seed_offset=9), show_progress=False)
    config = TrainConfig(
        data=[str(base), str(second)], out=str(tmp_path / "run"), batch_size=3, segment_len=50, epochs=1
    )
    summary = train(config, show_progress=False)
    assert summary["frames"] == 2 * 80 + 50
    other = tmp_path / "other"
    generate(GenerateSettings("ConMaze-v0", other, n_envs=1, traj_len=50, image_size=32), show_progress=False)
    with pytest.raises(ValueError, match="one run trains on one env's frames"):
        train(TrainConfig(data=[str(base), str(other)], out=str(tmp_path / "x")), show_progress=False)
    with pytest.raises(ValueError, match="one feature folder per --data dataset"):
        train(TrainConfig(data=[str(base), str(second)], features=str(tmp_path), out=str(tmp_path / "y")))


def test_bad_dagger_settings_are_refused(base, tmp_path):
    with pytest.raises(ValueError, match="rounds must be >= 0"):
        DaggerSettings(tmp_path, recipe(base), rounds=-1)
    with pytest.raises(ValueError, match="the one base dataset"):
        DaggerSettings(tmp_path, TrainConfig(data=[str(base), str(base)]))


def test_a_finished_train_run_serves_as_round_0_without_training_again(base, tmp_path):
    # con-bench train records its one dataset as a folder, DAgger as a one-folder list; the run moves
    trained = tmp_path / "trained"
    summary = train(replace(recipe(base), out=str(trained)), show_progress=False)
    settings = DaggerSettings(tmp_path / "dagger", recipe(base), rounds=0)
    round_0 = settings.out_dir / "round_0" / "model"
    round_0.parent.mkdir(parents=True)
    shutil.copytree(trained, round_0)
    weights = torch.load(round_0 / "model.pt", weights_only=True)["state_dict"]
    curve = (round_0 / "metrics.csv").read_text()
    log = dagger(settings, show_progress=False)
    assert log["rounds"] == [{"round": 0, "model": str(round_0), "frames": summary["frames"]}]
    again = torch.load(round_0 / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(weights[k], again[k]) for k in weights)
    assert (round_0 / "metrics.csv").read_text() == curve  # no step trained or logged again

    other = DaggerSettings(tmp_path / "other", replace(recipe(base), lr=3e-3), rounds=0)
    shutil.copytree(trained, other.out_dir / "round_0" / "model")
    with pytest.raises(ValueError, match="another lr"):
        dagger(other, show_progress=False)


SHIPPED_MAZE_AGENT = Path(__file__).resolve().parents[1] / "agents" / "statelinformer_perception.py"


def _shards(folder) -> dict[int, str]:
    return {t["seed"]: t["sha256"] for t in read_manifest(folder)["trajectories"]}


def _rollouts(out: Path, n_envs: int, traj_len: int, seed_offset: int, batch: int, **settings) -> Path:
    """A DAgger round's data: the shipped ConMaze model's rollouts on train scenes, labelled."""
    generate(
        GenerateSettings(
            "ConMaze-v0",
            out,
            n_envs=n_envs,
            traj_len=traj_len,
            seed_offset=seed_offset,
            behaviour_agent=SHIPPED_MAZE_AGENT,
            behaviour_batch_size=batch,
            **settings,
        ),
        show_progress=False,
    )
    return out


def test_a_batched_agent_drives_a_group_in_lockstep_as_it_drives_each_trajectory_alone(tmp_path):
    def rollouts(out, batch, workers=1):
        return _rollouts(tmp_path / out, 3, 40, 500, batch, workers=workers)

    alone, grouped = rollouts("alone", 1), rollouts("grouped", 2)  # groups [s0, s1], [s2]
    assert _shards(grouped) == _shards(alone)  # each stream its own scene, model state and seed
    assert read_manifest(grouped)["behaviour_batch_size"] == 2
    assert "behaviour_batch_size" not in read_manifest(alone)  # as made before the batch existed
    # a group with a shard lost runs again whole and writes the missing one as it was
    lost = read_manifest(grouped)["trajectories"][1]
    (grouped / lost["file"]).unlink()
    (grouped / lost["file"].replace(".npz", ".json")).unlink()
    kept = (grouped / read_manifest(grouped, check_shards=False)["trajectories"][0]["file"]).stat().st_mtime_ns
    rollouts("grouped", 2)
    assert _shards(grouped) == _shards(alone)
    assert (grouped / read_manifest(grouped)["trajectories"][0]["file"]).stat().st_mtime_ns == kept
    with pytest.raises(ValueError, match="behaviour_batch_size"):  # a dataset keeps its batch size
        rollouts("grouped", 3)
    assert _shards(rollouts("two-workers", 2, workers=2)) == _shards(alone)


def test_bad_behaviour_batch_sizes_are_refused(tmp_path):
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="behaviour_batch_size must be an integer >= 1"):
            GenerateSettings("ConMaze-v0", tmp_path, n_envs=1, behaviour_batch_size=bad)
    with pytest.raises(ValueError, match="behaviour_batch_size >= 1"):
        DaggerSettings(tmp_path, TrainConfig(data=str(tmp_path)), behaviour_batch_size=0)


def test_expert_mixing_executes_the_labels_at_the_drawn_steps_and_tells_the_agent(tmp_path):
    def rollouts(out, mix, batch=1):
        return _rollouts(tmp_path / out, 2, 60, 700, batch, expert_mix=mix)

    mixed = rollouts("mixed", 0.5)
    assert read_manifest(mixed)["expert_mix"] == 0.5
    assert "expert_mix" not in read_manifest(rollouts("own", 0.0))  # plain rounds' manifests as before
    assert _shards(rollouts("mixed-grouped", 0.5, batch=2)) == _shards(mixed)  # draws per scene, not per group

    from con_bench.agent import load_agent
    from con_bench.envs.splits import Protocol
    from con_bench.evaluation.evaluator import agent_spec

    overridden = 0
    for record in read_manifest(mixed)["trajectories"]:
        arrays = load_trajectory(mixed, record)
        behaviour, labels = arrays["behaviour_actions"], arrays["label_actions"]
        draws = np.random.default_rng([record["seed"], 11]).random(len(behaviour))
        expert = draws < 0.5
        assert (behaviour[expert] == labels[expert]).all()  # the drawn steps executed the label policy's action
        # Replay the model, telling it each executed action: it acts as it did at every step it chose,
        # which it would not if the rollout had fed it its own sampled actions where the expert acted.
        agent = load_agent(SHIPPED_MAZE_AGENT, agent_spec("ConMaze-v0", Protocol("ConMaze-v0", "train", 1)))
        agent.reset([record["seed"]])
        steps_in_task = task_steps(arrays["task_index"])
        for t in range(len(behaviour)):
            observation = {"image": arrays["images"][t], "goal": arrays["goals"][t]}
            own = agent.agent.act(observation, {"task_step": int(steps_in_task[t])})
            if not expert[t]:
                assert own == behaviour[t], f"step {t} of scene {record['seed']}"
            overridden += int(expert[t] and own != behaviour[t])
            agent.agent.executed(np.array([behaviour[t]]))
    assert overridden > 0  # the expert did change actions, so telling the agent mattered


def test_bad_expert_mixing_is_refused(tmp_path):
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="expert_mix must be a probability from 0 to 1"):
            GenerateSettings("ConMaze-v0", tmp_path, n_envs=1, behaviour_agent=SHIPPED_MAZE_AGENT, expert_mix=bad)
        with pytest.raises(ValueError, match="expert_mix must be a probability"):
            DaggerSettings(tmp_path, TrainConfig(data=str(tmp_path)), expert_mix=bad)
    with pytest.raises(ValueError, match="give a behaviour agent"):
        GenerateSettings("ConMaze-v0", tmp_path, n_envs=1, expert_mix=0.5)
    deaf = tmp_path / "deaf_agent.py"  # acts, but cannot be told what was executed
    deaf.write_text(
        "class A:\n    def reset(self): pass\n    def act(self, o, i): return 0\n\n\ndef make_agent(spec): return A()\n"
    )
    settings = GenerateSettings(
        "ConMaze-v0", tmp_path / "out", n_envs=1, traj_len=5, behaviour_agent=deaf, expert_mix=0.5
    )
    with pytest.raises(ValueError, match=r"deaf_agent\.py: its agent has no executed\(actions\) method"):
        generate(settings, show_progress=False)
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_dagger_rounds_mix_the_expert_in_with_a_decaying_probability(tmp_path):
    from con_bench.training.dagger import round_expert_mix

    settings = DaggerSettings(tmp_path, TrainConfig(data=str(tmp_path)), expert_mix=0.5)
    assert [round_expert_mix(settings, r) for r in (1, 2, 3)] == [0.5, 0.25, 0.125]
    assert round_expert_mix(DaggerSettings(tmp_path, TrainConfig(data=str(tmp_path))), 1) == 0.0


def test_rounds_of_a_recipe_with_the_map_loss_record_the_perception_targets_it_trains_on(tmp_path):
    from con_bench.training.datasets import has_perception_labels

    base = tmp_path / "base"
    generate(GenerateSettings("ConMaze-v0", base, n_envs=2, traj_len=60, perception_labels=True), show_progress=False)
    settings = DaggerSettings(
        tmp_path / "dagger", replace(recipe(base), map_loss_weight=1.0), rounds=1, n_envs=1, traj_len=40
    )
    log = dagger(settings, show_progress=False)
    assert [r["round"] for r in log["rounds"]] == [0, 1]
    assert has_perception_labels(read_manifest(settings.out_dir / "round_1" / "data"))
