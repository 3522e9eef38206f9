"""The exploring expert with perfect recall: maps what its camera has seen, goes to remembered goals,
explores the nearest unknown cell otherwise. Privileged (it reads the env's visibility), so its
results are a reference bound for memory agents, not a rankable entry."""

from con_bench.experts import ExploringExpert


class Explorer(ExploringExpert):
    name = "exploring_expert"


def make_agent(spec):
    return Explorer(keep_ratio=1.0, noise_start=0.0, noise_end=0.0)
