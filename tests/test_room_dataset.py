"""ConRoom datasets: frames stored at the env's 394x224, losslessly at the fast level, and fed to the
model exactly as evaluation feeds it (the encoder's area downscale to 128x73 happens in the model,
on the same pixels, in training and in acting)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from con_bench.training.datasets import FAST_COMPRESS_LEVEL, load_trajectory, read_manifest
from tests.helpers import generate_dataset


@pytest.fixture(scope="module")
def room_dataset(tmp_path_factory):
    """Tasks capped at 20 steps, so a short stream holds several task starts."""
    return generate_dataset(tmp_path_factory, "room", "ConRoom-v0", n_envs=1, traj_len=70, task_max_steps=20)


def test_room_shards_hold_full_resolution_frames_at_the_fast_level(room_dataset):
    manifest = read_manifest(room_dataset)
    assert manifest["compress_level"] == FAST_COMPRESS_LEVEL
    record = manifest["trajectories"][0]
    recorded = load_trajectory(room_dataset, record)
    assert recorded["images"].shape == (70, 224, 394, 3)
    env = gym.make(manifest["env_id"], **{**manifest["env_kwargs"], "privileged": False})
    observation, _ = env.reset(seed=record["seed"])
    for t in range(record["length"]):  # lossless: the replayed stream is the stored one, pixel for pixel
        np.testing.assert_array_equal(observation["image"], recorded["images"][t])
        observation, _, _, _, _ = env.step(int(recorded["behaviour_actions"][t]))
    env.close()


@pytest.mark.parametrize("kind", ["statelinformer", "spoc"])
def test_a_recorded_room_stream_feeds_the_encoder_what_the_training_batch_feeds_it(room_dataset, kind):
    """As test_train's maze check, on ConRoom's large frames: replay the stored trajectory in the real
    env through the acting agent (its previous actions forced to the recorded ones) and through the
    trainer's batch builder; the step encoder's inputs, and the downscaled frames its CNN sees, are
    the same at every step."""
    from con_bench.models.encoders import encoder_for
    from con_bench.models.policy import PolicyAgent, build_model
    from con_bench.training.imitation import ADAPTERS, TrainConfig, TrajectoryStore, collate

    manifest = read_manifest(room_dataset)
    record = manifest["trajectories"][0]
    recorded = load_trajectory(room_dataset, record)
    env = gym.make(manifest["env_id"], **{**manifest["env_kwargs"], "privileged": False})
    encoder = encoder_for(recorded["images"].shape[1:], env.observation_space["goal"].n, env.action_space.n)
    assert encoder.input_size == (73, 128)  # the model downscales: what it sees is not a 128x73 render
    torch.manual_seed(0)
    model = build_model(kind, "small", encoder, d_model=64, **({"n_head": 4} if kind == "spoc" else {"head_size": 16}))
    model.eval()
    inputs, cnn_inputs = [], []

    def per_step(a):  # (..., H, W, 3) images or (...) ids -> one row per step
        return a.reshape(-1, *a.shape[-3:]) if a.dim() >= 3 else a.reshape(-1)

    model.encoder.register_forward_hook(lambda module, args, out: inputs.append([per_step(a) for a in args]))
    model.encoder.image.conv.register_forward_pre_hook(lambda module, args: cnn_inputs.append(args[0].clone()))

    agent = PolicyAgent(model, kind)
    agent.reset(seed=record["seed"])
    observation, info = env.reset(seed=record["seed"])
    task_starts = []
    for t in range(record["length"]):
        task_starts.append(info["task_step"] == 0)
        agent.act(observation, info)
        agent.previous_actions = torch.tensor([int(recorded["behaviour_actions"][t])])
        observation, _, _, _, info = env.step(int(recorded["behaviour_actions"][t]))
    env.close()
    acting = [torch.cat(column) for column in zip(*inputs)]
    acting_cnn = torch.cat(cnn_inputs)
    assert any(task_starts[1:]), "the recorded stream must hold a task start after its first step"

    inputs.clear(), cnn_inputs.clear()
    config = TrainConfig(
        data=str(room_dataset), out="-", model=kind, memory_mode="stateless", batch_size=1, segment_len=25
    )
    adapter = ADAPTERS[kind](config, [record["length"]], lambda: [recorded["task_index"]])
    adapter.start(model, "cpu")
    store = TrajectoryStore(room_dataset, manifest["trajectories"], capacity=1)
    segments = sorted((s for row in adapter.plan(0, 0, 1) for s in row), key=lambda s: s.start)
    assert [(a.end, b.start) for a, b in zip(segments, segments[1:]) if a.end != b.start] == []
    masks = []
    with torch.no_grad():
        for segment in segments:
            batch = collate(store, [segment], model.encoder.no_action)
            adapter.forward(model, batch, [segment])
            masks.append(batch["mask"].reshape(-1))
    mask = torch.cat(masks)
    training = [torch.cat(column)[mask] for column in zip(*inputs)]
    assert len(training[0]) == record["length"] and training[0].shape[1:] == (224, 394, 3)
    for name, a, b in zip(("images", "goals", "previous actions"), acting, training):
        torch.testing.assert_close(a.long(), b.long(), rtol=0, atol=0, msg=name)
    training_cnn = torch.cat(cnn_inputs)[mask]
    assert acting_cnn.shape == training_cnn.shape == (record["length"], 3, 73, 128)
    torch.testing.assert_close(acting_cnn, training_cnn, rtol=0, atol=0)
