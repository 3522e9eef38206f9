"""``con-bench evaluate``: run an agent file through the CON protocol and score it.

Streams (one per env seed) run in this process or in ``workers`` spawned processes; each finished
stream is appended to the run's journal at once, so a killed run resumes where it stopped and a
failing agent keeps what it finished. Results do not depend on the number of workers: every
stream starts from its own seed and is reported in seed order.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import con_bench
from con_bench.agent import (
    AgentError,
    AgentSpec,
    LoadedAgent,
    describe_failure,
    load_agent,
    wrap_agent,
)
from con_bench.envs.splits import OFFICIAL, Protocol
from con_bench.envs.task_stream import public_info
from con_bench.errors import ConBenchError, InvalidInput
from con_bench.evaluation.cpu_kernels import IN_THIS_PROCESS, platform_description
from con_bench.evaluation.forgetting import ForgetSchedule, streams_due
from con_bench.evaluation.isolation import AgentRaised, Isolation, load_isolated_agent
from con_bench.evaluation.results import (
    RESULTS_FORMAT,
    RESULTS_FORMAT_VERSION,
    Journal,
    ResultsError,
)
from con_bench.evaluation.scoring import DEFAULT_CONTEXT_BIN, score
from con_bench.files import claim_output_folder, holding_output_folder, write_json_atomic
from con_bench.parallel.backends import make_backend
from con_bench.parallel.base import BackendError, ParallelFields, location
from con_bench.streams.runner import run_streams

DEFAULT_STEP_TIME_LIMIT = 10.0  # seconds per act() / act_batch() call
PROGRESS_EVERY = 50  # steps between progress reports from worker processes
DEFAULT_BATCH_SIZE = 16  # streams per act_batch call when the results file or user names none


class EvaluationError(ConBenchError, RuntimeError):
    """The run could not finish; results so far are in the output folder."""

    exit_code = 1  # the run failed, as a failed verification does; bad input is 2


@dataclass(frozen=True)
class EvalSettings(ParallelFields):
    """One evaluation run; checked when made. ``workers``, ``backend`` and ``ray_address`` (keywords)
    say where its streams run (``ParallelFields``; one Ray task per stream or lockstep group)."""

    agent_path: Path
    protocol: Protocol
    out_dir: Path
    step_time_limit: float | None = DEFAULT_STEP_TIME_LIMIT
    context_bin: int = DEFAULT_CONTEXT_BIN
    batch_size: int = DEFAULT_BATCH_SIZE  # streams per act_batch call, for agents that have one
    # Scenes to run in place of the protocol's own seeds (verification: re-runs, hidden scenes). The
    # agent's spec still names the protocol, so it cannot tell these scenes from the public ones.
    scene_seeds: tuple[int, ...] | None = None
    video_streams: int = 0  # the first K streams are also written as videos (out_dir/videos/<seed>.mp4)
    # The Python API's agent object, run in place of agent_path's make_agent(spec) and in this process
    # only (workers cannot rebuild it); agent_path is then the file defining its class.
    agent_object: Any = None
    # Forced forgetting (con_bench.evaluation.forgetting): an analysis of the agent's memory horizon, not an entry.
    forget: ForgetSchedule | None = None
    # Run the agent file in a confined process of its own (con_bench.evaluation.isolation); None: in
    # the evaluator's process. verify always isolates.
    isolation: Isolation | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        on_ray = self.backend == "ray"
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise InvalidInput(f"batch_size must be >= 1, got {self.batch_size!r}")
        if self.video_streams < 0:
            raise InvalidInput(f"video_streams must be >= 0, got {self.video_streams}")
        if self.step_time_limit is not None and not self.step_time_limit > 0:
            raise InvalidInput(f"step_time_limit must be > 0 seconds or None (no limit), got {self.step_time_limit}")
        if self.agent_object is not None and (self.workers != 1 or on_ray):
            raise InvalidInput(
                f"an agent object runs in this process only: workers must be 1, got {self.workers} "
                f"with backend {self.backend!r} (pass an agent file to spread streams over worker processes)"
            )
        if on_ray and self.video_streams:
            raise InvalidInput("video_streams needs the local backend: a Ray worker writes videos on its own node")


class AgentFailure(ConBenchError):
    """The agent raised, hung or returned a bad action; the message names the file, stream and step."""


class _AgentTimeout(Exception):
    pass


@contextmanager
def _time_limit(seconds: float | None):
    """Raise _AgentTimeout in the block after ``seconds`` (SIGALRM: main thread only, and only
    where the agent returns to Python; a hang inside one C call is caught when it returns)."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise _AgentTimeout

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def make_eval_env(env_id: str, protocol: Protocol, privileged: bool, num_envs: int | None = None):
    settings = dict(max_steps=protocol.steps, task_max_steps=protocol.task_max_steps, privileged=privileged)
    if num_envs is None:
        return gym.make(env_id, **settings)
    # Envs without a native batched form (ConRoom: one pybullet world each) step one by one.
    native = gym.spec(env_id).vector_entry_point is not None
    mode = "vector_entry_point" if native else "sync"
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **settings)


