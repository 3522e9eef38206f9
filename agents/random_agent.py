"""Uniformly random actions: the floor every agent should clear. Reproducible per stream."""

import numpy as np


class RandomAgent:
    name = "random"

    def __init__(self, num_actions: int):
        self.num_actions = num_actions
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info) -> int:
        return int(self.rng.integers(self.num_actions))


def make_agent(spec):
    # Never the stop action: a random stop would only waste steps.
    moves = [i for i, name in enumerate(spec.action_names) if name != "stop"]
    return RandomAgent(len(moves))
