"""The agent contract, the layer just above the envs: the ``Agent`` protocol (``reset``/``act``, optionally
``act_batch`` and ``forget``), the ``AgentSpec`` an agent file's ``make_agent(spec)`` is given, loading an
agent file, the checks an agent makes of its checkpoint, the seed an agent gets for a stream and
per-stream sampling. The evaluator, the trainers and the reference models are its users."""

from con_bench.agent.checkpoints import check_checkpoint_fits, check_checkpoint_sha256
from con_bench.agent.contract import (
    Agent,
    AgentError,
    AgentSpec,
    BatchedAgent,
    LoadedAgent,
    describe_failure,
    wrap_agent,
)
from con_bench.agent.loading import agent_file, load_agent
from con_bench.agent.seeding import agent_seed

__all__ = [
    "Agent",
    "AgentError",
    "AgentSpec",
    "BatchedAgent",
    "LoadedAgent",
    "agent_file",
    "agent_seed",
    "check_checkpoint_fits",
    "check_checkpoint_sha256",
    "describe_failure",
    "load_agent",
    "wrap_agent",
]
