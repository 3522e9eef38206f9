"""The trainer: segment schedule, state carrying, learning, checkpoints, resume and DDP."""

import json
import os
import platform
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.models.odometry import MAX_OFFSET
from con_bench.models.policy import load_model
from con_bench.models.rwkv7 import RWKV7Config, RWKV7State
from con_bench.training.datasets import GenerateSettings, generate, load_trajectory
from con_bench.training.imitation import Segment, TrainConfig, carry_state, collate, segment_plan, train, window_plan


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "maze"
    generate(GenerateSettings("ConMaze-v0", out, n_envs=4, traj_len=160), show_progress=False)
    return out


def _train_until_a_crash(config: TrainConfig, monkeypatch, crash_at_step: int) -> None:
    """Train ``config`` until its ``crash_at_step``-th optimiser step raises, as a killed run stops."""
    real_step, calls = torch.optim.AdamW.step, [0]

    def crashing_step(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] == crash_at_step:
            raise KeyboardInterrupt
        return real_step(self, *args, **kwargs)

    with monkeypatch.context() as patch, pytest.raises(KeyboardInterrupt):
        patch.setattr(torch.optim.AdamW, "step", crashing_step)
        train(config, show_progress=False)


def test_segment_plan_reads_every_trajectory_once_in_order():
    lengths = [130, 64, 200, 10, 90]
    rows = segment_plan(lengths, batch_size=2, segment_len=64, epoch=0, seed=0)
    seen = {}
    for row in rows:
        previous = None
        for seg in row:
            if seg.new_trajectory:
                assert seg.start == 0
            else:  # continues the row's previous segment of the same trajectory
                assert previous.trajectory == seg.trajectory and previous.end == seg.start
            seen.setdefault(seg.trajectory, []).append((seg.start, seg.end))
            previous = seg
    for t, length in enumerate(lengths):
        spans = sorted(seen[t])
        assert spans[0][0] == 0 and spans[-1][1] == length
        assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
    assert segment_plan(lengths, 2, 64, 1, 0) != rows  # reshuffled each epoch
    ranks = [segment_plan(lengths, 2, 64, 0, 0, rank=r, world=2) for r in range(2)]
    mine = [{s.trajectory for row in plan for s in row} for plan in ranks]
    assert not mine[0] & mine[1] and mine[0] | mine[1] == set(range(5))


def test_window_plan_reads_a_few_trajectories_at_a_time_and_buckets_by_length():
    rng = np.random.default_rng(0)
    task_indices = [np.repeat(np.arange(40), rng.integers(1, 150, 40))[:1000] for _ in range(12)]
    rows = window_plan(task_indices, batch_size=4, window=100, epoch=0, seed=0, group=4)
    windows = [w for row in rows for w in row]
    expected = sum(len(window_plan([t], 1, 100, 0, 0)[0]) for t in task_indices)
    assert len(windows) == len(set(windows)) == expected  # every window once
    steps = [[row[i] for row in rows if i < len(row)] for i in range(max(map(len, rows)))]
    spread = [len({w.trajectory for w in step}) for step in steps]
    assert max(spread) <= 4 + 3  # a group, plus leftovers of the previous group
    lengths = [[w.end - w.start for w in step] for step in steps]
    padding = sum(len(step) * max(step) - sum(step) for step in lengths)
    assert padding < 0.1 * sum(map(sum, lengths)), padding  # bucketed: little padding


def test_window_plan_stays_inside_tasks():
    task_index = [torch.tensor([0] * 150 + [1] * 30 + [2] * 20).numpy()]
    windows = [s for row in window_plan(task_index, 3, 100, 0, 0) for s in row]
    assert sorted((w.start, w.end) for w in windows) == [(0, 100), (100, 150), (150, 180), (180, 200)]
    assert all(w.end - w.start <= 100 for w in windows)
    assert all(len(set(task_index[0][w.start : w.end])) == 1 for w in windows)  # one task per window


def _state(batch=3):
    config = RWKV7Config(d_model=32, n_layer=2, head_size=16)
    state = RWKV7State.zeros(config, batch)
    for row in range(batch):  # a distinct value per row, so a leak between rows would show
        state.wkv[:, row] = row + 1
        state.time_shift[:, row] = row + 1
        state.channel_shift[:, row] = row + 1
    return state


def test_stateful_carries_each_rows_state_and_resets_only_new_trajectories():
    state = _state()
    segments = [Segment(0, 64, 128, False), Segment(3, 0, 64, True), None]
    out = carry_state(state, segments, "stateful")
    torch.testing.assert_close(out.wkv[:, 0], state.wkv[:, 0])  # continues: same memory, same row
    assert out.wkv[:, 1].abs().sum() == 0 and out.time_shift[:, 1].abs().sum() == 0  # new trajectory
    assert out.wkv[:, 2].abs().sum() == 0  # idle row
    stateless = carry_state(state, segments, "stateless")
    assert stateless.wkv.abs().sum() == 0 and stateless.channel_shift.abs().sum() == 0


