import hashlib
import json

import numpy as np
import pytest

from con_bench.cli import main
from con_bench.envs.experts import OracleExpert
from con_bench.envs.maze import ConMazeEnv
from con_bench.envs.splits import SPLITS
from con_bench.training.datasets import DatasetError, GenerateSettings, generate, load_trajectory, read_manifest


def _make(tmp_path, name="ds", **kwargs):
    settings = GenerateSettings("ConMaze-v0", tmp_path / name, **{"n_envs": 2, "traj_len": 300, **kwargs})
    return generate(settings, show_progress=False), tmp_path / name


def test_trajectories_come_from_the_train_split_and_hold_every_array(tmp_path):
    manifest, out = _make(tmp_path)
    assert manifest["split"] == "train" and manifest["label_policy"] == "explorer"
    records = manifest["trajectories"]
    assert [r["seed"] for r in records] == [0, 1] and all(r["seed"] in SPLITS["train"] for r in records)
    data = load_trajectory(out, records[0])
    assert data["images"].shape == (300, 64, 64, 3) and data["images"].dtype == np.uint8
    for name in ("goals", "behaviour_actions", "label_actions", "task_index", "task_success", "task_timeout"):
        assert data[name].shape == (300,)
    # Task boundaries: the index rises by one exactly after a step that ended a task.
    ended = data["task_success"] | data["task_timeout"]
    np.testing.assert_array_equal(np.diff(data["task_index"]), ended[:-1].astype(int))
    assert 0 < (data["label_actions"] != data["behaviour_actions"]).mean() < 1  # noisy behaviour, clean labels
    assert 0.05 <= records[0]["behaviour"]["keep_ratio"] <= 1.0


def test_images_are_stored_losslessly_and_actions_replay(tmp_path):
    manifest, out = _make(tmp_path, n_envs=1)
    data = load_trajectory(out, manifest["trajectories"][0])
    env = ConMazeEnv()
    observation, _ = env.reset(seed=0)
    for t in range(300):
        np.testing.assert_array_equal(observation["image"], data["images"][t])
        assert observation["goal"] == data["goals"][t]
        observation, _, _, _, info = env.step(int(data["behaviour_actions"][t]))
        assert info["task_success"] == data["task_success"][t]


def test_oracle_labels_are_shortest_path_actions(tmp_path):
    manifest, out = _make(tmp_path, n_envs=1, label_policy="oracle")
    data = load_trajectory(out, manifest["trajectories"][0])
    env = ConMazeEnv(privileged=True)
    observation, info = env.reset(seed=0)
    oracle = OracleExpert()
    for t in range(300):
        assert data["label_actions"][t] == oracle.act(observation, info)
        observation, _, _, _, info = env.step(int(data["behaviour_actions"][t]))


def test_generation_is_deterministic_parallel_and_resumable(tmp_path):
    one, _ = _make(tmp_path, "one")
    two, out = _make(tmp_path, "two", workers=2)
    assert [r["sha256"] for r in one["trajectories"]] == [r["sha256"] for r in two["trajectories"]]
    (out / two["trajectories"][1]["file"]).write_bytes(b"corrupt")
    (out / two["trajectories"][0]["file"]).unlink()
    again, _ = _make(tmp_path, "two")
    assert [r["sha256"] for r in again["trajectories"]] == [r["sha256"] for r in one["trajectories"]]
    for record in again["trajectories"]:
        assert hashlib.sha256((out / record["file"]).read_bytes()).hexdigest() == record["sha256"]


def test_a_different_dataset_in_the_same_folder_is_refused(tmp_path):
    _make(tmp_path)
    with pytest.raises(DatasetError, match="another label_policy"):
        _make(tmp_path, label_policy="oracle")


