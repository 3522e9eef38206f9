"""Uniformly random actions: the floor every agent should clear. Reproducible per stream."""

import numpy as np


class RandomAgent:
    name = "random"

    def __init__(self, actions: list[int]):
        self.actions = actions
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation, info) -> int:
        return self.actions[self.rng.integers(len(self.actions))]


def make_agent(spec):
    # Every action but stop, wherever stop sits: a random stop would only waste steps.
    return RandomAgent([i for i, name in enumerate(spec.action_names) if name != "stop"])
