"""Stepping CON streams, the loop every command shares (evaluation, dataset generation, RL's vector env,
the memory analyses), the task record it emits, and videos of a stream."""

from con_bench.streams.runner import TaskRecord, TaskRecorder, run_stream, run_streams

__all__ = ["TaskRecord", "TaskRecorder", "run_stream", "run_streams"]