def test_the_trajectory_store_drops_the_least_recently_read_trajectory(dataset, monkeypatch):
    import con_bench.training.imitation as train_module
    from con_bench.training.datasets import read_manifest
    from con_bench.training.imitation import TrajectoryStore, dataset_sources

    loads = []
    original = train_module.load_trajectory
    monkeypatch.setattr(
        train_module, "load_trajectory", lambda d, r, **kw: loads.append(r["index"]) or original(d, r, **kw)
    )
    records = read_manifest(dataset)["trajectories"]
    store = TrajectoryStore(dataset_sources(dataset, records), capacity=2)
    for index in (0, 1, 0, 2, 0, 1):
        assert len(store.get(index)["behaviour_actions"]) == records[index]["length"]
    # 0 was read again before 2 came, so 1 went; then 1 comes back in place of 2, never 0.
    assert loads == [records[i]["index"] for i in (0, 1, 2, 1)]


def test_the_gru_carries_its_hidden_state_like_the_rwkv_state():
    from con_bench.models.gru import GruState

    state = GruState(torch.randn(2, 3, 8))
    segments = [Segment(0, 64, 128, False), Segment(3, 0, 64, True), None]
    out = carry_state(state, segments, "stateful")
    torch.testing.assert_close(out.hidden[:, 0], state.hidden[:, 0])
    assert out.hidden[:, 1:].abs().sum() == 0
    assert carry_state(state, segments, "stateless").hidden.abs().sum() == 0


def test_the_training_loop_hands_each_row_its_own_previous_state(dataset, tmp_path, monkeypatch):
    from con_bench.models.statelinformer import StateLinFormer

    for protocol in ("stateful", "stateless"):
        calls = []
        original = StateLinFormer.forward

        def spy(self, images, goals, previous, state=None, mode="auto"):
            logits, final = original(self, images, goals, previous, state, mode)
            calls.append((state.wkv.detach().clone(), final.wkv.detach().clone()))
            return logits, final

        monkeypatch.setattr(StateLinFormer, "forward", spy)
        config = TrainConfig(
            data=str(dataset),
            out=str(tmp_path / protocol),
            memory_mode=protocol,
            epochs=2,
            segment_len=40,
            batch_size=2,
            lr=1e-3,
        )
        train(config, show_progress=False)
        monkeypatch.setattr(StateLinFormer, "forward", original)
        lengths = [160] * 4
        plans = [segment_plan(lengths, 2, 40, e, 0) for e in range(2)]
        steps = [
            [[row[i] if i < len(row) else None for row in plan] for i in range(max(map(len, plan)))] for plan in plans
        ]
        flat = [s for epoch in steps for s in epoch]
        assert len(calls) == len(flat)
        for i, segments in enumerate(flat):
            state_in = calls[i][0]
            for row, seg in enumerate(segments):
                continuing = seg is not None and not seg.new_trajectory and i > 0 and protocol == "stateful"
                if continuing:
                    torch.testing.assert_close(state_in[:, row], calls[i - 1][1][:, row])
                    assert state_in[:, row].abs().sum() > 0
                else:
                    assert state_in[:, row].abs().sum() == 0


def test_loss_drops_on_a_tiny_dataset(dataset, tmp_path):
    config = TrainConfig(
        data=str(dataset), out=str(tmp_path / "fit"), epochs=20, segment_len=40, batch_size=2, lr=3e-3, log_every=8
    )
    train(config, show_progress=False)
    lines = (tmp_path / "fit" / "metrics.csv").read_text().splitlines()[1:]
    losses = [float(line.split(",")[3]) for line in lines]
    assert losses[-1] < 0.8 * losses[0], losses
    assert (tmp_path / "fit" / "training_curve.png").stat().st_size > 1000


def test_checkpoint_round_trips_to_an_agent_that_evaluate_runs(dataset, tmp_path):
    for model, protocol in (("statelinformer", "stateful"), ("spoc", "stateless"), ("gru", "stateful")):
        out = tmp_path / model
        train(
            TrainConfig(
                data=str(dataset),
                out=str(out),
                model=model,
                memory_mode=protocol,
                epochs=1,
                segment_len=40,
                batch_size=2,
            ),
            show_progress=False,
        )
        loaded, payload = load_model(out / "model.pt")
        assert (
            payload["kind"] == model
            and payload["memory_mode"] == protocol
            and len(payload["data_manifest_sha256"]) == 64
        )
        results = evaluate(
            EvalSettings(
                out / "agent.py",
                Protocol("ConMaze-v0", n_envs=2, steps=120, task_max_steps=40),
                tmp_path / f"eval-{model}",
            ),
            show_progress=False,
        )
        assert results["complete"] and results["agent"]["batched"] and results["agent"]["name"] == f"{model}-{protocol}"
        assert results["summary"]["tasks"] > 0


