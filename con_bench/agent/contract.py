"""The agent contract: what an agent is, what it is told, and how the evaluator calls it.

An agent file is a Python file defining ``make_agent(spec)``. It returns an object with

- ``reset()`` — called once at the start of each environment stream (not at each task: memory
  across tasks is the point). If it accepts a ``seed`` keyword, the evaluator passes a seed for the
  agent's own randomness derived from the stream (``seeding.agent_seed``: SHA-256 of a fixed tag and
  the env seed), never the env seed itself (a batched agent accepting ``seeds`` gets one per
  stream of its group), so a stochastic agent is reproducible however streams are spread over
  workers, and cannot rebuild the scene from its seed;
- ``act(observation, info) -> action`` — every step;
- optionally ``act_batch(observations, infos) -> actions`` — steps B streams at once: ``observations``
  is a dict of batched arrays (as a Gymnasium vector env returns them), ``infos`` a list of B info
  dicts. ``reset()`` then starts all B streams, which run in lockstep to the end;
- optionally ``forget(streams)`` — wipe the memory of those streams (indices into the batch) back to a
  fresh stream's; called only by memory-horizon analyses (``--forget-every``, con_bench.evaluation.forgetting);
- optionally ``executed(actions)`` — the actions (one per stream, an int array) the env was stepped with
  at the last step, where a data generator executed some other than the agent's (DAgger's expert
  mixing, ``con-bench generate --expert-mix``); an agent that feeds its last action back as an input
  must take these instead. Evaluation never calls it;
- optionally ``name`` (shown in results; default: the file's name) and ``privileged = True`` to
  receive ``info["privileged"]`` (ground truth; such results are reference bounds, not rankable).

Agents see the observation and the public info keys only. See docs/agents.md.
"""

from __future__ import annotations

import inspect
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym

from con_bench.agent.seeding import agent_seed
from con_bench.envs.splits import Protocol as StreamProtocol
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS
from con_bench.errors import ConBenchError


@runtime_checkable
class Agent(Protocol):
    """The two methods every agent has (``reset`` may take ``seed`` or, batched, ``seeds``)."""

    def reset(self) -> None: ...

    def act(self, observation: dict, info: dict) -> int: ...


@runtime_checkable
class BatchedAgent(Agent, Protocol):
    """An agent that steps B streams at once; ``forget`` is optional and wipes the named streams."""

    def act_batch(self, observations: dict, infos: list[dict]) -> Any: ...


class AgentError(ConBenchError, RuntimeError):
    """An agent file or agent misbehaved; the message names the file and what went wrong."""


@dataclass(frozen=True)
class AgentSpec:
    """What ``make_agent`` is told about the task."""

    env_id: str
    observation_space: gym.Space
    action_space: gym.Space
    action_names: tuple[str, ...]
    protocol: StreamProtocol
    public_info_keys: tuple[str, ...] = PUBLIC_INFO_KEYS


@dataclass
class LoadedAgent:
    agent: Any
    path: Path  # the agent file; for an agent object, the file defining its class (errors point into it)
    name: str
    sha256: str | None  # of the agent file; None for an agent object
    privileged: bool
    batched: bool
    reset_parameters: frozenset[str]

    @property
    def label(self) -> str:
        """The agent as errors name it: its file, or an agent object by its class and the class's file."""
        if self.sha256 is None:
            where = f" (defined in {self.path})" if self.path.is_file() else ""
            return f"object {type(self.agent).__name__}{where}"
        return str(self.path)

    def reset(self, env_seeds: list[int]) -> None:
        """Start the streams on scenes ``env_seeds`` (one, or a batched agent's group); the agent
        gets the derived seeds, not the scenes'."""
        self.reset_agent([agent_seed(s) for s in env_seeds])

    def reset_agent(self, seeds: list[int]) -> None:
        """Call the agent's ``reset`` with the derived ``seeds`` as its signature takes them."""
        if "seeds" in self.reset_parameters:
            self.agent.reset(seeds=seeds)
        elif "seed" in self.reset_parameters:
            self.agent.reset(seed=seeds[0])
        else:
            self.agent.reset()


def describe_failure(error: BaseException, agent_file: Path | None) -> str:
    """What an agent's exception says in an evaluation error: its type, message and the last line of
    the agent file it passed through."""
    frames = []
    if agent_file is not None:
        frames = [f for f in traceback.extract_tb(error.__traceback__) if Path(f.filename).resolve() == agent_file]
    where = f" ({agent_file.name}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""
    return f"{type(error).__name__}: {error}{where}"


def wrap_agent(agent: Any, path: Path, sha256: str | None, what: str, default_name: str) -> LoadedAgent:
    """Check an agent object and read its interface: ``make_agent``'s result, or an object handed to
    ``con_bench.evaluate_agent`` (``sha256`` None: no file identifies it). ``what`` names it in errors."""
    for method in ("reset", "act"):
        if not callable(getattr(agent, method, None)):
            raise AgentError(f"{what} has no {method}() method")
    try:
        reset_parameters = frozenset(inspect.signature(agent.reset).parameters)
    except (TypeError, ValueError):
        reset_parameters = frozenset()
    return LoadedAgent(
        agent=agent,
        path=path,
        name=str(getattr(agent, "name", default_name)),
        sha256=sha256,
        privileged=bool(getattr(agent, "privileged", False)),
        batched=callable(getattr(agent, "act_batch", None)),
        reset_parameters=reset_parameters,
    )
