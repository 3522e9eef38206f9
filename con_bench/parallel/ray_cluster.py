"""The Ray backend of ``evaluate``, ``verify`` and ``generate`` (``--backend ray``): every job (a stream,
a batched agent's lockstep group, a trajectory) is one Ray task asking for one CPU, running the same
job function and initializer as the local pool (``con_bench.parallel.local``). Imported only for that backend.

- The cluster: ``address`` (``--ray-address``), else ``RAY_ADDRESS``, else a new local cluster on this
  machine. A Ray already initialised in this process (``ray.init`` by the caller) is used as it is.
- Outputs: a task returns its result to the driver, which writes the journal, results and shards as the
  local pool's parent does; workers need no shared filesystem, and resuming is the same.
- Files: the folder a job reads (the agent file's, with its checkpoints) travels as the Ray job's
  ``working_dir`` when this process starts or joins the cluster (Ray ships local folders per job, not per
  task); a worker that sees the driver's own path (same machine, shared filesystem) reads it there.
- Faults: a task whose worker process dies is run again from its start (``MAX_RETRIES``); its result
  reaches the driver once. An exception raised by a job (an agent's error is a result, not one) is not retried.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import con_bench
from con_bench.errors import missing_package
from con_bench.parallel.base import THREAD_VARIABLES, BackendError, Dispatch, Stopped, set_location

TASK_CPUS = 1  # each task's CPU request, and so its thread count
MAX_RETRIES = 3  # runs of a task after its worker died
POLL_SECONDS = 0.25  # the longest wait for tasks before looking at the signals caught
LOST = ("WorkerCrashedError", "NodeDiedError")  # a worker or its machine gone (as this Ray names them)


def _ray():
    try:
        import ray
    except ModuleNotFoundError as error:
        raise missing_package("--backend ray", "Ray on this machine", "ray", error) from None
    return ray


_shipped = {"folder": None}  # the working_dir this process's Ray job ships, if it started the job


def connect(address: str | None = None, files: Path | None = None):
    """Ray, initialised: the caller's, or the cluster at ``address`` / ``RAY_ADDRESS``, or a new local
    one, with ``files`` (a folder) as the job's working directory on every worker."""
    ray = _ray()
    if ray.is_initialized():
        return ray
    target = address or os.environ.get("RAY_ADDRESS") or "local"
    runtime_env = {} if files is None else {"working_dir": str(files)}
    main = threading.current_thread() is threading.main_thread()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)} if main else {}
    try:
        ray.init(address=target, include_dashboard=False, runtime_env=runtime_env)
    except ConnectionError as error:
        raise BackendError(f"cannot reach the Ray cluster at {target!r}: {error}") from None
    finally:
        # ray.init makes SIGTERM exit at once; the command's own handling (Stopped: keep what finished,
        # say so, exit 128 + 15) comes back, and Ray's atexit hook still ends the cluster it started.
        for signum, handler in handlers.items():
            if handler is not None:
                signal.signal(signum, handler)
    _shipped["folder"] = None if files is None else str(files)
    return ray


class RayProgress:
    """The steps done by running tasks, kept by a small actor: each job reports its own count, so a
    task run again after its worker died starts its count from zero instead of adding to it."""

    def __init__(self, ray):
        counter = ray.remote(num_cpus=0)(_Counter)
        self._ray, self._actor = ray, counter.remote()

    def report(self, key, done: int) -> None:
        self._actor.report.remote(key, done)  # fire and forget: progress must not slow the stream

    def total(self) -> int:
        return self._ray.get(self._actor.total.remote())

    def close(self) -> None:
        self._ray.kill(self._actor)


class _Counter:
    def __init__(self):
        self.done: dict = {}

    def report(self, key, done: int) -> None:
        self.done[key] = done

    def total(self) -> int:
        return sum(self.done.values())


_initialized = {"key": None}


def _run_job(fn: Callable, initializer: Callable | None, initargs: tuple, key: str, files, version: str, job):
    """A Ray task: the job function, after the dispatch's initializer (once per worker process and dispatch)."""
    if con_bench.__version__ != version:
        raise BackendError(
            f"con-bench {con_bench.__version__} on Ray node {_node()}, {version} on the driver: install the "
            "same con-bench on every node (results must be the same bytes)"
        )
    set_location(f" on Ray node {_node()}")
    if initializer is not None and _initialized["key"] != key:
        initializer(*[_here(arg, files) for arg in initargs])
        _initialized["key"] = key
    return fn(job)


def _here(arg, files: str | None):
    """A path of the driver's shipped folder, as this worker sees it: the driver's own path where it
    is readable here, else the copy in the task's working directory."""
    if files is None or not isinstance(arg, Path) or arg.exists():
        return arg
    try:
        return Path.cwd() / arg.relative_to(files)
    except ValueError:  # not under the shipped folder
        return arg


def _node() -> str:
    try:
        return _ray().util.get_node_ip_address()
    except Exception:  # noqa: BLE001 - only for a message
        return socket.gethostname()


