"""Stateful training under DistributedDataParallel: stopping and resuming leaves every process on its
own carried memory, exactly as an uninterrupted run (2 processes, gloo, CPU)."""

import datetime
import os
import shutil
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from con_bench.training.imitation import TrainConfig, train
from tests.helpers import generate_dataset

WORLD = 2
# 4 trajectories of 160 steps: each process gets 2, one per batch row, read in 8 segments of 20 steps.
# The frames budget (2 processes x 2 rows x 20 steps x 7) ends the run at step 7, mid-epoch, so the
# final carried memory is not the zero state a new epoch starts from.
CONFIG = dict(epochs=1, segment_len=20, batch_size=2, lr=1e-3, checkpoint_every=3, max_frames=560, device="cpu")
CRASH_AT = 5  # the 5th optimizer step of the first run: after the step-3 checkpoint, before the step-6 one


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate_dataset(tmp_path_factory, "maze", n_envs=4, traj_len=160)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hide_latest_checkpoint() -> None:
    """This process cannot see ``latest.pt``, as a process on a second machine whose --out is a local
    directory that rank 0 never wrote to."""
    import builtins
    import pathlib

    real_exists, real_open, real_load = pathlib.Path.exists, builtins.open, torch.load

    def hidden(path) -> bool:
        return isinstance(path, (str, os.PathLike)) and Path(path).name == "latest.pt"

    def exists(self, *args, **kwargs):
        return False if hidden(self) else real_exists(self, *args, **kwargs)

    def open_(file, *args, **kwargs):
        if hidden(file):
            raise FileNotFoundError(file)
        return real_open(file, *args, **kwargs)

    def load(f, *args, **kwargs):
        if hidden(f):
            raise FileNotFoundError(f)
        return real_load(f, *args, **kwargs)

    pathlib.Path.exists, builtins.open, torch.load = exists, open_, load


