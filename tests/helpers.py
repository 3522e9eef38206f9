"""What several test files need: an agent file written into a test's folder, a Python file loaded as a
module, a short quiet evaluation, results without their run block, and a tiny generated dataset.

Imported as ``tests.helpers`` (as tests.golden_scenes and tests.room_houses are), which works under
``python -m pytest`` from the repository root."""

from __future__ import annotations

import importlib.util
import textwrap
from pathlib import Path
from types import ModuleType

from con_bench.envs.splits import Protocol
from con_bench.evaluation.evaluator import EvalSettings, evaluate
from con_bench.training.datasets import GenerateSettings, generate


def write_agent(folder: Path, name: str, source: str) -> Path:
    """``source``, dedented, saved as the agent file ``folder/<name>.py``."""
    path = folder / f"{name}.py"
    path.write_text(textwrap.dedent(source))
    return path


def load_module(path: Path, name: str | None = None) -> ModuleType:
    """The Python file ``path`` run as a new module named ``name`` (its stem unless given), left out of
    sys.modules, as the evaluator loads an agent file."""
    module_spec = importlib.util.spec_from_file_location(path.stem if name is None else name, path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def evaluate_quietly(agent, protocol: Protocol, out: Path, **settings) -> dict:
    """Evaluate the agent file ``agent`` on ``protocol`` into ``out`` without a progress bar; the results."""
    eval_settings = EvalSettings(agent_path=Path(agent), protocol=protocol, out_dir=out, **settings)
    return evaluate(eval_settings, show_progress=False)


def without_run(results: dict) -> dict:
    """Results without their ``run`` block (when, how long, on how many workers, on what platform)."""
    return {k: v for k, v in results.items() if k != "run"}


def generate_dataset(tmp_path_factory, name: str, env_id: str = "ConMaze-v0", **settings) -> Path:
    """A dataset generated quietly into a fresh ``data`` folder of the session's temporary tree; its path."""
    out = tmp_path_factory.mktemp("data") / name
    generate(GenerateSettings(env_id, out, **settings), show_progress=False)
    return out