@contextmanager
def _caught(signals: list[int]) -> Iterator[None]:
    """SIGTERM and SIGINT noted in ``signals`` in the block, for ``done`` to raise ``Stopped``: raised from
    the handler, Ray's wait (in C) would turn it into a bare KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {
        s: signal.signal(s, lambda signum, frame: signals.append(signum)) for s in (signal.SIGTERM, signal.SIGINT)
    }
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


class _RayDispatch(Dispatch):
    def __init__(self, ray, task, jobs: list, limit: int, args: tuple):
        self._ray, self._task, self._args = ray, task, args
        self.signals: list[int] = []  # SIGTERM / SIGINT caught while waiting
        self._waiting = list(jobs)
        self._running: dict = {}  # object ref -> job
        self._limit = limit or len(jobs)
        self._fill()

    def _fill(self) -> None:
        while self._waiting and len(self._running) < self._limit:
            job = self._waiting.pop(0)
            self._running[self._task.remote(*self._args, job)] = job

    @property
    def pending(self) -> int:
        return len(self._running) + len(self._waiting)

    def done(self, timeout: float | None = None) -> list:
        ray = self._ray
        self._fill()  # here, not after the last results: the caller may cancel on seeing them
        if not self._running:
            return []
        waited = 0.0
        while True:  # in short waits: a signal caught meanwhile is raised here, between two of them
            step = POLL_SECONDS if timeout is None else min(POLL_SECONDS, timeout - waited)
            ready, _ = ray.wait(list(self._running), num_returns=len(self._running), timeout=max(0.0, step))
            if self.signals:
                raise Stopped(self.signals[0])
            waited += step
            if ready or (timeout is not None and waited >= timeout):
                break
        results = []
        for ref in ready:
            job = self._running.pop(ref)
            try:
                results.append(ray.get(ref))
            except ray.exceptions.TaskCancelledError:
                continue
            except ray.exceptions.RayError as error:
                raise _explain(ray, error, job) from None
        return results

    def cancel(self) -> None:
        self._waiting.clear()
        for ref in self._running:
            self._ray.cancel(ref)

    def end(self) -> None:
        """Stop every task (the run was stopped or failed): none keeps a worker busy."""
        self._waiting.clear()
        for ref in self._running:
            self._ray.cancel(ref, force=True)
        self._running.clear()


def _explain(ray, error, job) -> BackendError:
    """A Ray failure as one clear line: the job, and what went wrong where."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, BackendError):
        return cause
    lost = tuple(getattr(ray.exceptions, name) for name in LOST if hasattr(ray.exceptions, name))
    if isinstance(error, lost):
        return BackendError(f"the Ray worker running job {_label(job)} died {MAX_RETRIES + 1} times: {error}")
    missing = cause if isinstance(cause, ModuleNotFoundError) else None
    text = str(error)
    if missing is None and "No module named" in text:
        name = text.split("No module named", 1)[1].split()[0].strip("'\"")
        missing = ModuleNotFoundError(f"No module named {name!r}", name=name)
    if missing is not None:
        return BackendError(
            f"a Ray worker lacks the package {missing.name!r} ({missing}) running job {_label(job)}: install it "
            "on every node (pip install 'con-bench[ray]' and what the agent imports, in the driver's versions)"
        )
    return BackendError(f"Ray task for job {_label(job)} failed: {type(cause or error).__name__}: {cause or error}")


def _label(job) -> str:
    if isinstance(job, tuple) and len(job) == 3:  # generate's (settings, index, seed)
        return f"trajectory {job[1]} (seed {job[2]})"
    return f"env seeds {job}" if isinstance(job, list) else repr(job)


class RayBackend:
    """Jobs as Ray tasks; ``workers``: the most tasks at once (0: all, the cluster's CPUs decide)."""

    name = "ray"

    def __init__(self, workers: int, address: str | None = None, files: Path | None = None):
        self.workers, self.address = workers, address
        self.files = None if files is None else Path(files).resolve()
        self.ray = connect(address, self.files)

    def progress_counter(self) -> RayProgress:
        return RayProgress(self.ray)

    @staticmethod
    def _env_vars() -> dict:
        # Each task gets its CPU request's threads, as a pool worker gets its share; a user's own
        # settings travel along (workers on other machines do not inherit them).
        names = THREAD_VARIABLES
        env = {name: os.environ[name] for name in names if os.environ.get(name)}
        env.update({name: str(TASK_CPUS) for name in THREAD_VARIABLES if name not in env})
        return env

    @contextmanager
    def dispatch(
        self, fn: Callable, jobs: list, initializer: Callable | None = None, initargs: tuple = ()
    ) -> Iterator[Dispatch]:
        """Run ``fn(job)`` for every job as a Ray task (see the module's docstring)."""
        ray = self.ray
        task = ray.remote(_run_job).options(
            num_cpus=TASK_CPUS,
            max_retries=MAX_RETRIES,
            retry_exceptions=False,
            runtime_env={"env_vars": self._env_vars()},
        )
        shared = ray.put(tuple(initargs))
        # Paths under the shipped folder are rewritten on workers that do not see the driver's.
        shipped = _shipped["folder"] if self.files is not None and str(self.files) == _shipped["folder"] else None
        args = (fn, initializer, shared, uuid.uuid4().hex, shipped, con_bench.__version__)
        dispatch = _RayDispatch(ray, task, jobs, self.workers, args)
        try:
            with _caught(dispatch.signals):
                yield dispatch
        except BaseException:
            dispatch.end()
            raise