def test_a_changed_checkpoint_is_refused_by_its_agent_file(dataset, tmp_path):
    out = tmp_path / "run"
    train(TrainConfig(data=str(dataset), out=str(out), epochs=1, segment_len=40, batch_size=2), show_progress=False)
    shutil.copy(out / "model.pt", tmp_path / "backup.pt")
    payload = torch.load(out / "model.pt", weights_only=True)
    payload["steps"] = -1
    torch.save(payload, out / "model.pt")
    from con_bench.agent import AgentError

    with pytest.raises(AgentError, match="SHA-256"):
        evaluate(
            EvalSettings(
                out / "agent.py", Protocol("ConMaze-v0", n_envs=1, steps=10, task_max_steps=5), tmp_path / "e"
            ),
            show_progress=False,
        )


@pytest.mark.parametrize("model", ["statelinformer", "spoc", "gru"])
def test_frames_budget_counts_labelled_frames_not_padding(dataset, tmp_path, model):
    protocol = "stateless" if model == "spoc" else "stateful"
    config = TrainConfig(
        data=str(dataset),
        out=str(tmp_path / model),
        model=model,
        memory_mode=protocol,
        segment_len=48,
        batch_size=2,
        epochs=3,
        max_frames=700,
        log_every=1,
    )
    summary = train(config, show_progress=False)
    frames = [int(line.split(",")[2]) for line in (tmp_path / model / "metrics.csv").read_text().splitlines()[1:]]
    assert summary["frames"] == frames[-1] >= 700 > frames[-2]  # stops at the first step past the budget


@pytest.mark.parametrize("model", ["statelinformer", "spoc", "gru"])
def test_resume_after_a_crash_continues_exactly(dataset, tmp_path, monkeypatch, model):
    protocol = "stateless" if model == "spoc" else "stateful"
    base = dict(
        data=str(dataset),
        model=model,
        memory_mode=protocol,
        epochs=2,
        segment_len=40,
        batch_size=2,
        lr=1e-3,
        checkpoint_every=5,
        log_every=1,
    )
    train(TrainConfig(out=str(tmp_path / "straight"), **base), show_progress=False)

    crashed = TrainConfig(out=str(tmp_path / "resumed"), **base)
    # after the step-10 checkpoint, mid-epoch, with memory being carried
    _train_until_a_crash(crashed, monkeypatch, crash_at_step=13)
    assert torch.load(tmp_path / "resumed" / "latest.pt", weights_only=False)["step"] == 10
    train(crashed, resume=True, show_progress=False)
    a, _ = load_model(tmp_path / "straight" / "model.pt")
    b, _ = load_model(tmp_path / "resumed" / "model.pt")
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)

    def logged(run):  # (step, frames) of each metrics row
        lines = (tmp_path / run / "metrics.csv").read_text().splitlines()[1:]
        return [tuple(line.split(",")[1:3]) for line in lines], [int(line.split(",")[0]) for line in lines]

    # The crashed run had logged steps 11-13 past its checkpoint; they ran again, and each step has one row.
    assert logged("resumed") == logged("straight")


def test_a_latest_pt_from_before_per_process_memory_still_resumes(dataset, tmp_path, monkeypatch):
    """Single-process checkpoints written before ``world_size`` and ``ranks`` were saved hold the
    one process's memory under ``memory``; they resume as before."""
    base = dict(data=str(dataset), epochs=1, segment_len=40, batch_size=2, checkpoint_every=3)
    train(TrainConfig(out=str(tmp_path / "straight"), **base), show_progress=False)
    crashed = TrainConfig(out=str(tmp_path / "resumed"), **base)
    _train_until_a_crash(crashed, monkeypatch, crash_at_step=5)  # after the step-3 checkpoint
    latest = tmp_path / "resumed" / "latest.pt"
    saved = torch.load(latest, weights_only=False)
    assert saved["world_size"] == 1 and saved["ranks"][0]["memory"][1] is saved["memory"][1]
    assert saved["memory"][1].abs().sum() > 0
    del saved["world_size"], saved["ranks"]
    torch.save(saved, latest)
    train(crashed, resume=True, show_progress=False)
    a, _ = load_model(tmp_path / "straight" / "model.pt")
    b, _ = load_model(tmp_path / "resumed" / "model.pt")
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(p, q), name


