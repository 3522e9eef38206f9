"""The leaderboard: submission checks and the board file (``board``), the hidden scenes, derived seeds
and the consistency rule (``integrity``), and ``con-bench verify`` (``verify``)."""
