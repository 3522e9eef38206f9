"""The agent interface of ``con-bench evaluate``: loading and checking an agent file.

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
- optionally ``name`` (shown in results; default: the file's name) and ``privileged = True`` to
  receive ``info["privileged"]`` (ground truth; such results are reference bounds, not rankable).

Agents see the observation and the public info keys only. See docs/agents.md.
"""

from __future__ import annotations

import importlib.util
import inspect
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from con_bench.envs.splits import Protocol
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS
from con_bench.evaluation.seeding import agent_seed
from con_bench.io import file_sha256


class AgentError(RuntimeError):
    """An agent file or agent misbehaved; the message names the file and what went wrong."""


@dataclass(frozen=True)
class AgentSpec:
    """What ``make_agent`` is told about the task."""

    env_id: str
    observation_space: gym.Space
    action_space: gym.Space
    action_names: tuple[str, ...]
    protocol: Protocol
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


def check_checkpoint_sha256(path: str | Path, sha256: str) -> None:
    """Refuse a checkpoint whose bytes are not the ones an agent file pins (a results file's agent
    hash then identifies the weights too)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    actual = file_sha256(path)
    if actual != sha256:
        raise ValueError(f"checkpoint {path} has SHA-256 {actual[:12]}…, the agent file expects {sha256[:12]}…")


def check_checkpoint_fits(
    checkpoint: str | Path,
    spec: AgentSpec,
    actions: int,
    goals: int,
    image_shape: tuple[int, ...] | None = None,
    image_dtype=None,
) -> None:
    """Refuse, before any step, a checkpoint trained on another env's spaces than ``spec``'s: ``actions``
    and ``goals`` are the sizes it was trained with, ``image_shape`` (height, width, channels, or
    channels first) and ``image_dtype`` its image input where it fixes one."""
    env = spec.observation_space
    mismatches = []
    if actions != spec.action_space.n:
        mismatches.append(f"{actions} actions vs {spec.action_space.n}")
    if goals != env["goal"].n:
        mismatches.append(f"{goals} goals vs {env['goal'].n}")
    if image_shape is not None:
        h, w, c = env["image"].shape
        if tuple(image_shape) not in ((h, w, c), (c, h, w)) or (
            image_dtype is not None and image_dtype != env["image"].dtype
        ):
            mismatches.append(f"image {tuple(image_shape)} {image_dtype} vs {env['image'].shape} {env['image'].dtype}")
    if mismatches:
        raise ValueError(
            f"checkpoint {checkpoint} was trained on other spaces than {spec.env_id}'s: {'; '.join(mismatches)}"
        )


def agent_file(path: str | Path) -> tuple[Path, str]:
    """An agent file's resolved path and SHA-256; a missing or non-Python file is refused."""
    path = Path(path).resolve()
    if not path.is_file():
        raise AgentError(f"agent file {path} does not exist")
    if path.suffix != ".py":
        raise AgentError(f"agent file {path} is not a Python file (.py)")
    return path, file_sha256(path)


def load_agent(path: str | Path, spec: AgentSpec) -> LoadedAgent:
    path, digest = agent_file(path)
    module_name = f"con_bench_agent_{digest[:16]}"
    try:
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[module_name] = module  # dataclasses and pickling look modules up by name
        module_spec.loader.exec_module(module)
    except Exception as error:  # noqa: BLE001 - any import failure is the agent file's
        sys.modules.pop(module_name, None)
        raise AgentError(f"agent file {path} failed to import: {type(error).__name__}: {error}") from error
    make_agent = getattr(module, "make_agent", None)
    if not callable(make_agent):
        raise AgentError(f"agent file {path} defines no make_agent(spec) function")
    try:
        agent = make_agent(spec)
    except Exception as error:  # noqa: BLE001
        raise AgentError(f"agent file {path}: make_agent(spec) raised {type(error).__name__}: {error}") from error
    return wrap_agent(agent, path, digest, f"agent file {path}: the object make_agent returned", path.stem)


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
