"""``make_backend``: the backend a run's settings name, local pool or Ray."""

from __future__ import annotations

from pathlib import Path

from con_bench.parallel.base import ParallelFields
from con_bench.parallel.local import LocalBackend


def make_backend(settings: ParallelFields, files: Path | None = None):
    """The backend ``settings.backend`` names, for settings that checked themselves when made
    (``ParallelFields``). ``workers``: processes of the local pool, or the most Ray tasks at once (0: as
    many as the cluster schedules); ``ray_address``: the Ray cluster; ``files``: a folder the jobs read
    (the agent's), which Ray ships to workers on other machines."""
    if settings.backend == "ray":
        from con_bench.parallel.ray_cluster import RayBackend  # Ray is optional: imported when asked for

        return RayBackend(settings.workers, settings.ray_address, files)
    return LocalBackend(settings.workers)
