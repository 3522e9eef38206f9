"""Forced forgetting: wipe an agent's memory on a schedule, to measure how far back it remembers.

``con-bench evaluate --forget-every N`` wipes every stream's memory at stream steps N, 2N, ...;
``--forget-at-task-start`` at the start of every task but the first. An agent that gets no worse
when wiped every N steps uses nothing older than N steps; the N at which steps to goal and SPL
reach their unwiped values is its memory horizon (``benchmarks/memory_horizon.py`` sweeps N).

The wipe happens before the agent acts on that step's observation, through the agent's optional
``forget(streams)`` method: ``streams`` lists the indices, within the batch of an ``act_batch`` agent
(``[0]`` for a single-stream agent), of the streams whose memory goes back to the state a fresh
stream starts from, while the agent's random draws carry on. A single-stream agent without
``forget`` is ``reset()`` instead (with the same seed, so its random draws restart); a batched agent
must define ``forget``. Such runs are analyses: their results file records the schedule
(``agent.forget``), is not on the official protocol and cannot be submitted.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from con_bench.errors import InvalidInput


@dataclass(frozen=True)
class ForgetSchedule:
    every: int | None = None  # wipe at stream steps every, 2 * every, ...
    at_task_start: bool = False  # wipe when a task starts (not at the stream's start: nothing to wipe)

    def __post_init__(self):
        if self.every is not None and (not isinstance(self.every, int) or self.every < 1):
            raise InvalidInput(f"forget every must be a whole number of steps >= 1, got {self.every!r}")

    @property
    def active(self) -> bool:
        return self.every is not None or self.at_task_start

    def due(self, stream_step: int, task_step: int) -> bool:
        """Whether the memory is wiped before acting at this step."""
        if stream_step <= 0:
            return False
        periodic = self.every is not None and stream_step % self.every == 0
        return periodic or (self.at_task_start and task_step == 0)

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        parts = ([f"every {self.every} steps"] if self.every is not None else []) + (
            ["at task starts"] if self.at_task_start else []
        )
        return "memory wiped " + " and ".join(parts) if parts else "memory kept"


def streams_due(schedule: ForgetSchedule, infos: list[dict]) -> list[int]:
    """Indices of the streams (by their info dicts) whose memory is wiped now."""
    return [b for b, info in enumerate(infos) if schedule.due(int(info["stream_step"]), int(info["task_step"]))]


__all__ = ["ForgetSchedule", "streams_due"]