def test_the_checkpoint_and_card_name_the_platforms_the_steps_ran_on(dataset, tmp_path, monkeypatch):
    """Weights are the same bits only on the same kernels, threads and device: model.pt names them, a
    resume elsewhere (or from a latest.pt older than the record) appends, and the card shows them."""
    from con_bench.training.cards import write_card

    base = dict(data=str(dataset), epochs=1, segment_len=40, batch_size=2, checkpoint_every=3)
    straight = TrainConfig(out=str(tmp_path / "straight"), **base)
    train(straight, show_progress=False)
    here = torch.load(tmp_path / "straight" / "model.pt", weights_only=True)["training_platforms"]
    threads = torch.get_num_threads()
    assert len(here) == 1 and here[0].endswith(f"; {threads} CPU thread" + ("s" if threads > 1 else ""))
    assert f"torch {torch.__version__}" in here[0] and here[0].startswith(f"{platform.system()}-")
    if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):
        assert "(AVX2)" in here[0] or "AVX512" in here[0]  # the kernel levels, as a results file names them

    # A platform no run of this suite has (the suite runs on Linux), so it never equals this one.
    elsewhere = ["Windows-AMD64; python 3.10.0, numpy 1.26.0, torch 2.0.0+cpu (AVX2); 3 CPU threads"]
    assert elsewhere != here
    for name, earlier, expected in (
        ("elsewhere", elsewhere, elsewhere + here),
        ("unrecorded", None, ["not recorded", *here]),  # a latest.pt written before runs recorded it
        ("here", here, here),  # resumed where it began: one entry
    ):
        crashed = TrainConfig(out=str(tmp_path / name), **base)
        _train_until_a_crash(crashed, monkeypatch, crash_at_step=5)  # after the step-3 checkpoint
        saved = torch.load(tmp_path / name / "latest.pt", weights_only=False)
        assert saved["platforms"] == here
        del saved["platforms"]
        torch.save(saved if earlier is None else {**saved, "platforms": earlier}, tmp_path / name / "latest.pt")
        train(crashed, resume=True, show_progress=False)
        assert torch.load(tmp_path / name / "model.pt", weights_only=True)["training_platforms"] == expected, name
        assert torch.load(tmp_path / name / "latest.pt", weights_only=False)["platforms"] == expected, name

    card = write_card(tmp_path / "straight", "maze_platforms", tmp_path / "agents")
    assert card["training_platforms"] == here
    assert set(card["last_100_steps"]) == {"loss", "label_accuracy"}  # no map head, no map figure


def test_a_damaged_latest_pt_is_one_clear_error_and_writes_nothing(dataset, tmp_path):
    out = tmp_path / "run"
    flags = ["--data", str(dataset), "--out", str(out), "--epochs", "1", "--segment-len", "40", "--batch-size", "2"]
    assert main(["train", *flags]) == 0
    latest = out / "latest.pt"
    latest.write_bytes(latest.read_bytes()[: latest.stat().st_size // 2])  # a copy cut short
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "con_bench.cli", "train", *flags, "--resume"]
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    message = done.stderr.strip().splitlines()
    assert len(message) == 1 and message[0].startswith(f"con-bench train: {latest} is damaged (truncated"), message
    assert "without --resume" in message[0] and "new --out" in message[0]
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()} == before


def test_resuming_a_folder_of_another_run_is_refused_naming_what_differs(dataset, tmp_path):
    data, out = tmp_path / "data", tmp_path / "run"
    shutil.copytree(dataset, data)  # changed below: the module's dataset stays as it is
    flags = ["--data", str(data), "--out", str(out), "--epochs", "1", "--segment-len", "40", "--batch-size", "2"]
    assert main(["train", *flags]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    config = TrainConfig(data=str(data), out=str(out), epochs=1, segment_len=40, batch_size=2)
    with pytest.raises(ValueError, match=r"latest.pt holds a run with another lr \(0.001; this run: 0.002\)"):
        train(replace(config, lr=0.002), resume=True, show_progress=False)
    manifest = json.loads((data / "manifest.json").read_text())
    (data / "manifest.json").write_text(json.dumps({**manifest, "trajectories": manifest["trajectories"][:3]}))
    with pytest.raises(ValueError, match="latest.pt holds a run with another data_manifest_sha256"):
        train(config, resume=True, show_progress=False)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_config_file_that_is_not_json_is_named(tmp_path):
    (tmp_path / "c.json").write_text("{segment_len: 8")
    with pytest.raises(ValueError, match=r"train config file .*c\.json"):
        TrainConfig.from_file(tmp_path / "c.json")


def test_bad_configs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="not available for spoc"):
        TrainConfig(data="x", out="y", model="spoc", memory_mode="stateful").check()
    with pytest.raises(ValueError, match="unknown SPOC preset 'medium'"):
        TrainConfig(data="x", out="y", model="spoc", preset="medium").check()
    (tmp_path / "c.json").write_text(json.dumps({"segment_len": 8, "typo": 1}))
    with pytest.raises(ValueError, match="unknown keys"):
        TrainConfig.from_file(tmp_path / "c.json")


@pytest.mark.slow
def test_two_process_gloo_training_keeps_the_weights_in_sync(dataset, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "con_bench.cli",
        "train",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--segment-len",
        "40",
        "--batch-size",
        "1",
        "--device",
        "cpu",
    ]
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    sync = json.loads((out / "ddp_sync.json").read_text())
    assert sync["world"] == 2 and sync["in_sync"] and sync["checksums"][0] == sync["checksums"][1]
    assert Path(out / "model.pt").exists()


@pytest.fixture(scope="module")
def short_task_dataset(tmp_path_factory):
    """Tasks capped at 30 steps, so a short trajectory holds several task starts."""
    out = tmp_path_factory.mktemp("data") / "short-tasks"
    generate(GenerateSettings("ConMaze-v0", out, n_envs=2, traj_len=130, task_max_steps=30), show_progress=False)
    return out