def _worker(rank: int, port: int, config: dict, resume: bool, crash_at: int | None, hide: bool, record: str) -> None:
    """One training process. Records the memory every optimizer step starts from and ends with, per
    batch row, and the summary (or "crashed")."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(WORLD), LOCAL_RANK=str(rank)
    )
    torch.set_num_threads(1)
    # A short timeout, so a process left waiting for the other (a defect) fails the test instead of hanging it.
    torch.distributed.init_process_group("gloo", timeout=datetime.timedelta(seconds=60))
    from con_bench.training.imitation import RecurrentAdapter

    steps = []
    forward = RecurrentAdapter.forward

    def recording_forward(self, model, batch, segments):
        state_in = [t.clone() for t in (self.state.time_shift, self.state.wkv, self.state.channel_shift)]
        logits = forward(self, model, batch, segments)
        steps.append((state_in, [t.clone() for t in (self.state.time_shift, self.state.wkv, self.state.channel_shift)]))
        return logits

    RecurrentAdapter.forward = recording_forward
    if crash_at is not None:
        step, calls = torch.optim.AdamW.step, [0]

        def crashing_step(self, *args, **kwargs):
            calls[0] += 1
            if calls[0] == crash_at:
                raise KeyboardInterrupt
            return step(self, *args, **kwargs)

        torch.optim.AdamW.step = crashing_step
    if hide and rank != 0:
        _hide_latest_checkpoint()
    try:
        summary = train(TrainConfig(**config), resume=resume, show_progress=False)
    except KeyboardInterrupt:
        summary = "crashed"
        torch.distributed.destroy_process_group()
    torch.save({"steps": steps, "summary": summary}, Path(record) / f"rank{rank}.pt")


def _run(config: dict, record: Path, resume=False, crash_at=None, hide=False) -> list[dict]:
    record.mkdir(parents=True)
    context = mp.start_processes(
        _worker,
        args=(_free_port(), config, resume, crash_at, hide, str(record)),
        nprocs=WORLD,
        join=False,
        start_method="spawn",
    )
    try:
        while not context.join(timeout=300):
            pass
    finally:
        for process in context.processes:
            if process.is_alive():
                process.kill()
    return [torch.load(record / f"rank{r}.pt", weights_only=False) for r in range(WORLD)]


def _assert_same_memory(a, b, what):
    for name, x, y in zip(("time_shift", "wkv", "channel_shift"), a, b):
        assert torch.equal(x, y), f"{what}: {name} differs (max {float((x - y).abs().max())})"


@pytest.fixture(scope="module")
def runs(dataset, tmp_path_factory):
    """An uninterrupted run, and a run stopped after the step-3 checkpoint (kept aside: a test that
    resumes it gets a fresh copy in the same --out, which the saved config names). The processes this
    module starts get OMP_NUM_THREADS=1 unless it is set; the rest of the session keeps its own."""
    with pytest.MonkeyPatch.context() as patch:
        if "OMP_NUM_THREADS" not in os.environ:
            patch.setenv("OMP_NUM_THREADS", "1")
        root = tmp_path_factory.mktemp("ddp")
        base = dict(data=str(dataset), **CONFIG)
        straight = _run({**base, "out": str(root / "straight")}, root / "rec-straight")
        crashed = _run({**base, "out": str(root / "resumed")}, root / "rec-crashed", crash_at=CRASH_AT)
        assert [r["summary"] for r in crashed] == ["crashed"] * WORLD
        shutil.copytree(root / "resumed", root / "stopped")
        yield dict(root=root, base=base, straight=straight)


def _stopped_run(runs) -> Path:
    out = runs["root"] / "resumed"
    shutil.rmtree(out)
    shutil.copytree(runs["root"] / "stopped", out)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("shared_out", [True, False], ids=["shared-out", "out-on-rank-0-only"])
def test_a_stopped_and_resumed_two_process_run_equals_an_uninterrupted_one(runs, tmp_path, shared_out):
    """Bit for bit: gloo's all-reduce of the same gradients is deterministic, and latest.pt holds the
    exact weights, optimizer moments, schedule and every process's memory. Without ``shared_out`` the
    second process cannot see latest.pt (a second machine), and gets it from rank 0."""
    out = _stopped_run(runs)
    saved = torch.load(out / "latest.pt", weights_only=False)
    resumed = _run({**runs["base"], "out": str(out)}, tmp_path / "rec-resumed", resume=True, hide=not shared_out)
    straight = runs["straight"]

    total = 7
    for rank in range(WORLD):  # first the memory each process resumes from: its own rows' memory
        _assert_same_memory(straight[rank]["steps"][3][0], resumed[rank]["steps"][0][0], f"rank {rank}, resumed memory")
    for rank in range(WORLD):
        assert straight[rank]["summary"]["steps"] == resumed[rank]["summary"]["steps"] == total
        assert resumed[rank]["summary"]["in_sync"]
        before, after = straight[rank]["steps"], resumed[rank]["steps"]
        assert len(before) == total and len(after) == total - 3  # the resumed run redoes steps 4 and 5
        # Steps 4..7 of each process start from, and end with, the same memory as the uninterrupted run:
        # its own rows' memory, not another process's (the two processes read different trajectories).
        for i, ((in_a, out_a), (in_b, out_b)) in enumerate(zip(before[3:], after)):
            _assert_same_memory(in_a, in_b, f"rank {rank}, step {4 + i}, memory it starts from")
            _assert_same_memory(out_a, out_b, f"rank {rank}, step {4 + i}, memory it ends with")
        assert before[3][0][1].abs().sum() > 0  # step 4 continues its trajectories: a non-zero memory
    assert not torch.equal(straight[0]["steps"][3][0][1], straight[1]["steps"][3][0][1])

    assert saved["step"] == 3 and saved["world_size"] == WORLD and len(saved["ranks"]) == WORLD
    a = torch.load(runs["root"] / "straight" / "latest.pt", weights_only=False)
    b = torch.load(out / "latest.pt", weights_only=False)
    assert a["step"] == b["step"] == total
    for name, p in a["model"].items():
        assert torch.equal(p, b["model"][name]), name
    for rank in range(WORLD):  # the final checkpoint holds every process's final memory
        _assert_same_memory(a["ranks"][rank]["memory"], b["ranks"][rank]["memory"], f"latest.pt, rank {rank}")
        _assert_same_memory(a["ranks"][rank]["memory"], straight[rank]["steps"][-1][1], f"rank {rank}'s record")


@pytest.mark.slow
def test_resuming_with_another_number_of_processes_is_refused(runs):
    out = _stopped_run(runs)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match="run of 2 processes and this run has 1 process"):
        train(TrainConfig(**runs["base"], out=str(out)), resume=True, show_progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # nothing written
