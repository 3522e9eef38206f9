"""Loading an agent file: a Python file defining ``make_agent(spec)``, imported under a name made
from its SHA-256, its agent checked against the contract."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from con_bench.agent.contract import AgentError, AgentSpec, LoadedAgent, wrap_agent
from con_bench.files import file_sha256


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