def agent_spec(env_id: str, protocol: Protocol) -> AgentSpec:
    env = make_eval_env(env_id, protocol, privileged=False)
    spec = AgentSpec(
        env_id=env_id,
        observation_space=env.observation_space,
        action_space=env.action_space,
        action_names=tuple(env.unwrapped.action_names),
        protocol=protocol,
    )
    env.close()
    return spec


def _failure(loaded: LoadedAgent, seeds: int | list[int], step: int, what: str) -> AgentFailure:
    where = f"env seed {seeds}" if isinstance(seeds, int) else f"env seeds {seeds[0]}-{seeds[-1]} (batched)"
    return AgentFailure(f"agent {loaded.label} failed on {where} at stream step {step}: {what}")


def _describe(error: BaseException, loaded: LoadedAgent) -> str:
    if isinstance(error, _AgentTimeout):
        return "exceeded the per-step time limit"
    if isinstance(error, AgentRaised):  # described by the agent's process, in the same words
        return str(error)
    return describe_failure(error, loaded.path)


def _call_agent(loaded: LoadedAgent, seed: int | list[int], step: int, limit: float | None, call: Callable):
    try:
        with _time_limit(limit):
            return call()
    except _AgentTimeout as error:
        raise _failure(loaded, seed, step, f"exceeded the per-step time limit of {limit:g} s") from error
    except Exception as error:  # noqa: BLE001 - every agent failure is reported the same way
        raise _failure(loaded, seed, step, _describe(error, loaded)) from error


class GuardedAgent:
    """The evaluator's ``act`` for ``runner.run_streams``: the agent sees public info only, and a
    raise, a hang past the time limit or an invalid action stops the run with a message naming the
    agent file, the stream(s) and the step. With a ``forget`` schedule, the streams due are wiped
    (``forget(streams)``, see con_bench.evaluation.forgetting) before the agent acts."""

    def __init__(
        self,
        loaded: LoadedAgent,
        seeds: list[int],
        limit: float | None,
        action_space: gym.Space,
        forget: ForgetSchedule | None = None,
    ):
        self.loaded, self.limit, self.action_space = loaded, limit, action_space
        self.seeds = list(seeds)
        self.where = seeds[0] if len(seeds) == 1 and not loaded.batched else self.seeds
        self.forget = forget  # AgentRunner passes None for a schedule that wipes nothing

    def _wipe(self, step: int, infos: list[dict]) -> None:
        due = streams_due(self.forget, infos)
        if not due:
            return
        loaded = self.loaded
        if callable(getattr(loaded.agent, "forget", None)):
            _call_agent(loaded, self.where, step, self.limit, lambda: loaded.agent.forget(due))
        else:  # a single-stream agent without forget(): start its stream afresh (check_forgettable)
            _call_agent(loaded, self.where, step, self.limit, lambda: loaded.reset(self.seeds))

    def start(self) -> None:
        """Start the agent's stream(s), under the same guard as its steps."""
        _call_agent(self.loaded, self.where, 0, self.limit, lambda: self.loaded.reset(self.seeds))

    def __call__(self, step: int, observations: dict, infos):
        loaded, privileged = self.loaded, self.loaded.privileged
        if self.forget is not None:
            self._wipe(step, infos if loaded.batched else [infos])
        if not loaded.batched:
            public = public_info(infos, privileged)
            action = _call_agent(loaded, self.where, step, self.limit, lambda: loaded.agent.act(observations, public))
            if not self.action_space.contains(action):
                raise _failure(
                    loaded, self.where, step, f"returned invalid action {action!r} (action space {self.action_space})"
                )
            return action
        public = [public_info(info, privileged) for info in infos]
        actions = _call_agent(
            loaded, self.where, step, self.limit, lambda: loaded.agent.act_batch(observations, public)
        )
        actions = np.asarray(actions)
        if actions.shape != (len(infos),) or not all(self.action_space.contains(a) for a in actions):
            raise _failure(
                loaded,
                self.where,
                step,
                f"act_batch returned invalid actions {actions!r} (each in {self.action_space})",
            )
        return actions