@pytest.mark.parametrize("kind", ["statelinformer", "spoc", "gru", "statelinformer-pose"])
def test_evaluation_feeds_the_model_what_training_fed_it(short_task_dataset, kind):
    """Replay a recorded trajectory in the env through the acting agent (its previous actions forced to
    the recorded behaviour actions) and through the trainer's batch builder: the inputs the model's
    step encoder receives (image, goal, previous action; SPOC also the task step; with pose_input the
    dead-reckoned pose) are the same at every step, the first step of the stream and of each task included."""
    import gymnasium as gym

    from con_bench.models.encoders import encoder_for
    from con_bench.models.policy import PolicyAgent, build_model
    from con_bench.training.datasets import load_trajectory, read_manifest
    from con_bench.training.imitation import ADAPTERS, TrajectoryStore, collate, dataset_sources

    dataset = short_task_dataset
    manifest = read_manifest(dataset)
    record = manifest["trajectories"][0]
    recorded = load_trajectory(dataset, record)
    env = gym.make(manifest["env_id"], **{**manifest["env_kwargs"], "privileged": False})
    encoder = encoder_for(recorded["images"].shape[1:], env.observation_space["goal"].n, env.action_space.n)
    torch.manual_seed(0)
    with_pose = kind == "statelinformer-pose"
    kind = kind.removesuffix("-pose")
    size = {"spoc": {"n_head": 4}, "statelinformer": {"head_size": 16}, "gru": {"hidden": 64}}[kind]
    model = build_model(kind, "small", encoder, d_model=64, **size, **({"pose_input": True} if with_pose else {}))
    model.eval()
    seen = []

    def per_step(a):  # (..., H, W, 3) images, (..., 3) pose ids or (...) ids -> one row per step
        if a.dtype == torch.uint8:
            return a.reshape(-1, *a.shape[-3:])
        return a.reshape(-1, a.shape[-1]) if a.dim() == 3 else a.reshape(-1)

    def record_inputs(module, args, kwargs, out):  # the pose comes by keyword, None where the model has none
        seen.append([per_step(a) for a in (*args, *kwargs.values()) if a is not None])

    model.encoder.register_forward_hook(record_inputs, with_kwargs=True)
    task_steps_seen = []
    if kind == "spoc":
        original_embed = model.embed

        def embed(images, goals, previous, task_steps):
            task_steps_seen.append(task_steps.reshape(-1))
            return original_embed(images, goals, previous, task_steps)

        model.embed = embed

    # Acting: the real env, the agent's own previous action replaced by the recorded one.
    agent = PolicyAgent(model, kind)
    agent.reset(seed=record["seed"])
    observation, info = env.reset(seed=record["seed"])
    env_task_steps = []
    for t in range(record["length"]):
        np.testing.assert_array_equal(observation["image"], recorded["images"][t])
        env_task_steps.append(info["task_step"])
        agent.act(observation, info)
        agent.previous_actions = torch.tensor([int(recorded["behaviour_actions"][t])])
        observation, _, _, _, info = env.step(int(recorded["behaviour_actions"][t]))
    acting = [torch.cat(column) for column in zip(*seen)]
    acting_steps = torch.cat(task_steps_seen) if task_steps_seen else None
    assert 0 in env_task_steps[1:], "the recorded stream must hold a task start after its first step"

    # Training: the same trajectory as the trainer's adapter plans and collates it.
    seen.clear(), task_steps_seen.clear()
    config = TrainConfig(
        data=str(dataset), out="-", model=kind, memory_mode="stateless", batch_size=1, segment_len=40,
        pose_input=with_pose,
    )  # fmt: skip
    lengths = [r["length"] for r in manifest["trajectories"]]
    adapter = ADAPTERS[kind](
        config, lengths, lambda: [recorded["task_index"]] + [np.zeros(n, int) for n in lengths[1:]]
    )
    adapter.start(model, "cpu")
    store = TrajectoryStore(dataset_sources(dataset, manifest["trajectories"]), capacity=2, poses=with_pose)
    segments = sorted((s for row in adapter.plan(0, 0, 1) for s in row if s.trajectory == 0), key=lambda s: s.start)
    assert [(a.end, b.start) for a, b in zip(segments, segments[1:]) if a.end != b.start] == []
    masks = []
    with torch.no_grad():
        for segment in segments:
            batch = collate(store, [segment], model.encoder.no_action)
            adapter.forward(model, batch, [segment])
            masks.append(batch["mask"].reshape(-1))
    mask = torch.cat(masks)
    training = [torch.cat(column)[mask] for column in zip(*seen)]
    assert len(training[1]) == record["length"]
    assert len(acting) == len(training) == (4 if with_pose else 3)
    for name, a, b in zip(("images", "goals", "previous actions", "poses"), acting, training):
        torch.testing.assert_close(a.long(), b.long(), msg=name)
    if with_pose:  # the pose moved and turned along the stream, from the origin
        assert training[3][0].tolist() == [MAX_OFFSET, MAX_OFFSET, 0]
        assert len(torch.unique(training[3], dim=0)) > 5
    no_action = model.encoder.no_action
    assert int(training[2][0]) == no_action  # the stream's first step
    first_of_task = torch.tensor(env_task_steps) == 0
    if kind == "spoc":
        torch.testing.assert_close(acting_steps, torch.cat(task_steps_seen)[mask])
        torch.testing.assert_close(acting_steps, torch.tensor(env_task_steps))
        assert (training[2][first_of_task] == no_action).all()
    else:  # memory spans the stream: later tasks start with the real previous action
        assert (training[2][first_of_task][1:] != no_action).all()


