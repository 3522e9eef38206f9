"""The tools researchers already use, driven on both envs as a user would drive them: Gymnasium's
checkers, vector envs and vector wrappers, stable-baselines3's checker, PPO and episode statistics,
the task-statistics wrappers and callback, and Minari's ``recover_environment``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.env_match import check_environments_match
from gymnasium.wrappers.vector import RecordEpisodeStatistics, RecordVideo

import con_bench  # noqa: F401  (registers the envs)
from con_bench.cli import main
from con_bench.streams.runner import run_streams
from con_bench.training.task_statistics import RecordTaskStatistics, RecordTaskStatisticsVector
from tests.helpers import generate_dataset, write_agent

ROOT = Path(__file__).resolve().parent.parent
ENVS = [("ConMaze-v0", {"max_steps": 60, "task_max_steps": 20}), ("ConRoom-v0", {"max_steps": 12, "task_max_steps": 5})]


@pytest.mark.parametrize("env_id, settings", ENVS, ids=["maze", "room"])
def test_gymnasiums_checkers_pass(env_id, settings):
    check_env(gym.make(env_id, render_mode="rgb_array", **settings).unwrapped, skip_render_check=False)
    check_environments_match(gym.make(env_id, **settings), gym.make(env_id, **settings), num_steps=10)


def test_the_observations_follow_their_spaces_key_order():
    for env_id, settings in ENVS:
        env = gym.make(env_id, **settings)
        observation, _ = env.reset(seed=0)
        assert list(observation) == list(env.observation_space.spaces), env_id
    vector = gym.make_vec("ConMaze-v0", num_envs=2, vectorization_mode="vector_entry_point")
    observations, _ = vector.reset(seed=0)
    assert list(observations) == list(vector.single_observation_space.spaces)


def test_streams_end_by_the_envs_own_step_count_not_a_time_limit():
    for env_id, _ in ENVS:
        env = gym.make(env_id, max_steps=7000)
        assert env.spec.max_episode_steps is None and env.unwrapped.max_steps == 7000, env_id
        assert gym.make(env_id).unwrapped.max_steps == 5000


@pytest.mark.slow
@pytest.mark.parametrize("env_id, settings", ENVS, ids=["maze", "room"])
@pytest.mark.parametrize("mode", ["sync", "async", "vector_entry_point"])
def test_vector_envs_carry_each_envs_privileged_info_whole(env_id, settings, mode):
    if mode == "vector_entry_point" and gym.spec(env_id).vector_entry_point is None:
        pytest.skip(f"{env_id} has no native vector env")
    seeds = [1000001, 1000002, 1000003]
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode=mode, privileged=True, **settings)
    singles = [gym.make(env_id, privileged=True, **settings) for _ in seeds]
    _, infos = envs.reset(seed=seeds)
    single_infos = [env.reset(seed=s)[1] for env, s in zip(singles, seeds)]
    for step in range(settings["max_steps"] - 1):
        actions = np.array([(step + i) % 3 for i in range(3)])
        for i, single in enumerate(single_infos):
            assert np.array_equal(infos["privileged"][i]["visible_cells"], single["privileged"]["visible_cells"])
            assert infos["privileged"][i]["pose"] == single["privileged"]["pose"]
        _, _, _, _, infos = envs.step(actions)
        single_infos = [env.step(int(a))[4] for env, a in zip(singles, actions)]
    lengths = {len(infos["privileged"][i]["visible_cells"]) for i in range(3)}
    assert len(lengths) > 1  # the envs see different numbers of cells: what used to fail to stack
    envs.close()


def test_vector_record_video_and_episode_statistics_on_the_native_vector_env(tmp_path):
    pytest.importorskip("moviepy")
    envs = gym.make_vec(
        "ConMaze-v0", num_envs=3, vectorization_mode="vector_entry_point", render_mode="rgb_array", max_steps=30
    )
    envs.reset(seed=0)
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 3 and frames[0].shape == (64, 64, 3)
    envs = RecordEpisodeStatistics(RecordVideo(envs, str(tmp_path), step_trigger=lambda s: s == 0, video_length=20))
    envs.reset(seed=0)
    episodes = []
    for _ in range(61):
        *_, infos = envs.step(np.zeros(3, dtype=np.int64))
        if "episode" in infos:
            episodes.append(infos["episode"]["l"][infos["_episode"]].tolist())
    envs.close()
    assert episodes == [[30, 30, 30], [30, 30, 30]]  # every 30-step stream is one episode
    assert [p.suffix for p in tmp_path.iterdir()] == [".mp4"]


def reference_tasks(env_id: str, settings: dict, seeds: list[int], actions) -> list[list]:
    """The evaluator's task records of the same streams (one code path: run_streams)."""
    envs = gym.make_vec(env_id, num_envs=len(seeds), vectorization_mode="sync", **settings)
    records = run_streams(envs, seeds, lambda step, o, i: actions(step))
    return [[(r.steps, r.success, r.task_index) for r in stream if not r.cut_off] for stream in records]