class AgentRunner:
    """Runs groups of streams for one loaded agent (in this process or in a worker)."""

    def __init__(
        self,
        agent_path: Path,
        env_id: str,
        protocol: Protocol,
        limit: float | None,
        videos: dict[int, Path] | None = None,
        agent_object: Any = None,
        forget: ForgetSchedule | None = None,
        isolation: Isolation | None = None,
    ):
        self.spec = agent_spec(env_id, protocol)
        self.isolated = isolation is not None and agent_object is None
        if self.isolated:
            self.loaded = load_isolated_agent(agent_path, self.spec, limit, isolation)
            limit = None  # the agent's process keeps the time limit: it is killed when it is exceeded
        elif agent_object is None:
            self.loaded = load_agent(agent_path, self.spec)
        else:
            kind = type(agent_object).__name__
            self.loaded = wrap_agent(agent_object, Path(agent_path), None, f"agent object {kind}", kind)
        self.forget = forget if forget is not None and forget.active else None
        if self.forget is not None:
            try:
                check_forgettable(self.loaded)
            except NotForgettable:
                if self.isolated:
                    self.loaded.agent.close()
                raise
        self.env_id, self.protocol, self.limit = env_id, protocol, limit
        self.videos = videos or {}  # env seed -> video file, for the streams to film
        self._env = None

    def run(self, seeds: list[int], progress: Callable[[int], None]) -> dict[int, list[dict]]:
        """Streams of ``seeds``: together through the env's vector form for a batched agent (B streams
        in lockstep), else one after another."""
        if self.loaded.batched:
            env = make_eval_env(self.env_id, self.protocol, self.loaded.privileged, num_envs=len(seeds))
            groups = [seeds]
        else:
            if self._env is None:
                self._env = make_eval_env(self.env_id, self.protocol, self.loaded.privileged)
            env, groups = self._env, [[s] for s in seeds]
        done = {}
        for group in groups:
            space = env.single_action_space if self.loaded.batched else env.action_space
            act = GuardedAgent(self.loaded, group, self.limit, space, self.forget)
            videos = self._videos(env, group)
            try:
                act.start()
                streams = run_streams(env, group, act, self.protocol.steps, self._on_step(progress, group, videos))
            finally:
                for video in videos.values():
                    video.close()  # also after a failure: the video of the steps so far
            done.update({seed: [r.to_dict() for r in records] for seed, records in zip(group, streams)})
        if self.loaded.batched:
            env.close()
        return done

    def close(self) -> None:
        """End the agent's process, if it has one; the env of single streams."""
        if self.isolated:
            self.loaded.agent.close()
        if self._env is not None:
            self._env.close()
            self._env = None

    def _videos(self, env, group: list[int]) -> dict:
        """A recorder for each stream of ``group`` that is to be filmed, by its index in the group."""
        if not set(self.videos).intersection(group):
            return {}
        from con_bench.streams.video import StreamVideo

        return {b: StreamVideo(self.videos[seed], env, b) for b, seed in enumerate(group) if seed in self.videos}

    @staticmethod
    def _on_step(progress: Callable[[int], None], group: list[int], videos: dict):
        if not videos:
            return lambda *_: progress(len(group))

        def on_step(step, actions, observations, infos) -> None:
            for b, video in videos.items():
                if isinstance(infos, list):  # a vector env's streams
                    video.step({k: v[b] for k, v in observations.items()}, infos[b])
                else:
                    video.step(observations, infos)
            progress(len(group))

        return on_step


class NotForgettable(AgentError):
    """A batched agent without forget(streams): its memory cannot be wiped stream by stream."""


def check_forgettable(loaded: LoadedAgent) -> None:
    """A batched agent can only be wiped stream by stream, through its own forget(streams)."""
    if loaded.batched and not callable(getattr(loaded.agent, "forget", None)):
        raise NotForgettable(
            f"agent {loaded.label} has act_batch but no forget(streams) method, so its memory cannot be wiped "
            "stream by stream (see con_bench.evaluation.forgetting); define forget, "
            "or drop --forget-every/--forget-at-task-start"
        )


_worker: dict = {}


def _init_worker(
    agent_path: Path, env_id: str, protocol: Protocol, limit: float | None, videos, counter, forget=None, isolation=None
) -> None:
    # Signals, thread counts and the parent watch are con_bench.parallel.local's (the pool's initializer).
    _worker.clear()  # a Ray worker process serves one run after another
    _worker["counter"] = counter
    try:
        _worker["runner"] = AgentRunner(agent_path, env_id, protocol, limit, videos, forget=forget, isolation=isolation)
    except AgentError as error:
        _worker["error"] = f"{error}{location()}"


