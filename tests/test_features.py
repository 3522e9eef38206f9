"""The feature cache (con-bench encode) and training on it: what is cached is what the acting agent
computes, a run resumes, a folder of another dataset or encoder is refused, and a model trained on
features acts on frames."""

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

from con_bench.cli import main
from con_bench.models.encoders import encoder_for
from con_bench.models.policy import PolicyAgent, build_model, load_model
from con_bench.training.datasets import GenerateSettings, generate, load_trajectory, read_manifest
from con_bench.training.features import (
    EncodeSettings,
    FeaturesError,
    distinct_frames,
    encode,
    load_features,
    read_features_manifest,
)
from con_bench.training.imitation import TrainConfig, TrajectoryStore, collate, dataset_sources, train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "maze"
    generate(GenerateSettings("ConMaze-v0", out, n_envs=2, traj_len=120), show_progress=False)
    return out


@pytest.fixture(scope="module")
def features(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("features") / "maze"
    encode(EncodeSettings(dataset, out), show_progress=False)
    return out


def test_distinct_frames_are_encoded_once():
    frames = np.zeros((5, 4, 4, 3), np.uint8)
    frames[1, 0, 0, 0] = frames[3, 0, 0, 0] = 7
    keep, index = distinct_frames(frames)
    assert keep.tolist() == [0, 1] and index.tolist() == [0, 1, 0, 1, 0]


def test_the_cache_holds_every_frame_as_the_backbone_sees_it(dataset, features):
    manifest = read_features_manifest(features, dataset)
    assert manifest["complete"] and manifest["encoder"]["dim"] == 320 * 2 * 2  # 64x64 frames: a 2x2 grid
    record = read_manifest(dataset)["trajectories"][0]
    shard = manifest["shards"][0]
    assert shard["frames"] == record["length"] and shard["distinct_frames"] < shard["frames"]
    cached = load_features(features, shard)
    frames = load_trajectory(dataset, record, ("images",))["images"]
    from con_bench.models.backbone import FrozenBackbone

    backbone = FrozenBackbone("efficientnet-lite0", (64, 64))
    one_at_a_time = torch.cat([backbone(torch.from_numpy(frames[t : t + 1])) for t in range(0, len(frames), 7)])
    assert torch.equal(torch.from_numpy(cached[::7]), one_at_a_time)  # the same numbers in any batch


def test_acting_feeds_the_head_what_training_fed_it(dataset, features):
    """Replay a recorded trajectory through the acting agent, which encodes its frames with the
    backbone, and through the trainer's batch builder, which reads the cache: the head's input is the
    same at every step."""
    manifest = read_manifest(dataset)
    record = manifest["trajectories"][0]
    recorded = load_trajectory(dataset, record)
    env = gym.make(manifest["env_id"], **{**manifest["env_kwargs"], "privileged": False})
    encoder = encoder_for(recorded["images"].shape[1:], env.observation_space["goal"].n, env.action_space.n)
    described = read_features_manifest(features, dataset)["encoder"]
    from dataclasses import replace

    encoder = replace(encoder, backbone=described["backbone"], input_size=tuple(described["input_size"]))
    torch.manual_seed(0)
    model = build_model("statelinformer", "small", encoder, d_model=64, head_size=16).eval()
    seen = []
    model.encoder.image.reduce.register_forward_hook(lambda module, args, out: seen.append(args[0]))
    agent = PolicyAgent(model, "features")
    agent.reset(seed=record["seed"])
    observation, info = env.reset(seed=record["seed"])
    for t in range(record["length"]):
        agent.act(observation, info)
        observation, _, _, _, info = env.step(int(recorded["behaviour_actions"][t]))
    acting = torch.cat(seen)
    seen.clear()
    store = TrajectoryStore(dataset_sources(dataset, manifest["trajectories"], features), capacity=2)
    from con_bench.training.imitation import Segment

    with torch.no_grad():
        batch = collate(store, [Segment(0, 0, record["length"], True)], model.encoder.no_action)
        model(batch["images"], batch["goals"], batch["previous"])
    training = torch.cat(seen)
    assert acting.shape == training.shape == (record["length"], 320, 2, 2)
    assert torch.equal(acting, training)


def test_encode_resumes_and_redoes_only_what_is_missing_or_damaged(dataset, features, tmp_path):
    copy = tmp_path / "features"
    shutil.copytree(features, copy)
    (copy / "feat_1.npz").unlink()  # killed before its record was written
    (copy / "feat_1.json").unlink()
    (copy / "feat_0.npz").write_bytes(b"cut short")  # a torn shard
    redone = encode(EncodeSettings(dataset, copy), show_progress=False)
    original = json.loads((features / "manifest.json").read_text())
    assert redone["complete"] and redone["shards"] == original["shards"]
    assert (copy / "feat_0.npz").read_bytes() == (features / "feat_0.npz").read_bytes()


def test_a_folder_of_another_dataset_or_encoder_is_refused(dataset, features, tmp_path):
    other = tmp_path / "other"
    generate(GenerateSettings("ConMaze-v0", other, n_envs=1, traj_len=60, seed_offset=5), show_progress=False)
    with pytest.raises(FeaturesError, match="features of another dataset"):
        read_features_manifest(features, other)
    with pytest.raises(FeaturesError, match="another dataset_manifest_sha256"):
        encode(EncodeSettings(other, features), show_progress=False)
    with pytest.raises(FeaturesError, match="another encoder"):
        encode(EncodeSettings(dataset, features, input_size=(32, 32)), show_progress=False)
    incomplete = tmp_path / "incomplete"
    shutil.copytree(features, incomplete)
    manifest = json.loads((incomplete / "manifest.json").read_text())
    (incomplete / "manifest.json").write_text(json.dumps({**manifest, "complete": False}))
    with pytest.raises(FeaturesError, match="is incomplete"):
        read_features_manifest(incomplete, dataset)
    with pytest.raises(FeaturesError, match="not a feature folder"):
        read_features_manifest(tmp_path, dataset)
    with pytest.raises(ValueError, match="unknown image backbone 'resnet'"):
        EncodeSettings(dataset, tmp_path / "x", backbone="resnet")
    with pytest.raises(ValueError, match="input size"):
        EncodeSettings(dataset, tmp_path / "x", input_size=(4, 4))
    assert main(["encode", "--data", str(dataset), "--out", str(tmp_path / "y"), "--backbone", "resnet"]) == 2


def test_a_damaged_feature_shard_is_named(features, tmp_path):
    copy = tmp_path / "features"
    shutil.copytree(features, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    (copy / "feat_0.npz").write_bytes(b"x")
    with pytest.raises(FeaturesError, match="feat_0.npz is damaged"):
        load_features(copy, manifest["shards"][0])


@pytest.mark.slow
def test_a_model_trained_on_features_keeps_the_backbone_frozen_and_out_of_its_checkpoint(dataset, features, tmp_path):
    out = tmp_path / "run"
    config = TrainConfig(
        data=str(dataset), out=str(out), features=str(features), batch_size=2, segment_len=40, epochs=1
    )
    train(config, show_progress=False)
    model, payload = load_model(out / "model.pt")
    assert payload["config"]["encoder"]["backbone"] == "efficientnet-lite0"
    assert not any(k.startswith("encoder.image._backbone") or "_blocks" in k for k in payload["state_dict"])
    assert (out / "model.pt").stat().st_size < 25 * 2**20
    # it acts on frames: the backbone is loaded from its package, frozen
    env = gym.make("ConMaze-v0")
    observation, info = env.reset(seed=3)
    agent = PolicyAgent(model, "features")
    agent.reset(seed=3)
    assert 0 <= agent.act(observation, info) < env.action_space.n
    backbone = model.encoder.image._backbone.network
    assert not backbone.training and not any(p.requires_grad for p in backbone.parameters())
    assert not any(p is q for p in model.parameters() for q in backbone.parameters())


def test_the_card_of_a_features_run_names_its_cache_and_backbone(dataset, features, tmp_path):
    from con_bench.files import file_sha256
    from con_bench.training.cards import CardError, write_card

    out = tmp_path / "run"
    config = TrainConfig(
        data=str(dataset), out=str(out), features=str(features), batch_size=2, segment_len=40, epochs=1
    )
    train(config, show_progress=False)
    card = write_card(out, "maze_lite0", tmp_path / "agents")
    described = read_features_manifest(features, dataset)
    assert card["image_encoder"] is None
    assert card["feature_cache"] == {
        "manifest_sha256": file_sha256(features / "manifest.json"),
        "dataset_manifest_sha256": described["dataset_manifest_sha256"],
        "encoder": described["encoder"],
    }
    assert card["feature_cache"]["encoder"]["backbone"] == "efficientnet-lite0"
    assert "--features" in card["commands"][0]

    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    payload = torch.load(moved / "model.pt", weights_only=True)
    payload["train_config"]["features"] = str(tmp_path / "gone")
    torch.save(payload, moved / "model.pt")
    with pytest.raises(CardError, match="has no manifest.json"):
        write_card(moved, "maze_lite0_moved", tmp_path / "agents")
    payload["train_config"]["features"] = str(features)
    payload["data_manifest_sha256"] = "0" * 64
    torch.save(payload, moved / "model.pt")
    with pytest.raises(CardError, match="another dataset"):
        write_card(moved, "maze_lite0_moved", tmp_path / "agents")
