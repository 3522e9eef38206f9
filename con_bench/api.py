"""The Python entry point of evaluation: ``con_bench.evaluate_agent``, ``con-bench evaluate`` from a
notebook or a training loop.

It runs ``con_bench.evaluation.evaluator.evaluate`` itself, so its records are the command's record for record:
the official protocol of the env unless a field is given, the agent guarded (public info only, the
per-step time limit, the action check) and seeded per stream with the derived seed. An agent object
is treated exactly as an agent file's ``make_agent(spec)`` result; build it from ``make_spec`` to
give it the spec a file would get. See docs/evaluation.md#python-api.
"""

from __future__ import annotations

import inspect
import tempfile
from dataclasses import fields
from pathlib import Path
from typing import Any

from con_bench.agent import AgentError, AgentSpec
from con_bench.envs.splits import Protocol
from con_bench.errors import InvalidInput
from con_bench.evaluation.evaluator import EvalSettings, EvaluationError, agent_spec, evaluate
from con_bench.evaluation.forgetting import ForgetSchedule
from con_bench.evaluation.results import ResultsError
from con_bench.files import read_json

_DEFAULTS = {f.name: f.default for f in fields(EvalSettings)}


def make_protocol(
    env_id: str,
    *,
    split: str | None = None,
    n_envs: int | None = None,
    steps: int | None = None,
    task_max_steps: int | None = None,
    seed_offset: int | None = None,
) -> Protocol:
    """The env's official protocol with the fields given replaced; raises ValueError for an env
    without one, a field out of range, or seeds the split does not have (``Protocol`` checks itself)."""
    return Protocol(env_id, split, n_envs, steps, task_max_steps, seed_offset)


def make_spec(env_id: str, **protocol_fields) -> AgentSpec:
    """The ``spec`` an agent file's ``make_agent(spec)`` gets for this env and protocol (the official
    one unless ``protocol_fields`` — split, n_envs, steps, task_max_steps, seed_offset — say otherwise)."""
    return agent_spec(env_id, make_protocol(env_id, **protocol_fields))


def _object_source(agent: Any) -> Path:
    """The file defining an agent object's class: the evaluator's errors point at its lines."""
    try:
        source = inspect.getsourcefile(type(agent)) or inspect.getfile(type(agent))
    except TypeError:  # a class with no file (built in, or made at run time)
        return Path(f"<{type(agent).__name__}>")
    return Path(source).resolve()


def evaluate_agent(
    agent: str | Path | Any,
    env_id: str,
    *,
    out_dir: str | Path | None = None,
    split: str | None = None,
    n_envs: int | None = None,
    steps: int | None = None,
    task_max_steps: int | None = None,
    seed_offset: int | None = None,
    workers: int = _DEFAULTS["workers"],
    step_time_limit: float | None = _DEFAULTS["step_time_limit"],
    context_bin: int = _DEFAULTS["context_bin"],
    batch_size: int = _DEFAULTS["batch_size"],
    video_streams: int = _DEFAULTS["video_streams"],
    forget_every: int | None = None,
    forget_at_task_start: bool = False,
    show_progress: bool = False,
) -> dict:
    """Evaluate ``agent`` on ``env_id`` and return the results dict (the content of results.json).

    ``agent`` is an agent file (a path defining ``make_agent(spec)``) or an agent object (what
    ``make_agent`` would return: ``reset``, ``act``, optionally ``act_batch``, ``name``,
    ``privileged``). The protocol is the env's official one; ``split``, ``n_envs``, ``steps``,
    ``task_max_steps`` and ``seed_offset`` replace its fields (the run is then marked unofficial).
    With ``out_dir`` the run's folder is written there (journal.jsonl, results.json, plots) and a
    re-run with the same agent file resumes it; without, nothing is kept. ``workers`` > 1 needs an
    agent file (each worker process loads it); an agent object runs in this process, and a folder
    it started is not resumed. ``step_time_limit`` None: no limit. ``forget_every`` (N steps) and
    ``forget_at_task_start`` wipe the agent's memory on that schedule (``con_bench.evaluation.forgetting``: a
    memory-horizon analysis; the run is then unofficial and cannot be submitted).

    Raises AgentError (the agent cannot be loaded), ResultsError (``out_dir`` holds another run),
    ValueError (a bad setting) or EvaluationError (the agent failed mid-run; its ``results``
    attribute holds the results of the streams that finished).
    """
    protocol = make_protocol(
        env_id, split=split, n_envs=n_envs, steps=steps, task_max_steps=task_max_steps, seed_offset=seed_offset
    )
    if isinstance(agent, (str, Path)):
        agent_path, agent_object = Path(agent), None
    elif isinstance(agent, type):
        raise AgentError(f"agent {agent.__name__} is a class: pass an instance of it (or an agent file)")
    else:
        agent_path, agent_object = _object_source(agent), agent
    if video_streams and out_dir is None:
        raise InvalidInput("video_streams needs an out_dir to write the videos into")
    forget = ForgetSchedule(forget_every, forget_at_task_start)
    with tempfile.TemporaryDirectory(prefix="con-bench-eval-") as scratch:
        folder = Path(out_dir) if out_dir is not None else Path(scratch)
        settings = EvalSettings(
            agent_path=agent_path,
            protocol=protocol,
            out_dir=folder,
            workers=workers,
            step_time_limit=step_time_limit,
            context_bin=context_bin,
            batch_size=batch_size,
            video_streams=video_streams,
            agent_object=agent_object,
            forget=forget if forget.active else None,
        )
        try:
            return evaluate(settings, show_progress=show_progress)
        except EvaluationError as error:
            message = str(error)
            if out_dir is None:  # the scratch folder goes with this call: say how to keep the streams
                message = message.replace(f"they are kept in {folder}", "pass out_dir to keep them")
            failure = EvaluationError(message)
            failure.results = read_json(folder / "results.json", "results file", ResultsError)
            raise failure from error


__all__ = ["evaluate_agent", "make_protocol", "make_spec"]