def _run_in_worker(seeds: list[int]) -> tuple[dict[int, list[dict]], str | None]:
    if "error" in _worker:
        return {}, _worker["error"]
    counter, pending, done = _worker["counter"], [0], [0]

    def progress(n: int) -> None:
        pending[0] += n
        if pending[0] >= PROGRESS_EVERY:
            done[0] += pending[0]
            pending[0] = 0
            counter.report(seeds[0], done[0])

    try:
        return _worker["runner"].run(seeds, progress), None
    except AgentFailure as failure:
        return {}, str(failure)


def batch_groups(seeds: list[int], batch_size: int) -> list[list[int]]:
    """A batched agent's lockstep groups: ``batch_size`` streams at a time, cut from the run's full seed
    list in order, so a stream's group never depends on --workers, on resuming, or on which streams a
    verification re-runs (``verify`` takes whole groups from here)."""
    return [seeds[i : i + batch_size] for i in range(0, len(seeds), batch_size)]


def _jobs(seeds: list[int], finished: dict, batched: bool, batch_size: int) -> list[list[int]]:
    """Units of work: single streams, or a batched agent's groups with a stream still to run."""
    if not batched:
        return [[s] for s in seeds if s not in finished]
    return [g for g in batch_groups(seeds, batch_size) if any(s not in finished for s in g)]


def _header(
    loaded: LoadedAgent, env_id: str, protocol: Protocol, batch_size: int, forget: ForgetSchedule | None = None
) -> dict:
    header = {
        "batch_size": batch_size if loaded.batched else None,
        "format_version": RESULTS_FORMAT_VERSION,
        "agent_sha256": loaded.sha256,
        "agent_name": loaded.name,
        "privileged": loaded.privileged,
        "env_id": env_id,
        "protocol": protocol.to_dict(),
    }
    if forget is not None:
        header["forget"] = forget.to_dict()
    return header


@holding_output_folder(lambda settings, *args, **kwargs: settings.out_dir)
def evaluate(settings: EvalSettings, show_progress: bool = True) -> dict:
    """Run (or resume) an evaluation; write journal.jsonl, results.json and plots under out_dir and
    return the results. Raises EvaluationError, after writing partial results, if the agent fails."""
    protocol, out_dir = settings.protocol, Path(settings.out_dir)
    env_id = protocol.env_id
    seeds = protocol.seeds() if settings.scene_seeds is None else [int(s) for s in settings.scene_seeds]
    videos = {seed: out_dir / "videos" / f"{seed}.mp4" for seed in seeds[: settings.video_streams]}
    local = AgentRunner(
        Path(settings.agent_path),
        env_id,
        protocol,
        settings.step_time_limit,
        videos,
        settings.agent_object,
        settings.forget,
        settings.isolation,
    )
    try:
        return _evaluate_with(settings, local, seeds, videos, show_progress)
    finally:
        local.close()


def _evaluate_with(settings: EvalSettings, local: AgentRunner, seeds: list[int], videos: dict, show_progress: bool):
    from con_bench.evaluation.plots import plot_runs
    from con_bench.progress import progress_bar

    protocol, out_dir = settings.protocol, Path(settings.out_dir)
    env_id, on_ray = protocol.env_id, settings.backend == "ray"
    loaded, forget = local.loaded, local.forget

    journal = Journal(out_dir / "journal.jsonl")
    header, finished = journal.read()
    if header is not None and loaded.sha256 is None:
        raise ResultsError(
            f"{journal.path} holds a run, and an agent object cannot resume one (no file identifies it): "
            "use a fresh out_dir"
        )
    wanted = _header(loaded, env_id, protocol, settings.batch_size, forget)
    if header is None:
        journal.start(wanted)
    else:
        # A run without forgetting has no "forget" field: it must not resume one that had it.
        claim_output_folder(journal.path, header, {"forget": None, **wanted}, "a run", ("agent_name",), ResultsError)
    finished = {s: t for s, t in finished.items() if s in seeds}
    jobs = _jobs(seeds, finished, loaded.batched, settings.batch_size)
    error: str | None = None
    started = time.perf_counter()

    bar = progress_bar(
        total=len(seeds) * protocol.steps,
        initial=len(finished) * protocol.steps,
        unit="step",
        desc=f"{loaded.name} on {env_id}",
        disable=not show_progress,
        smoothing=0.05,
    )
    bar.set_postfix(streams=f"{len(finished)}/{len(seeds)}")

    def record(done: dict[int, list[dict]]) -> None:
        for seed, tasks in done.items():
            journal.add_stream(seed, tasks)
            finished[seed] = tasks
        bar.set_postfix(streams=f"{len(finished)}/{len(seeds)}")

    try:
        if not on_ray and (len(jobs) == 1 or (jobs and settings.workers == 1)):
            for job in jobs:
                try:
                    record(local.run(job, bar.update))
                except AgentFailure as failure:
                    error = str(failure)
                    break
        elif jobs:
            try:
                error = _run_pool(settings, protocol, jobs, bar, record, videos)
            except BackendError as failure:  # the streams finished so far are kept, as for an agent's error
                error = str(failure)
    finally:
        bar.n = len(finished) * protocol.steps
        bar.close()

    agent = agent_record(loaded, settings.batch_size)
    if forget is not None:
        # how the memory was wiped: the agent's forget(streams), else (single-stream agents) reset()
        wiped_by = "forget" if callable(getattr(local.loaded.agent, "forget", None)) else "reset"
        agent["forget"] = {**forget.to_dict(), "wiped_by": wiped_by}
    results = build_results(agent, env_id, protocol, seeds, finished, error, settings.context_bin)
    results["run"] = {
        "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_seconds": round(time.perf_counter() - started, 3),
        "workers": settings.workers,
        "platform": platform_description(local.loaded.agent.torch_version if local.isolated else IN_THIS_PROCESS),
        "isolation": local.loaded.agent.level if local.isolated else "in-process",
    }
    if on_ray:
        results["run"]["backend"] = "ray"
    write_json_atomic(out_dir / "results.json", results)
    plot_runs([results], out_dir)
    if error is not None:
        raise EvaluationError(f"{error}\n{len(finished)} of {len(seeds)} streams finished; they are kept in {out_dir}")
    return results


