"""The worker processes of ``evaluate``, ``verify`` and ``generate``: one pool, shared by all three.

``worker_pool(n, ...)`` is a spawn-context ``ProcessPoolExecutor`` that

- gives every worker its share of the cores, ``max(1, cores // n)`` threads: ``OMP_NUM_THREADS``,
  ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``NUMBA_NUM_THREADS`` are set for the workers
  unless the user set them (a spawned child inherits the environment when it starts, and torch,
  numpy and numba read these when they load; a user's ``OMP_NUM_THREADS`` alone also stands for MKL
  and OpenBLAS, which fall back to it). Without it every worker of a torch agent starts as
  many threads as the machine has cores, and n workers oversubscribe the cores n times over;
- ends its workers when the block is left by an exception, ``Stopped`` included: SIGTERM and SIGINT
  raise ``Stopped`` in the parent for the pool's lifetime (``stop_on_signals``), so ``kill PID``,
  a scheduler's SIGTERM or Ctrl-C leave no worker running. A worker whose parent died without
  ending it (SIGKILL) notices within a second and exits.

Workers ignore SIGINT: Ctrl-C reaches the whole foreground process group, and the parent decides.

``LocalBackend`` runs jobs in this pool; ``con_bench.parallel.ray_cluster``'s ``RayBackend`` as Ray
tasks (``--backend ray``); both run the same job functions and differ only in dispatch, and
``con_bench.parallel.backends.make_backend`` picks one.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager

from con_bench.parallel.base import (  # noqa: F401  (Stopped, BackendError, BACKENDS: names callers imported from here)
    BACKENDS,
    FALLING_BACK_TO_OMP,
    THREAD_VARIABLES,
    BackendError,
    Dispatch,
    Stopped,
)

PARENT_CHECK_SECONDS = 0.5


def spawn_context():
    return multiprocessing.get_context("spawn")  # no forked copies of an agent's threads or locks


def available_cores() -> int:
    """Cores this process may run on (a container's or taskset's limit, where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def thread_share(workers: int) -> int:
    return max(1, available_cores() // max(1, workers))


def _stop(signum, frame):
    raise Stopped(signum)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """In the block, SIGTERM and SIGINT raise ``Stopped`` in the main thread (a handler the caller
    installed is left alone); the previous handlers come back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    ours = (signal.SIG_DFL, signal.default_int_handler, _stop)
    previous = {}
    for signum in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(signum) in ours:
            previous[signum] = signal.signal(signum, _stop)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def _signals_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextmanager
def thread_environment(share: int) -> Iterator[list[str]]:
    """The thread-count variables the user left unset, set to ``share`` in the block (the workers
    spawned in it inherit them); yields the names it set."""
    ours = [name for name in THREAD_VARIABLES if not os.environ.get(name)]
    if os.environ.get("OMP_NUM_THREADS"):  # MKL and OpenBLAS fall back to the user's OMP_NUM_THREADS
        ours = [name for name in ours if name not in FALLING_BACK_TO_OMP]
    for name in ours:
        os.environ[name] = str(share)
    try:
        yield ours
    finally:
        for name in ours:
            os.environ.pop(name, None)


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_SECONDS)
        if os.getppid() != parent:  # re-parented: the parent died without ending us
            os._exit(1)


def _start_worker(parent: int, set_torch: bool, initializer: Callable | None, initargs: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()
    if initializer is not None:
        initializer(*initargs)
    torch = sys.modules.get("torch")
    if set_torch and torch is not None:
        # torch read OMP_NUM_THREADS when it loaded; this covers a torch loaded before the variable
        # was set (by a user's sitecustomize, say).
        torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


@contextmanager
def worker_pool(
    workers: int, initializer: Callable | None = None, initargs: tuple = ()
) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes, each with its share of the cores; see the module's
    docstring. Leaving the block normally waits for the work submitted; leaving it by an exception
    ends the workers first (work in flight is lost, work finished is the caller's)."""
    with thread_environment(thread_share(workers)) as ours, stop_on_signals():
        set_torch = "OMP_NUM_THREADS" in ours
        pool = ProcessPoolExecutor(
            workers,
            mp_context=spawn_context(),
            initializer=_start_worker,
            initargs=(os.getpid(), set_torch, initializer, initargs),
        )
        try:
            yield pool
        except BaseException:
            with _signals_ignored():  # a second Ctrl-C must not leave the workers half-ended
                end_workers(pool)
            raise
        pool.shutdown(wait=True)


def end_workers(pool: ProcessPoolExecutor, grace: float = 2.0) -> None:
    """Terminate the pool's processes (SIGTERM, then SIGKILL after ``grace`` seconds) and shut it down."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + grace
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join()
    pool.shutdown(wait=True, cancel_futures=True)


# --- Backends: where the jobs of evaluate, verify and generate run ---------------------------------
#
# A job is one unit of work (a stream, a batched agent's lockstep group, a trajectory) and a job
# function runs it wherever the backend puts it: the same function, with the same initializer, in a
# local pool's process or in a Ray task. Only dispatch differs, and the bytes a job returns do not.


class ProgressCounter:
    """Steps the pool's workers have done, summed across its processes (one shared integer).
    ``report(key, done)`` takes a job's steps so far; the Ray backend's counter has the same face."""

    def __init__(self):
        self._value = spawn_context().Value("q", 0)
        self._last: dict = {}  # per process: what each of its jobs reported last

    def report(self, key, done: int) -> None:
        delta, self._last[key] = done - self._last.get(key, 0), done
        with self._value.get_lock():
            self._value.value += delta

    def total(self) -> int:
        with self._value.get_lock():
            return self._value.value

    def close(self) -> None:
        pass


class _PoolDispatch(Dispatch):
    def __init__(self, pool: ProcessPoolExecutor, fn: Callable, jobs: list):
        self._futures = {pool.submit(fn, job) for job in jobs}

    @property
    def pending(self) -> int:
        return len(self._futures)

    def done(self, timeout: float | None = None) -> list:
        finished, self._futures = wait(self._futures, timeout=timeout, return_when=FIRST_COMPLETED)
        return [future.result() for future in finished]

    def cancel(self) -> None:
        for future in self._futures:
            future.cancel()
        self._futures = {f for f in self._futures if not f.cancelled()}  # running ones still finish


class LocalBackend:
    """Today's pool: ``workers`` spawned processes on this machine (``worker_pool``)."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = workers

    def progress_counter(self) -> ProgressCounter:
        return ProgressCounter()

    @contextmanager
    def dispatch(
        self, fn: Callable, jobs: list, initializer: Callable | None = None, initargs: tuple = ()
    ) -> Iterator[Dispatch]:
        """Run ``fn(job)`` for every job; yields the ``Dispatch``."""
        with worker_pool(min(self.workers, len(jobs)), initializer, initargs) as pool:
            yield _PoolDispatch(pool, fn, jobs)
