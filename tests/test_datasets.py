import hashlib
import json

import numpy as np
import pytest

from con_bench.cli import main
from con_bench.datasets import GenerateSettings, generate, load_trajectory, read_manifest
from con_bench.experts import OracleExpert
from con_bench.maze import ConMazeEnv
from con_bench.results import ResultsError
from con_bench.splits import SPLITS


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
    with pytest.raises(ResultsError, match="another label_policy"):
        _make(tmp_path, label_policy="oracle")


def test_manifest_errors(tmp_path):
    with pytest.raises(ResultsError, match="no dataset manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ResultsError, match="not a con-bench dataset"):
        read_manifest(tmp_path)


def test_cli_generate(tmp_path, capsys):
    assert main(["generate", "--n-envs", "1", "--traj-len", "100", "--out", str(tmp_path / "d")]) == 0
    assert "1 trajectories, 100 frames" in capsys.readouterr().out


def test_a_crash_mid_generation_keeps_finished_shards_and_resumes(tmp_path, monkeypatch):
    import con_bench.datasets as datasets

    clean, _ = _make(tmp_path, "clean", n_envs=3, traj_len=120)
    real, calls = datasets._worker, [0]

    def dies_on_the_second(job):
        calls[0] += 1
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(datasets, "_worker", dies_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        _make(tmp_path, "crashed", n_envs=3, traj_len=120)
    partial = read_manifest(tmp_path / "crashed")
    assert not partial["complete"] and len(partial["trajectories"]) == 1
    monkeypatch.setattr(datasets, "_worker", real)
    resumed, _ = _make(tmp_path, "crashed", n_envs=3, traj_len=120)
    assert resumed["complete"] and calls[0] == 2
    assert [r["sha256"] for r in resumed["trajectories"]] == [r["sha256"] for r in clean["trajectories"]]
