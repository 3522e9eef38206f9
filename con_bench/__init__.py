"""con-bench: a Gymnasium benchmark suite for Continual Object Navigation (CON)."""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

if "ConMaze-v0" not in registry:
    register(
        id="ConMaze-v0",
        entry_point="con_bench.maze.env:ConMazeEnv",
        vector_entry_point="con_bench.maze.env:ConMazeVectorEnv",
    )

if "ConRoom-v0" not in registry:
    register(id="ConRoom-v0", entry_point="con_bench.room.env:ConRoomEnv")