def test_training_curves_are_running_means_over_log_rows(tmp_path):
    from con_bench.training.imitation import plot_training_curves, running_mean

    assert running_mean([1.0, 2.0, 3.0, 4.0], 2) == [1.0, 1.5, 2.5, 3.5]
    assert running_mean([4.0, 2.0], 10) == [4.0, 3.0]
    metrics = tmp_path / "metrics.csv"
    metrics.write_text("step,frames,loss,accuracy\n10,100,1.5,0.4\n20,200,1.0,0.6\n")
    plot_training_curves({"a": metrics, "b": metrics}, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 1000


def test_the_loss_weighs_each_tasks_first_steps_as_configured():
    from con_bench.training.imitation import loss_weights

    task_steps = torch.tensor([[0, 1, 2, 3, 0, 1]])
    mask = torch.tensor([[True, True, True, True, True, False]])
    plain = loss_weights(TrainConfig(), task_steps, mask)
    assert plain.tolist() == [[1, 1, 1, 1, 1, 0]]
    weighted = loss_weights(TrainConfig(task_start_weight=4.0, task_start_steps=2), task_steps, mask)
    assert weighted.tolist() == [[4, 4, 1, 1, 4, 0]]  # padding stays out
    with pytest.raises(ValueError, match="task_start_weight must be > 0"):
        TrainConfig(task_start_weight=0.0).check()
    memory = torch.tensor([[False, True, False, True, True, True]])  # label != the episodic explorer's
    both = loss_weights(
        TrainConfig(task_start_weight=4.0, task_start_steps=2, memory_label_weight=3.0), task_steps, mask, memory
    )
    assert both.tolist() == [[4, 12, 1, 3, 12, 0]]
    with pytest.raises(ValueError, match="memory_label_weight must be > 0"):
        TrainConfig(memory_label_weight=-1.0).check()


def test_episodic_labels_are_the_explorer_wiped_at_each_task_start_and_weigh_the_steps_memory_decides(tmp_path):
    from con_bench.envs.experts import ExploringExpert
    from con_bench.envs.maze import ConMazeEnv
    from con_bench.training.imitation import TrajectoryStore, training_data

    out = tmp_path / "episodic"
    manifest = generate(
        GenerateSettings("ConMaze-v0", out, n_envs=1, traj_len=800, episodic_labels=True), show_progress=False
    )
    assert manifest["arrays"][-1] == "episodic_label_actions"
    data = load_trajectory(
        out, manifest["trajectories"][0], ("behaviour_actions", "label_actions", "episodic_label_actions")
    )
    env = ConMazeEnv(privileged=True)
    observation, info = env.reset(seed=0)
    episodic = ExploringExpert(keep_ratio=1.0)
    episodic.reset(seed=0)
    for t in range(800):
        if info["task_step"] == 0:
            episodic.forget()
        assert data["episodic_label_actions"][t] == episodic.act(observation, info)
        observation, _, _, _, info = env.step(int(data["behaviour_actions"][t]))
    differs = data["label_actions"] != data["episodic_label_actions"]
    assert 0 < differs.mean() < 1  # memory decides some steps, not all
    config = TrainConfig(data=str(out), out=str(tmp_path / "run"), memory_label_weight=2.0, segment_len=40)
    _, _, sources, _ = training_data(config)
    store = TrajectoryStore(sources, 2, extra_arrays=("episodic_label_actions",))
    batch = collate(store, [Segment(0, 0, 800, True)], 3)
    assert batch["memory_steps"][0].numpy().tolist() == differs.tolist()
    # a dataset without them is refused, naming the flag that makes them
    plain = tmp_path / "plain"
    generate(GenerateSettings("ConMaze-v0", plain, n_envs=1, traj_len=50), show_progress=False)
    with pytest.raises(ValueError, match="--episodic-labels"):
        training_data(TrainConfig(data=str(plain), out=str(tmp_path / "x"), memory_label_weight=2.0))
    with pytest.raises(ValueError, match="label policy 'explorer'"):
        generate(GenerateSettings("ConMaze-v0", tmp_path / "o", 1, 50, label_policy="oracle", episodic_labels=True))
    # train --episodic-labels: the batches' labels, the ones the loss and the accuracy read, are the episodic ones
    imitating = TrajectoryStore(sources, 2, extra_arrays=("episodic_label_actions",), episodic_labels=True)
    batch = collate(imitating, [Segment(0, 0, 800, True)], 3)
    assert batch["labels"][0].numpy().tolist() == data["episodic_label_actions"].tolist()
    assert not batch["memory_steps"].any()
    run = tmp_path / "episodic-run"
    assert main(["train", "--data", str(out), "--out", str(run), "--episodic-labels", "--epochs", "1",
                 "--segment-len", "40", "--batch-size", "1"]) == 0  # fmt: skip
    assert load_model(run / "model.pt")[1]["train_config"]["episodic_labels"] is True
    with pytest.raises(ValueError, match="episodic_labels needs the episodic explorer's labels.*--episodic-labels"):
        training_data(TrainConfig(data=str(plain), out=str(tmp_path / "x"), episodic_labels=True))
    with pytest.raises(ValueError, match="with episodic_labels the labels are the episodic explorer's: give one"):
        TrainConfig(data="d", out="o", episodic_labels=True, memory_label_weight=3.0).check()
    with pytest.raises(ValueError, match="episodic_labels must be true or false"):
        TrainConfig(data="d", out="o", episodic_labels=1).check()


def test_a_config_defaults_its_memory_mode_to_the_models_own():
    spoc = TrainConfig(data="d", out="o", model="spoc")
    spoc.check()  # from Python as from the command line: SPOC trains stateless
    assert spoc.memory_mode == "stateless"
    assert TrainConfig(data="d", out="o").memory_mode == "stateful"
    assert TrainConfig(data="d", out="o", model="gru").memory_mode == "stateful"
    assert replace(spoc, lr=3e-4).memory_mode == "stateless"


def test_map_targets_are_each_seen_goals_way_from_its_first_sighting_on():
    from con_bench.training.imitation import map_targets

    visible = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0]], dtype=bool)  # (T=4, G=3)
    action = np.array([[2, 1, 0], [2, 0, 1], [1, 2, -1], [0, 2, 1]], dtype=np.int8)  # -1: no way to goal 2 at t=2
    assert map_targets(visible, action).tolist() == [[-1, -1, -1], [-1, 0, -1], [-1, 2, -1], [0, 2, -1]]


