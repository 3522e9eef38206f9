"""What every backend shares: the types a job's caller sees (``Stopped``, ``BackendError``,
``Dispatch``), the settings field group of every command that spreads jobs (``ParallelFields``), the
backend names, the thread-count variables a worker gets its share of, and where the
current job runs (for messages). The backends (``local``, ``ray_cluster``) import this module and not
each other; ``backends.make_backend`` picks one."""

from __future__ import annotations

import signal
from dataclasses import dataclass

from con_bench.errors import ConBenchError, InvalidInput

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
FALLING_BACK_TO_OMP = ("MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")  # each reads OMP_NUM_THREADS when unset
BACKENDS = ("local", "ray")


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGINT stopped the run. A KeyboardInterrupt, so that no ``except Exception`` on the
    way (an agent's guard, say) mistakes it for a failure."""

    def __init__(self, signum: int):
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        super().__init__(f"stopped by {self.signal_name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # what a shell reports for a process ended by that signal


@dataclass(frozen=True, kw_only=True)
class ParallelFields:
    """Where a command's jobs run, the fields every settings class that spreads jobs takes (keywords):
    ``backend`` "local" (this machine's process pool, ``workers`` processes) or "ray" (one Ray task per
    job, on the cluster at ``ray_address`` / RAY_ADDRESS, else a new local one; ``workers`` then caps the
    tasks at once, 0: no cap). See docs/cluster.md. A subclass's ``__post_init__`` calls this one."""

    workers: int = 1
    backend: str = "local"
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise InvalidInput(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.ray_address is not None and self.backend != "ray":
            raise InvalidInput(f"a Ray address ({self.ray_address!r}) needs backend 'ray', not {self.backend!r}")
        least = 0 if self.backend == "ray" else 1
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < least:
            on_ray = " on Ray (0: no cap on the tasks at once)" if least == 0 else ""
            raise InvalidInput(f"workers must be a whole number >= {least}{on_ray}, got {self.workers!r}")


class BackendError(ConBenchError, RuntimeError):
    """The backend could not run a job (a worker lost past its retries, a cluster that cannot be
    reached, a package missing on a worker); the message names what and where."""


class Dispatch:
    """Jobs handed to a backend: ``done(timeout)`` returns the results of jobs that finished since the
    last call (a job function's exception is raised here), ``cancel()`` drops the jobs not started."""

    pending: int

    def done(self, timeout: float | None = None) -> list:
        raise NotImplementedError

    def cancel(self) -> None:
        raise NotImplementedError


_location = {"where": ""}


def location() -> str:
    """Where this job runs, for error messages: "" here or in the local pool, " on Ray node <ip>" in a Ray task."""
    return _location["where"]


def set_location(where: str) -> None:
    """Set by a backend's job wrapper on the process that runs the job."""
    _location["where"] = where
