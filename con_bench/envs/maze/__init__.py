"""ConMaze: first-person grid mazes for Continual Object Navigation."""

from con_bench.envs.maze.core import ACTION_NAMES, GOAL_TEXT, ConMazeCore
from con_bench.envs.maze.env import PUBLIC_INFO_KEYS, ConMazeEnv, ConMazeVectorEnv
from con_bench.envs.maze.layout import LANDMARKS, MazeLayout, generate_layout

__all__ = [
    "ACTION_NAMES",
    "GOAL_TEXT",
    "LANDMARKS",
    "PUBLIC_INFO_KEYS",
    "ConMazeCore",
    "ConMazeEnv",
    "ConMazeVectorEnv",
    "MazeLayout",
    "generate_layout",
]