def test_the_map_loss_counts_the_pairs_with_a_target_on_real_steps_only():
    from con_bench.training.imitation import map_head_loss

    logits = torch.zeros(1, 2, 2, 3)  # (B, T, G, A): uniform, so each pair's cross-entropy is log 3
    logits[0, 0, 0, 1] = 5.0  # step 0, goal 0 predicts action 1
    targets = torch.tensor([[[1, -1], [2, 0]]])
    mask = torch.tensor([[True, False]])  # step 1 is padding
    loss, correct, count = map_head_loss(logits, targets, mask)
    assert count == 1 and correct == 1
    assert loss.item() == pytest.approx(-torch.log_softmax(torch.tensor([0.0, 5.0, 0.0]), 0)[1].item())


def test_training_with_the_map_loss_learns_the_map_head_and_acts_as_before(tmp_path, capsys):
    out = tmp_path / "perception"
    generate(GenerateSettings("ConMaze-v0", out, n_envs=2, traj_len=160, perception_labels=True), show_progress=False)
    run = tmp_path / "run"
    config = TrainConfig(
        data=str(out), out=str(run), map_loss_weight=1.0, epochs=12, segment_len=40, batch_size=2, lr=3e-3, log_every=8
    )
    train(config, show_progress=False)
    header, *rows = [line.split(",") for line in (run / "metrics.csv").read_text().splitlines()]
    assert header[-2:] == ["map_loss", "map_accuracy"]
    map_losses = [float(row[-2]) for row in rows]
    assert map_losses[-1] < 0.8 * map_losses[0], map_losses
    model, payload = load_model(run / "model.pt")
    assert model.config.map_head and payload["train_config"]["map_loss_weight"] == 1.0
    assert_run_folder_evaluates(run, tmp_path / "e")
    assert main(["card", str(run), "--name", "maze_map", "--agents-dir", str(tmp_path / "agents")]) == 0
    card = json.loads((tmp_path / "agents" / "checkpoints" / "maze_map.json").read_text())
    last_step = int(rows[-1][0])
    tail = [float(row[-1]) for row in rows if int(row[0]) > last_step - 100]
    assert card["last_100_steps"]["map_accuracy"] == pytest.approx(sum(tail) / len(tail), abs=1e-4)
    assert f"map accuracy {card['last_100_steps']['map_accuracy']}" in capsys.readouterr().out
    # a model without the head records its config as every checkpoint before the head did
    from con_bench.models import statelinformer

    assert "map_head" not in statelinformer.preset("small").to_dict()


def assert_run_folder_evaluates(run: Path, out: Path, n_envs: int = 1) -> None:
    """The run folder's agent.py finishes a short ConMaze evaluation with at least one task."""
    results = evaluate(
        EvalSettings(run / "agent.py", Protocol("ConMaze-v0", n_envs=n_envs, steps=60, task_max_steps=40), out),
        show_progress=False,
    )
    assert results["complete"] and results["summary"]["tasks"] > 0