def _run_pool(settings, protocol, jobs, bar, record, videos) -> str | None:
    """Run ``jobs`` on the settings' backend (con_bench.parallel.local: the local pool gives each worker a
    share of the cores and ends them on SIGTERM or Ctrl-C, which raise ``Stopped`` here once the
    streams that finished are recorded; con_bench.parallel.ray_cluster: Ray tasks, the same job functions)."""
    agent_path = Path(settings.agent_path).resolve()
    backend = make_backend(settings, files=agent_path.parent)
    counter = backend.progress_counter()
    error = None
    initargs = (
        *(agent_path, protocol.env_id, protocol, settings.step_time_limit, videos, counter),
        *(settings.forget, settings.isolation),
    )
    try:
        with backend.dispatch(_run_in_worker, jobs, _init_worker, initargs) as running:
            reported = bar.n
            while running.pending:
                for streams, failure in running.done(timeout=0.25):
                    record(streams)
                    if failure and error is None:
                        error = failure
                        running.cancel()
                # A stream run again after its worker died reports from zero: the bar never goes back.
                bar.update(max(0, min(bar.total, reported + counter.total()) - bar.n))
    finally:
        counter.close()
    return error


def agent_record(loaded: LoadedAgent, batch_size: int) -> dict:
    """The results file's ``agent`` section for an agent file (an agent object: no file, no hash)."""
    return {
        "name": loaded.name,
        "file": None if loaded.sha256 is None else loaded.path.name,
        "sha256": loaded.sha256,
        "privileged": loaded.privileged,
        "batched": loaded.batched,
        "batch_size": batch_size if loaded.batched else None,
    }


def build_results(
    agent: dict,
    env_id: str,
    protocol: Protocol,
    seeds: list[int],
    finished: dict[int, list[dict]],
    error: str | None,
    context_bin: int = DEFAULT_CONTEXT_BIN,
) -> dict:
    """A results file (less its ``run`` section) from the task records of the streams ``finished``."""
    scored_seeds = [s for s in seeds if s in finished]
    tasks = [task for s in scored_seeds for task in finished[s]]
    scores = score(tasks, scored_seeds, protocol.steps, context_bin)
    return {
        "format": RESULTS_FORMAT,
        "format_version": RESULTS_FORMAT_VERSION,
        "con_bench_version": con_bench.__version__,
        "agent": agent,
        "env": {"id": env_id, "version": gym.spec(env_id).version},
        "protocol": protocol.to_dict(),
        "official_protocol": OFFICIAL.get(env_id) == protocol and seeds == protocol.seeds() and not agent.get("forget"),
        "seeds": seeds,
        "finished_seeds": scored_seeds,
        "complete": error is None and len(scored_seeds) == len(seeds),
        "error": error,
        "summary": scores["summary"],
        "curves": scores["curves"],
        "tasks": tasks,
    }


__all__ = ["EvalSettings", "EvaluationError", "NotForgettable", "build_results", "evaluate"]
