"""``con-bench rollout``: one stream of an agent file or an expert, its tasks, and optionally a video.

An agent file runs as in an evaluation (public info only, the same guards, the derived seed), on the
env's official task cap; an expert gets the privileged env and is seeded with the scene seed, so the
same command always prints the same tasks. With a video path the stream is also written as a video
(``con_bench.streams.video``); if the agent fails, the video of the steps so far is kept.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from con_bench.envs.experts import ExploringExpert, OracleExpert
from con_bench.envs.splits import OFFICIAL, SPLITS, Protocol, split_of
from con_bench.errors import InvalidInput
from con_bench.evaluation.evaluator import DEFAULT_STEP_TIME_LIMIT, AgentRunner
from con_bench.streams.runner import TaskRecord, run_streams

EXPERTS = {"exploring": ExploringExpert, "oracle": OracleExpert}


def stream_protocol(env_id: str, seed: int, steps: int) -> Protocol:
    """The one-stream protocol an agent's spec names for scene ``seed``."""
    if env_id not in OFFICIAL:
        raise InvalidInput(f"no protocol for env {env_id!r}; known: {sorted(OFFICIAL)}")
    split = split_of(seed) or "test"
    offset = seed - SPLITS[split].start if seed in SPLITS[split] else 0
    return Protocol(env_id, split, n_envs=1, steps=steps, seed_offset=offset)  # the official task cap


def rollout_agent(
    agent_path: Path,
    env_id: str,
    seed: int,
    steps: int,
    video: Path | None = None,
    progress: Callable[[int], None] | None = None,
    step_time_limit: float | None = DEFAULT_STEP_TIME_LIMIT,
) -> list[TaskRecord]:
    """One stream of an agent file on scene ``seed``; raises AgentError / AgentFailure as evaluate does."""
    protocol = stream_protocol(env_id, seed, steps)
    runner = AgentRunner(Path(agent_path), env_id, protocol, step_time_limit, {seed: video} if video else None)
    records = runner.run([seed], progress or (lambda n: None))[seed]
    return [TaskRecord(**r) for r in records]


def rollout_expert(
    expert: str,
    env_id: str,
    seed: int,
    steps: int,
    video: Path | None = None,
    progress: Callable[[int], None] | None = None,
    env_kwargs: dict | None = None,
) -> list[TaskRecord]:
    """One stream of a privileged expert, seeded with the scene seed."""
    from con_bench.streams.video import StreamVideo

    env = gym.make(env_id, max_steps=steps, privileged=True, **(env_kwargs or {}))
    agent = EXPERTS[expert](seed=seed)
    agent.reset()  # keeps the seeded random draws
    recorder = StreamVideo(video, env) if video else None

    def on_step(step, action, observation, info) -> None:
        if recorder is not None:
            recorder.step(observation, info)
        if progress is not None:
            progress(1)

    try:
        return run_streams(env, [seed], lambda step, o, i: agent.act(o, i), on_step=on_step)[0]
    finally:
        if recorder is not None:
            recorder.close()
        env.close()
