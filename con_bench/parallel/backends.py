"""``make_backend``: the backend a run's ``--backend`` names, local pool or Ray."""

from __future__ import annotations

from pathlib import Path

from con_bench.parallel.base import BACKENDS
from con_bench.parallel.local import LocalBackend


def make_backend(backend: str, workers: int, address: str | None = None, files: Path | None = None):
    """The backend named ``backend`` ("local" or "ray"). ``workers``: processes of the local pool, or
    the most Ray tasks at once (0: as many as the cluster schedules); ``address``: the Ray cluster;
    ``files``: a folder the jobs read (the agent's), which Ray ships to workers on other machines."""
    if backend == "local":
        if address is not None:
            raise ValueError(f"a Ray address ({address!r}) needs backend 'ray', not 'local'")
        return LocalBackend(workers)
    if backend == "ray":
        from con_bench.parallel.ray_cluster import RayBackend  # Ray is optional: imported when asked for

        return RayBackend(workers, address, files)
    raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
