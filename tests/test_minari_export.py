"""con-bench export-minari: the Minari dataset reads back equal to the shards; bad input writes nothing."""

import hashlib
import json

import numpy as np
import pytest

from con_bench.cli import main
from con_bench.training.datasets import load_trajectory
from tests.helpers import generate_dataset

minari = pytest.importorskip("minari")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return generate_dataset(tmp_path_factory, "tiny", n_envs=2, traj_len=60, image_size=16)


def test_the_minari_dataset_equals_the_shards(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert main(["export-minari", str(tiny_dataset), "--dataset-id", "con-bench/tiny-explorer-v0"]) == 0
    dataset = minari.load_dataset("con-bench/tiny-explorer-v0")
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert dataset.total_episodes == 2 and dataset.total_steps == 120
    metadata = list(dataset.storage.get_episode_metadata([0, 1]))
    assert [m["seed"] for m in metadata] == [r["seed"] for r in manifest["trajectories"]]
    for record, episode in zip(manifest["trajectories"], dataset.iterate_episodes()):
        arrays = load_trajectory(tiny_dataset, record)
        assert np.array_equal(episode.observations["image"][:-1], arrays["images"])
        assert np.array_equal(episode.observations["goal"][:-1], arrays["goals"])
        assert np.array_equal(episode.actions, arrays["behaviour_actions"])
        assert np.array_equal(episode.rewards, arrays["task_success"].astype(float))
        assert not episode.terminations.any() and episode.truncations[-1] and not episode.truncations[:-1].any()
        assert np.array_equal(episode.infos["label_action"][:-1], arrays["label_actions"])
        assert np.array_equal(episode.infos["task_success"][1:], arrays["task_success"])
        assert np.array_equal(episode.infos["task_index"][:-1], arrays["task_index"])
    assert dataset.observation_space["image"].shape == (16, 16, 3)


def test_bad_input_gets_a_clear_error_and_writes_nothing(tiny_dataset, tmp_path, capsys):
    root = tmp_path / "minari"
    assert main(["export-minari", str(tmp_path), "--dataset-id", "con-bench/x-v0", "--minari-dir", str(root)]) == 2
    assert "is not a con-bench dataset" in capsys.readouterr().err
    assert main(["export-minari", str(tiny_dataset), "--dataset-id", "no version", "--minari-dir", str(root)]) == 2
    assert "is not of the form" in capsys.readouterr().err
    args = ["export-minari", str(tiny_dataset), "--dataset-id", "con-bench/twice-v0", "--minari-dir", str(root)]
    assert main(args) == 0
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_a_corrupt_shard_is_caught_and_nothing_is_left(tiny_dataset, tmp_path, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    record = json.loads((copy / "manifest.json").read_text())["trajectories"][1]
    arrays = load_trajectory(copy, record)
    arrays["images"][30] = 255 - arrays["images"][30]
    np.savez_compressed(copy / record["file"], **arrays)
    # The manifest is made to vouch for the changed shard, so the replay check is what catches it.
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["trajectories"][1]["sha256"] = hashlib.sha256((copy / record["file"]).read_bytes()).hexdigest()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    root = tmp_path / "minari"
    assert main(["export-minari", str(copy), "--dataset-id", "con-bench/bad-v0", "--minari-dir", str(root)]) == 2
    assert "step 30 of the replay does not show the shard's image" in capsys.readouterr().err
    assert not root.exists()  # not even the Minari root the export made for itself