def test_manifest_errors(tmp_path):
    with pytest.raises(DatasetError, match="no dataset manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(DatasetError, match="not a con-bench dataset"):
        read_manifest(tmp_path)


def test_cli_generate(tmp_path, capsys):
    assert main(["generate", "--n-envs", "1", "--traj-len", "100", "--out", str(tmp_path / "d")]) == 0
    assert "1 trajectories, 100 frames" in capsys.readouterr().out


def test_a_crash_mid_generation_keeps_finished_shards_and_resumes(tmp_path, monkeypatch):
    import con_bench.training.datasets as datasets

    clean, _ = _make(tmp_path, "clean", n_envs=3, traj_len=120)
    real, calls = datasets._worker, [0]

    def dies_on_the_second(job):
        calls[0] += 1
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real(job)

    with monkeypatch.context() as patch:  # the real worker is back when the block ends, even on a failure
        patch.setattr(datasets, "_worker", dies_on_the_second)
        with pytest.raises(KeyboardInterrupt):
            _make(tmp_path, "crashed", n_envs=3, traj_len=120)
    partial = read_manifest(tmp_path / "crashed")
    assert not partial["complete"] and len(partial["trajectories"]) == 1
    resumed, _ = _make(tmp_path, "crashed", n_envs=3, traj_len=120)
    assert resumed["complete"] and calls[0] == 2
    assert [r["sha256"] for r in resumed["trajectories"]] == [r["sha256"] for r in clean["trajectories"]]


def test_the_shard_writer_reproduces_numpys_savez_compressed_byte_for_byte(tmp_path):
    """ConMaze's default shards are what they were before the writer thread (np.savez_compressed at
    its level 6), so the manifest hash the shipped checkpoints cite still reproduces."""
    import io

    from con_bench.training.datasets import ShardWriter, generate_trajectory, record_trajectory

    settings = GenerateSettings("ConMaze-v0", tmp_path / "unused", n_envs=1, traj_len=700)
    arrays, _ = record_trajectory(settings, 3)
    numpy_bytes = io.BytesIO()
    np.savez_compressed(numpy_bytes, **arrays)
    writer = ShardWriter(6, chunk_bytes=5 * arrays["images"][0].nbytes + 1)  # 140 buffers' worth, reused
    put = writer.start(arrays["images"].shape)
    for t, image in enumerate(arrays["images"]):
        put(t, image)
    assert writer.finish(arrays) == numpy_bytes.getvalue()
    writer = ShardWriter(6)
    put = writer.start((2, 4, 4, 3))
    with pytest.raises(ValueError, match="frame 1 out of order \\(expected frame 0\\)"):
        put(1, arrays["images"][0][:4, :4])
    writer.stop()
    data, record = generate_trajectory(settings, 0, 3)
    assert data == numpy_bytes.getvalue() and record["sha256"] == hashlib.sha256(data).hexdigest()


def test_old_and_new_shard_formats_round_trip(tmp_path):
    import io

    old, old_dir = _make(tmp_path, "old", n_envs=1)
    assert "compress_level" not in old  # the format of every dataset made before the field existed
    old_arrays = load_trajectory(old_dir, old["trajectories"][0])
    again = io.BytesIO()
    np.savez_compressed(again, **old_arrays)
    assert again.getvalue() == (old_dir / old["trajectories"][0]["file"]).read_bytes()

    new, new_dir = _make(tmp_path, "new", n_envs=1, compress_level=1)
    assert new["compress_level"] == 1 and read_manifest(new_dir)["compress_level"] == 1
    assert new["trajectories"][0]["sha256"] != old["trajectories"][0]["sha256"]
    new_arrays = load_trajectory(new_dir, new["trajectories"][0])
    for name in old_arrays:  # lossless at any level
        np.testing.assert_array_equal(new_arrays[name], old_arrays[name])
        assert new_arrays[name].dtype == old_arrays[name].dtype
    # Resuming at the same level keeps the shard; another level is refused, naming the way out.
    shard = new_dir / new["trajectories"][0]["file"]
    written = shard.stat().st_mtime_ns
    assert _make(tmp_path, "new", n_envs=1, compress_level=1)[0] == new and shard.stat().st_mtime_ns == written
    with pytest.raises(DatasetError, match="another level \\(1\\); pass --compress-level 1"):
        _make(tmp_path, "new", n_envs=1)
    with pytest.raises(DatasetError, match="another level \\(6\\); pass --compress-level 6"):
        _make(tmp_path, "old", n_envs=1, compress_level=1)
    shard.write_bytes(b"damaged")
    with pytest.raises(DatasetError, match="--compress-level 1 --out"):
        load_trajectory(new_dir, new["trajectories"][0])


@pytest.mark.parametrize("level", [-1, 10, 1.5, "1", True, None])
def test_a_bad_compress_level_is_a_clear_error(tmp_path, level):
    from con_bench.training.datasets import ShardWriter

    pattern = f"compress level must be an integer from 0 \\(stored\\) to 9 \\(smallest\\), got {level!r}"
    if level is not None:
        with pytest.raises(ValueError, match=pattern):
            _make(tmp_path, compress_level=level)
        assert not (tmp_path / "ds").exists()  # refused before anything is written
    with pytest.raises(ValueError, match=pattern):
        ShardWriter(level)


def test_a_bad_compress_level_in_a_manifest_or_on_the_command_line_is_a_clear_error(tmp_path, capsys):
    manifest, out = _make(tmp_path, n_envs=1)
    (out / "manifest.json").write_text(json.dumps({**manifest, "compress_level": "fast"}))
    with pytest.raises(DatasetError, match="field 'compress_level': compress level must be an integer"):
        read_manifest(out)
    command = ["generate", "--n-envs", "1", "--traj-len", "10", "--out", str(tmp_path / "cli")]
    assert main([*command, "--compress-level", "12"]) == 2
    assert "con-bench generate: compress level must be an integer from 0 (stored) to 9 (smallest), got 12" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main([*command, "--compress-level", "fast"])
    assert "--compress-level: invalid int value: 'fast'" in capsys.readouterr().err
    assert main([*command, "--compress-level", "0"]) == 0  # stored: no compression, still a valid shard
    assert read_manifest(tmp_path / "cli")["compress_level"] == 0


def test_an_error_while_recording_ends_the_writer_thread(tmp_path, monkeypatch):
    import threading

    import con_bench.training.datasets as datasets

    real = datasets.run_streams

    def fails_midway(env, seeds, act, steps, on_step):
        real(env, seeds, act, steps=steps // 2, on_step=on_step)  # the writer has frames by then
        raise RuntimeError("the env broke")

    monkeypatch.setattr(datasets, "run_streams", fails_midway)
    settings = GenerateSettings("ConMaze-v0", tmp_path, n_envs=1, traj_len=2000)
    with pytest.raises(RuntimeError, match="the env broke"):
        datasets.generate_trajectory(settings, 0, 0)
    assert not [t for t in threading.enumerate() if t.name == "shard-writer"]
