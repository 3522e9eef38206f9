"""Acting latency against context length, and training throughput, of the reference models.

    pip install -e ".[models]" && python benchmarks/agent_speed.py

Per-step acting latency (one stream, batch 1, CPU, small presets, median over a window of steps):

- StateLinFormer is stepped for real through a 5000-step stream; its cost per step is the RWKV-7
  recurrence, so it should not depend on how much it has seen. (It does, by ~1.3-1.5x, unless
  denormal floats are flushed: its decaying memory fills with them. ``--keep-denormals`` shows that.)
- SPOC keeps at most 100 steps of its task as context, so its latency stops growing at 100. It is
  timed with its key/value cache (how the agent acts) beside the full recompute of the window
  (``act_step(cache=False)``), interleaved in the same run: while a task's window grows (context 50)
  a cached step is one new query per layer; once it slides (context >= 101: the oldest step leaves
  and every layer >= 2 key/value changes) the cached path recomputes the window too, minus the last
  layer's work for the earlier steps (see con_bench/models/spoc.py). The same pairs at the
  evaluator's batch of 16 streams follow the table.
- "Transformer, unbounded window" is the same SPOC network allowed to attend to the whole stream,
  with the cache (never slides: one query per step, attention over all of it) and recomputed every
  step: what a fixed-window model avoids and a memory model does not need.

Training throughput: labelled frames per second of forward + backward + AdamW on the small presets,
StateLinFormer on B x 64-step segments (stateful), SPOC on B x 100-step windows (B = ``--batch``, the
trainer's default 16). Beside it, in the same run, the image CNN alone (forward + backward on 1024
frames): the current patch-stem, ReLU, channels-last encoder against the earlier 5x5-stem GELU NCHW
one it replaced (built here as the baseline), medians of interleaved repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from con_bench.models import spoc, statelinformer
from con_bench.models.encoders import EncoderConfig
from con_bench.models.policy import flush_denormals

CONTEXTS = (50, 100, 1000, 5000)


def _inputs(batch: int, t_len: int = 1):
    images = torch.randint(0, 256, (batch, t_len, 64, 64, 3), dtype=torch.uint8)
    goals = torch.randint(0, 15, (batch, t_len))
    previous = torch.randint(0, 3, (batch, t_len))
    return images, goals, previous


@torch.no_grad()
def statelinformer_latency(window: int) -> dict[int, float]:
    model = statelinformer.StateLinFormer(statelinformer.preset("small")).eval()
    images, goals, previous = _inputs(1, 1)
    context = model.initial_context(1)
    for _ in range(30):  # warm up on a throwaway stream
        _, context = model.act_step(context, images[:, 0], goals[:, 0], previous[:, 0], torch.zeros(1))
    context = model.initial_context(1)
    times, out = [], {}
    for step in range(1, max(CONTEXTS) + 1):
        start = time.perf_counter()
        _, context = model.act_step(context, images[:, 0], goals[:, 0], previous[:, 0], torch.zeros(1))
        times.append(time.perf_counter() - start)
        if step in CONTEXTS:
            out[step] = statistics.median(times[-window:])
    return out


def _spoc_context(model: spoc.SpocPolicy, batch: int, held: int, cache: bool) -> spoc.SpocContext:
    """A context holding ``held`` steps (random: the cost does not depend on the values)."""
    context = model.initial_context(batch, cache=cache)
    context.tokens[:, :held] = torch.randn(batch, held, model.config.d_model)
    context.length[:] = held
    for cached in (context.keys or []) + (context.values or []):
        cached[:, :, :held] = torch.randn_like(cached[:, :, :held])
    return context


@torch.no_grad()
def spoc_latency(window_steps: int, context_window: int, batch: int = 1) -> dict[str, dict[int, float]]:
    """Per-step latency at each context length, with the cache and with the full recompute, interleaved."""
    config = spoc.preset("small", window=context_window, max_task_steps=max(CONTEXTS))
    model = spoc.SpocPolicy(config).eval()
    images, goals, previous = _inputs(batch, 1)
    out = {"cache": {}, "full recompute": {}}
    for length in CONTEXTS:
        # The step at task step length - 1: the window holds the task's earlier steps, at most a window.
        held = min(length - 1, context_window)
        task_steps = torch.full((batch,), length - 1)
        contexts = {name: _spoc_context(model, batch, held, name == "cache") for name in out}
        times = {name: [] for name in out}
        for _ in range(window_steps):
            for name, context in contexts.items():
                start = time.perf_counter()
                model.act_step(context, images[:, 0], goals[:, 0], previous[:, 0], task_steps, cache=name == "cache")
                times[name].append(time.perf_counter() - start)
        for name in out:
            out[name][length] = statistics.median(times[name])
    return out


def earlier_cnn() -> torch.nn.Module:
    """The image CNN before the patch stem: 5x5 then 3x3 stride-2 convolutions, GELU, NCHW."""
    layers, previous = [], 3
    for i, width in enumerate((16, 32, 64, 64)):
        layers += [torch.nn.Conv2d(previous, width, 5 if i == 0 else 3, 2, 2 if i == 0 else 1), torch.nn.GELU()]
        previous = width
    return torch.nn.Sequential(*layers, torch.nn.AdaptiveAvgPool2d(4), torch.nn.Flatten(), torch.nn.Linear(1024, 192))


def cnn_frames_per_second(repeats: int = 3, frames: int = 1024) -> dict[str, float]:
    from con_bench.models.encoders import ImageEncoder

    images = torch.randint(0, 256, (frames, 64, 64, 3), dtype=torch.uint8)
    current = ImageEncoder(EncoderConfig(), 192)
    earlier = earlier_cnn()
    runs = {
        "earlier CNN (5x5 stem, GELU, NCHW)": lambda: earlier(images.permute(0, 3, 1, 2).float().contiguous() / 255),
        "current CNN (4x4 patch stem, ReLU, channels-last)": lambda: current(images),
    }
    times = {name: [] for name in runs}
    for _ in range(repeats + 1):  # interleaved; the first round warms up
        for name, forward in runs.items():
            start = time.perf_counter()
            forward().sum().backward()
            times[name].append(time.perf_counter() - start)
    return {name: frames / statistics.median(t[1:]) for name, t in times.items()}


def training_frames_per_second(kind: str, steps: int, batch: int = 16) -> float:
    if kind == "statelinformer":
        model, t_len = statelinformer.StateLinFormer(statelinformer.preset("small")), 64
    else:
        model, t_len = spoc.SpocPolicy(spoc.preset("small")), 100
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    images, goals, previous = _inputs(batch, t_len)
    labels = torch.randint(0, 3, (batch, t_len))
    state = model.initial_state(batch) if kind == "statelinformer" else None
    times = []
    for _ in range(steps + 1):
        start = time.perf_counter()
        if kind == "statelinformer":
            logits, state = model(images, goals, previous, state)
            state = state.detach()
        else:
            logits = model(images, goals, previous, torch.arange(t_len).repeat(batch, 1))
        loss = torch.nn.functional.cross_entropy(logits.reshape(-1, 3), labels.reshape(-1))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - start)
    return batch * t_len / statistics.median(times[1:])  # the first step warms up


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window", type=int, default=100, help="steps per latency median")
    parser.add_argument("--train-steps", type=int, default=10)
    parser.add_argument("--batch", type=int, default=16, help="training batch rows (the trainer's default)")
    parser.add_argument("--act-batch", type=int, default=16, help="streams per SPOC act_batch call (the evaluator's)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--keep-denormals", action="store_true", help="measure without flushing denormal floats")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.keep_denormals:
        flush_denormals()  # as PolicyAgent and the trainer do
    assert EncoderConfig().num_actions == 3
    window_spoc = spoc_latency(args.window, 100)
    unbounded = spoc_latency(max(5, args.window // 10), max(CONTEXTS))
    rows = {
        "StateLinFormer (RWKV-7), memory across the stream": statelinformer_latency(args.window),
        "SPOC-style Transformer, 100-step window, KV cache": window_spoc["cache"],
        "SPOC-style Transformer, 100-step window, full recompute": window_spoc["full recompute"],
        "Transformer, unbounded window, KV cache": unbounded["cache"],
        "Transformer, unbounded window (full recompute)": unbounded["full recompute"],
    }
    width = max(map(len, rows))
    print(f"per-step acting latency, ms (batch 1, CPU, {torch.get_num_threads()} threads, small presets)")
    print(f"{'model':<{width}}  " + "  ".join(f"{'ctx ' + str(c):>9}" for c in CONTEXTS) + f"  {'5000/100':>8}")
    for name, latency in rows.items():
        cells = "  ".join(f"{latency[c] * 1e3:>9.2f}" for c in CONTEXTS)
        print(f"{name:<{width}}  {cells}  {latency[5000] / latency[100]:>8.2f}")
    print()
    batched = spoc_latency(max(5, args.window // 5), 100, batch=args.act_batch)
    print(f"SPOC per act_batch call at the evaluator's batch of {args.act_batch} streams, ms (all at one context)")
    for name, latency in batched.items():
        print(f"  {name:<16} " + "  ".join(f"ctx {c}: {latency[c] * 1e3:>7.2f}" for c in CONTEXTS))
    print(
        "  cache / full recompute  "
        + "  ".join(f"ctx {c}: {batched['cache'][c] / batched['full recompute'][c]:>7.2f}" for c in CONTEXTS)
    )
    print()
    print(f"training throughput, labelled frames/s (forward + backward + AdamW, batch {args.batch}, CPU)")
    for kind, label in (
        ("statelinformer", "StateLinFormer small, 64-step segments"),
        ("spoc", "SPOC small, 100-step windows"),
    ):
        print(f"  {label:<50} {training_frames_per_second(kind, args.train_steps, args.batch):>8,.0f}")
    print("image CNN alone, frames/s (forward + backward, 1024 frames of 64x64)")
    cnn = cnn_frames_per_second()
    baseline = next(iter(cnn.values()))
    for label, fps in cnn.items():
        print(f"  {label:<50} {fps:>8,.0f}  x{fps / baseline:.2f}")


if __name__ == "__main__":
    main()
