"""con-bench: a Gymnasium benchmark suite for Continual Object Navigation (CON)."""

from gymnasium.envs.registration import register, registry

from con_bench import old_paths

__version__ = "0.1.0"

old_paths.install()  # import paths of earlier versions keep working (con_bench/old_paths.py)

if "ConMaze-v0" not in registry:
    register(
        id="ConMaze-v0",
        entry_point="con_bench.envs.maze.env:ConMazeEnv",
        vector_entry_point="con_bench.envs.maze.env:ConMazeVectorEnv",
    )

if "ConRoom-v0" not in registry:
    register(id="ConRoom-v0", entry_point="con_bench.envs.room.env:ConRoomEnv")

_API = ("evaluate_agent", "make_protocol", "make_spec")  # con_bench.api, docs/evaluation.md#python-api


def __getattr__(name: str):
    # Loaded on first use: ``import con_bench`` (which only registers the envs) stays light.
    if name in _API:
        from con_bench import api

        return getattr(api, name)
    raise AttributeError(f"module 'con_bench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
