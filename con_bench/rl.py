"""``RLAgent``'s old import path, kept because agent files pinned on the leaderboard import it.

New code imports ``con_bench.training.rl``.
"""

from con_bench.training.rl import RLAgent

__all__ = ["RLAgent"]
