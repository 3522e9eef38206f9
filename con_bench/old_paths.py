"""Every import path con_bench has had and no longer has: the one place that keeps them working.

Agent files pinned on the leaderboard (their SHA-256 is in the entries) and users' own files import
what the docs of their day told them to, e.g. ``from con_bench.experts import OracleExpert`` or
``from con_bench.integrity import agent_seed``. Each old module name below is answered with the module
that now holds its contents (the same module object), with a DeprecationWarning naming the new path.
An old module whose contents went to several places (``con_bench.integrity`` held ``agent_seed``) is
answered with a module holding the public names of each. A package's old name covers its submodules
(``con_bench.room.env`` is ``con_bench.envs.room.env``); an exact entry wins over its package's.

New code imports the new paths; ``tests/test_layout.py`` checks that every name here still imports and
that no product module imports an old one.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old module -> the module now holding what it held
MOVED: dict[str, str | tuple[str, ...]] = {
    "con_bench.agent_api": "con_bench.agent",
    "con_bench.datasets": "con_bench.training.datasets",
    "con_bench.env_contract": "con_bench.envs.contract",
    "con_bench.envs.room.core": "con_bench.envs.room.house",
    "con_bench.evaluate": "con_bench.evaluation.evaluator",
    "con_bench.evaluation.agent_api": "con_bench.agent",
    "con_bench.evaluation.evaluate": "con_bench.evaluation.evaluator",
    "con_bench.evaluation.memory_norms": "con_bench.analysis.memory_norms",
    "con_bench.evaluation.memory_probe": "con_bench.analysis.memory_probe",
    "con_bench.evaluation.runner": "con_bench.streams.runner",
    "con_bench.evaluation.sampling": "con_bench.agent.sampling",
    "con_bench.evaluation.seeding": "con_bench.agent.seeding",
    "con_bench.evaluation.video": "con_bench.streams.video",
    "con_bench.experts": "con_bench.envs.experts",
    "con_bench.forgetting": "con_bench.evaluation.forgetting",
    "con_bench.integrity": ("con_bench.leaderboard.integrity", "con_bench.agent.seeding"),
    "con_bench.io": "con_bench.files",
    "con_bench.map_cache": "con_bench.envs.map_cache",
    "con_bench.maze": "con_bench.envs.maze",
    "con_bench.memory_analysis": "con_bench.analysis.memory_norms",
    "con_bench.memory_probe": "con_bench.analysis.memory_probe",
    "con_bench.minari_export": "con_bench.training.minari_export",
    "con_bench.planning": "con_bench.envs.planning",
    "con_bench.play": "con_bench.evaluation.play",
    "con_bench.plots": "con_bench.evaluation.plots",
    "con_bench.ray_backend": "con_bench.parallel.ray_cluster",
    "con_bench.report": "con_bench.evaluation.report",
    "con_bench.results": "con_bench.evaluation.results",
    "con_bench.rl": "con_bench.training.rl",
    # Before it ran the ``con-bench rollout`` command, con_bench.rollout held the stream loop.
    "con_bench.rollout": "con_bench.streams",
    "con_bench.room": "con_bench.envs.room",
    "con_bench.room.core": "con_bench.envs.room.house",
    "con_bench.sb3": "con_bench.training.vec_env",
    "con_bench.scoring": "con_bench.evaluation.scoring",
    "con_bench.splits": "con_bench.envs.splits",
    "con_bench.task_stream": "con_bench.envs.task_stream",
    "con_bench.train": "con_bench.training.imitation",
    "con_bench.verify": "con_bench.leaderboard.verify",
    "con_bench.video": "con_bench.streams.video",
    "con_bench.workers": "con_bench.parallel.local",
}


def new_names(old: str) -> tuple[str, ...] | None:
    """The modules an old name now means (usually one), or None if ``old`` is not an old name."""
    if old in MOVED:
        new = MOVED[old]
        return new if isinstance(new, tuple) else (new,)
    package = old.rpartition(".")[0]
    while package:
        if isinstance(MOVED.get(package), str):
            return (f"{MOVED[package]}.{old[len(package) + 1 :]}",)
        package = package.rpartition(".")[0]
    return None


def _warn_importer(message: str) -> None:
    # Attributed to the file doing the import (not importlib's frames or this file), so the default
    # filters show it where they show any DeprecationWarning: in __main__, under pytest.
    frame = sys._getframe(1)
    while frame.f_back is not None and (
        frame.f_code.co_filename == __file__ or "importlib" in frame.f_code.co_filename
    ):
        frame = frame.f_back
    warnings.warn_explicit(
        message,
        DeprecationWarning,
        frame.f_code.co_filename,
        frame.f_lineno,
        module=frame.f_globals.get("__name__", ""),
        registry=frame.f_globals.setdefault("__warningregistry__", {}),
    )


class _MovedModuleLoader(importlib.abc.Loader):
    def __init__(self, new: tuple[str, ...]):
        self.new = new

    def create_module(self, spec):
        return None  # a placeholder; exec_module puts the module that answers in its place

    def exec_module(self, module) -> None:
        old = module.__name__
        _warn_importer(f"{old} has moved to {' and '.join(self.new)}; import it from there")
        modules = [importlib.import_module(name) for name in self.new]
        if len(modules) > 1:
            for source in modules:
                public = getattr(source, "__all__", [n for n in vars(source) if not n.startswith("_")])
                module.__dict__.update({name: getattr(source, name) for name in public})
            return
        # The import system returns what sys.modules holds after exec_module: the real module, so both
        # names are the same object (and the real module's own __spec__ is untouched).
        sys.modules[old] = modules[0]


class _MovedModuleFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if not fullname.startswith("con_bench."):
            return None
        new = new_names(fullname)
        if new is None or any(importlib.util.find_spec(name) is None for name in new):
            return None
        return importlib.util.spec_from_loader(fullname, _MovedModuleLoader(new))


def install() -> None:
    """Answer the old names (called once by ``con_bench/__init__``; first in ``sys.meta_path``, as an old
    name's folder may no longer exist for the path finder to miss it)."""
    if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, _MovedModuleFinder())
