"""ConRoom datasets: frames stored at the env's 394x224, losslessly at the fast level, and fed to the
model exactly as evaluation feeds it (the encoder's area downscale to 128x73, ``prepare_images``, is
one function: the trainer applies it once to each stored frame as it loads a trajectory, the acting
model to each rendered frame)."""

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
    from con_bench.models.frames import prepare_images
    from con_bench.models.policy import PolicyAgent, build_model
    from con_bench.training.imitation import ADAPTERS, TrainConfig, TrajectoryStore, collate, dataset_sources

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
    store = TrajectoryStore(
        dataset_sources(room_dataset, manifest["trajectories"]), capacity=1, input_size=encoder.input_size
    )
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
    # The trainer keeps each frame as the encoder prepares it (downscaled once, when loaded); acting, the
    # encoder prepares the env's 394x224 frame itself.
    assert acting[0].shape[1:] == (224, 394, 3) and acting[0].dtype == torch.uint8
    assert len(training[0]) == record["length"] and training[0].shape[1:] == (73, 128, 3)
    torch.testing.assert_close(prepare_images(acting[0], encoder.input_size), training[0], rtol=0, atol=0)
    for name, a, b in zip(("goals", "previous actions"), acting[1:], training[1:]):
        torch.testing.assert_close(a.long(), b.long(), rtol=0, atol=0, msg=name)
    training_cnn = torch.cat(cnn_inputs)[mask]
    assert acting_cnn.shape == training_cnn.shape == (record["length"], 3, 73, 128)
    torch.testing.assert_close(acting_cnn, training_cnn, rtol=0, atol=0)


def test_frames_prepared_while_loading_are_the_encoders_own_preparation(room_dataset, monkeypatch):
    """Chunked decompression (64 frames at a time; 70 here, so the last chunk is short) with the
    downscale applied per chunk gives the frames the encoder would make of the whole raw trajectory,
    and the encoder gives the same features for raw frames and for prepared ones."""
    from con_bench.models.encoders import ImageEncoder, encoder_for
    from con_bench.models.frames import prepare_images
    from con_bench.training.datasets import frame_shape

    manifest = read_manifest(room_dataset)
    record = manifest["trajectories"][0]
    assert frame_shape(room_dataset, record) == (224, 394, 3)
    config = encoder_for((224, 394, 3), 10, 6)
    raw = load_trajectory(room_dataset, record)
    chunks = []

    def prepare(frames):
        chunks.append(len(frames))
        return prepare_images(torch.from_numpy(frames), config.input_size).numpy()

    prepared = load_trajectory(room_dataset, record, prepare_images=prepare)
    assert chunks == [64, 6]
    import con_bench.training.datasets as datasets

    if datasets.isal_zlib is not None:  # ISA-L and zlib inflate the same bytes
        monkeypatch.setattr(datasets, "isal_zlib", None)
        np.testing.assert_array_equal(load_trajectory(room_dataset, record)["images"], raw["images"])
    assert prepared["images"].shape == (70, 73, 128, 3) and prepared["images"].dtype == np.float32
    whole = prepare_images(torch.from_numpy(raw["images"]), config.input_size)
    torch.testing.assert_close(torch.from_numpy(prepared["images"]), whole, rtol=0, atol=0)
    for name in raw:
        if name != "images":
            np.testing.assert_array_equal(prepared[name], raw[name])

    torch.manual_seed(0)
    encoder = ImageEncoder(config, 32).eval()
    with torch.no_grad():
        from_raw = encoder(torch.from_numpy(raw["images"][:5]))
        from_prepared = encoder(torch.from_numpy(prepared["images"][:5]))
    torch.testing.assert_close(from_raw, from_prepared, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"prepared frames are \(224, 394\); this encoder takes \(73, 128\)"):
        encoder(torch.zeros(1, 224, 394, 3))


def test_a_shard_whose_frames_are_not_images_is_refused_by_name(tmp_path):
    import io
    import zipfile

    from con_bench.training.datasets import DatasetError, frame_shape

    buffer = io.BytesIO()
    np.savez(buffer, images=np.zeros((4, 8, 8), dtype=np.float32))
    (tmp_path / "traj_0.npz").write_bytes(buffer.getvalue())
    record = {"file": "traj_0.npz"}
    with pytest.raises(DatasetError, match=r"traj_0.npz is unreadable \(images.npy holds float32 \(4, 8, 8\)"):
        frame_shape(tmp_path, record)
    with pytest.raises(DatasetError, match="traj_0.npz is unreadable"):
        load_trajectory(tmp_path, record, ("images",))
    assert zipfile.is_zipfile(tmp_path / "traj_0.npz")


def test_the_area_downscale_is_adaptive_average_pooling():
    """Exact integer bin sums, one division: F.interpolate's "area" mode up to float rounding, for
    frame sizes whose bins are 3 to 5 pixels wide, and a flat image stays flat."""
    import torch.nn.functional as F

    from con_bench.models.frames import area_downscale

    rng = np.random.default_rng(0)
    for height, width, size in [(224, 394, (73, 128)), (100, 37, (30, 20)), (17, 9, (5, 4))]:
        frames = rng.integers(0, 256, (2, height, width, 3), dtype=np.uint8)
        expected = F.interpolate(torch.from_numpy(frames).permute(0, 3, 1, 2) / 255.0, size=size, mode="area")
        got = torch.from_numpy(area_downscale(frames, size)).permute(0, 3, 1, 2)
        torch.testing.assert_close(got, expected, rtol=0, atol=5e-7)
    flat = area_downscale(np.full((1, 224, 394, 3), 200, dtype=np.uint8), (73, 128))
    assert np.all(flat == np.float32(200) / np.float32(255))
    with pytest.raises(ValueError, match="too large a downscale"):
        area_downscale(np.zeros((1, 400, 400, 3), dtype=np.uint8), (20, 20))


def test_the_raw_inflater_reads_small_pieces_and_names_a_cut_stream():
    """ISA-L's inflater, read a few bytes at a time (a tiny stream is consumed whole by the first call
    and the rest of its output is still held inside), gives zlib's bytes; a stream cut short is an error."""
    import zlib

    import con_bench.training.datasets as datasets

    if datasets.isal_zlib is None:
        pytest.skip("isal is not installed")
    payload = np.arange(5000, dtype=np.uint16).tobytes()
    packer = zlib.compressobj(1, zlib.DEFLATED, -15)
    compressed = packer.compress(payload) + packer.flush()
    reader = datasets._RawInflater(memoryview(compressed))
    pieces = [reader.read(7) for _ in range(-(-len(payload) // 7))]
    assert b"".join(pieces) == payload and reader.read(7) == b""
    cut = datasets._RawInflater(memoryview(compressed[: len(compressed) // 2]))
    with pytest.raises(EOFError, match="ends .* bytes early"):
        datasets._read_exactly(cut, memoryview(bytearray(len(payload))))
