"""Evaluation: the agent interface, the one stream runner, ``con-bench evaluate`` (workers, journal,
resume), results files, the scorer, tables and plots, videos, single rollouts, play mode, forced
forgetting and the memory analyses."""