@pytest.mark.parametrize("env_id, settings", ENVS, ids=["maze", "room"])
def test_task_statistics_report_each_finished_task_as_the_evaluator_records_it(env_id, settings):
    seeds = [1000001, 1000002]
    n = len(seeds)
    steps = settings["max_steps"]
    rng = np.random.default_rng(0)
    plan = rng.integers(3, size=(steps, n))
    expected = reference_tasks(env_id, settings, seeds, lambda step: plan[step])
    assert sum(map(len, expected)) > 0

    vector = RecordTaskStatisticsVector(gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **settings))
    vector.reset(seed=seeds)
    got, in_order = [[] for _ in seeds], []
    for step in range(steps + 3):  # past the streams' end: the autoreset step starts new streams
        *_, infos = vector.step(plan[step % steps])
        for i in np.flatnonzero(infos.get("_task", np.zeros(n, dtype=bool))):
            assert step < steps, "a task reported in the step that reset its stream"
            task = infos["task"]
            got[i].append((int(task["l"][i]), bool(task["success"][i]), int(task["index"][i])))
            in_order.append(int(task["l"][i]))
    assert got == expected
    assert list(vector.length_queue) == in_order

    single = RecordTaskStatistics(gym.make(env_id, **settings))
    single.reset(seed=seeds[0])
    reported = []
    for step in range(steps):
        *_, info = single.step(int(plan[step, 0]))
        if "task" in info:
            reported.append((info["task"]["l"], info["task"]["success"], info["task"]["index"]))
            assert 0.0 <= info["task"]["spl"] <= 1.0
    assert reported == expected[0]
    assert list(single.length_queue) == [t[0] for t in expected[0]]


def test_sb3_check_env_ppo_episode_statistics_and_task_statistics(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.logger import configure

    from con_bench.training.vec_env import TaskStatisticsCallback, make_vec_env

    for env_id, settings in ENVS:
        sb3_check_env(gym.make(env_id, **settings))
    vec = make_vec_env("ConMaze-v0", n_envs=4, seed=0, max_steps=100, task_max_steps=30)
    model = PPO("MultiInputPolicy", vec, n_steps=64, batch_size=128, n_epochs=1, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(total_timesteps=512, callback=TaskStatisticsCallback())
    # 512 timesteps are 128 steps of each of the 4 envs: one whole 100-step stream each.
    assert [episode["l"] for episode in model.ep_info_buffer] == [100] * 4
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(float(row["tasks/finished"]) > 0 for row in rows)
    assert all(0.0 <= float(row["tasks/success_rate"]) <= 1.0 and float(row["tasks/mean_steps"]) <= 30 for row in rows)
    assert rows[-1]["rollout/ep_len_mean"] == "100.0"


def test_minari_recovers_the_environment(tmp_path_factory, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    data = generate_dataset(tmp_path_factory, "recover", n_envs=1, traj_len=30, image_size=16)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert main(["export-minari", str(data), "--dataset-id", "con-bench/recover-explorer-v0"]) == 0
    dataset = minari.load_dataset("con-bench/recover-explorer-v0")
    env = dataset.recover_environment()
    assert env.spec.id == "ConMaze-v0" and env.spec.kwargs["image_size"] == 16
    observation, info = env.reset(seed=int(dataset.storage.get_episode_metadata([0]).__next__()["seed"]))
    episode = next(dataset.iterate_episodes())
    assert np.array_equal(observation["image"], episode.observations["image"][0])  # the same scene, recovered
    observation, reward, terminated, truncated, info = env.step(int(episode.actions[0]))
    assert np.array_equal(observation["image"], episode.observations["image"][1])


BATCHED_ORACLE = """
from con_bench.envs.experts import OracleExpert


class BatchedOracle:
    name = "batched oracle"
    privileged = True

    def reset(self, seeds=None):
        self.experts = [OracleExpert(seed) for seed in seeds]

    def act(self, observation, info):
        return self.experts[0].act(observation, info)

    def act_batch(self, observations, infos):
        return [
            expert.act({key: value[i] for key, value in observations.items()}, info)
            for i, (expert, info) in enumerate(zip(self.experts, infos))
        ]


def make_agent(spec):
    return BatchedOracle()
"""


@pytest.mark.slow
@pytest.mark.parametrize("env_id, steps", [("ConMaze-v0", 300), ("ConRoom-v0", 120)], ids=["maze", "room"])
def test_a_batched_privileged_agent_evaluates_as_its_single_stream_form(tmp_path, env_id, steps):
    batched = write_agent(tmp_path, "batched_oracle", BATCHED_ORACLE)
    common = ["--env", env_id, "--n-envs", "2", "--steps", str(steps), "--workers", "1"]
    assert main(["evaluate", str(batched), *common, "--batch-size", "2", "--out", str(tmp_path / "b")]) == 0
    assert main(["evaluate", str(ROOT / "agents" / "oracle.py"), *common, "--out", str(tmp_path / "s")]) == 0
    batched_run = json.loads((tmp_path / "b" / "results.json").read_text())
    single_run = json.loads((tmp_path / "s" / "results.json").read_text())
    assert batched_run["agent"]["batched"] and batched_run["agent"]["privileged"]
    assert batched_run["tasks"] == single_run["tasks"] and len(single_run["tasks"]) >= 2
