"""The experts' old import path, kept because agent files pinned on the leaderboard import it.

New code imports ``con_bench.envs.experts``.
"""

from con_bench.envs.experts import ExploringExpert, OracleExpert

__all__ = ["ExploringExpert", "OracleExpert"]