def test_bad_map_loss_settings_are_refused(dataset, tmp_path):
    with pytest.raises(ValueError, match="map_loss_weight must be >= 0"):
        TrainConfig(data="x", out="y", map_loss_weight=-1.0).check()
    with pytest.raises(ValueError, match="gru has none"):
        TrainConfig(data="x", out="y", model="gru", map_loss_weight=1.0).check()
    with pytest.raises(ValueError, match=r"dataset .* lacks: make it with con-bench generate --perception-labels"):
        train(TrainConfig(data=str(dataset), out=str(tmp_path / "x"), map_loss_weight=1.0), show_progress=False)
    assert not (tmp_path / "x").exists()


def test_a_model_trained_without_the_previous_action_never_reads_it_and_evaluates(dataset, tmp_path):
    run = tmp_path / "no-previous"
    assert main(["train", "--data", str(dataset), "--out", str(run), "--no-previous-action", "--epochs", "1",
                 "--segment-len", "32", "--batch-size", "2"]) == 0  # fmt: skip
    model, payload = load_model(run / "model.pt")
    assert model.config.previous_action_input is False
    assert payload["train_config"]["previous_action_input"] is False
    torch.manual_seed(0)
    images = torch.randint(0, 256, (1, 6, 64, 64, 3), dtype=torch.uint8)
    goals = torch.randint(0, 15, (1, 6))
    outputs = [
        model(images, goals, torch.full((1, 6), action), model.initial_state(1))[0]
        for action in (0, 1, model.encoder.no_action)
    ]
    assert torch.equal(outputs[0], outputs[1]) and torch.equal(outputs[0], outputs[2])
    assert_run_folder_evaluates(run, tmp_path / "e")
    # a model fed its previous actions records its config as every checkpoint before the switch did,
    # and reads them
    from con_bench.models import statelinformer

    assert "previous_action_input" not in statelinformer.preset("small").to_dict()
    fed = statelinformer.StateLinFormer(statelinformer.preset("small", d_model=64, n_layer=2, head_size=16)).eval()
    with torch.no_grad():
        assert not torch.equal(
            fed(images, goals, torch.zeros((1, 6), dtype=torch.long), fed.initial_state(1))[0],
            fed(images, goals, torch.ones((1, 6), dtype=torch.long), fed.initial_state(1))[0],
        )


def test_the_previous_action_switch_is_refused_where_it_does_not_apply():
    with pytest.raises(ValueError, match="StateLinFormer switch; gru has none"):
        TrainConfig(data="x", out="y", model="gru", previous_action_input=False).check()
    with pytest.raises(ValueError, match="previous_action_input must be true or false"):
        TrainConfig(data="x", out="y", previous_action_input="no").check()


def test_a_model_trained_with_the_pose_input_reads_its_pose_and_evaluates(dataset, tmp_path):
    run = tmp_path / "pose"
    assert main(["train", "--data", str(dataset), "--out", str(run), "--pose-input", "--epochs", "1",
                 "--segment-len", "32", "--batch-size", "2"]) == 0  # fmt: skip
    model, payload = load_model(run / "model.pt")
    assert model.config.pose_input is True and payload["train_config"]["pose_input"] is True
    torch.manual_seed(0)
    images = torch.randint(0, 256, (1, 6, 64, 64, 3), dtype=torch.uint8)
    goals, previous = torch.randint(0, 15, (1, 6)), torch.zeros((1, 6), dtype=torch.long)
    here = torch.tensor([MAX_OFFSET, MAX_OFFSET, 0]).repeat(1, 6, 1)  # at the origin, as it began
    there = here.clone()
    there[..., 0] += 3
    with torch.no_grad():
        assert not torch.equal(
            model(images, goals, previous, model.initial_state(1), poses=here)[0],
            model(images, goals, previous, model.initial_state(1), poses=there)[0],
        )
    with pytest.raises(ValueError, match="reads the agent's dead-reckoned pose: give poses"):
        model(images, goals, previous, model.initial_state(1))
    assert_run_folder_evaluates(run, tmp_path / "e", n_envs=2)
    # a model without the switch records its config as every checkpoint before it did
    from con_bench.models import statelinformer

    assert "pose_input" not in statelinformer.preset("small").to_dict()


def test_the_pose_input_is_refused_where_it_does_not_apply(dataset, tmp_path):
    with pytest.raises(ValueError, match="pose_input is a StateLinFormer switch; spoc has none"):
        TrainConfig(data="x", out="y", model="spoc", memory_mode="stateless", pose_input=True).check()
    with pytest.raises(ValueError, match="pose_input must be true or false"):
        TrainConfig(data="x", out="y", pose_input="yes").check()
    with pytest.raises(ValueError, match="trains on pixels: drop features"):
        TrainConfig(data="x", out="y", features="f", pose_input=True).check()
    manifest = json.loads((dataset / "manifest.json").read_text())
    from con_bench.training.imitation import check_pose_input

    check_pose_input(TrainConfig(data="x", out="y", pose_input=True), manifest)
    with pytest.raises(ValueError, match="ConMaze's grid of cells and quarter turns; the dataset is ConRoom-v0"):
        check_pose_input(TrainConfig(data="x", out="y", pose_input=True), {**manifest, "env_id": "ConRoom-v0"})
