"""Per-stream action sampling for stochastic agents (the trained models' ``PolicyAgent`` and the RL
baselines' ``RLAgent``).

Each stream draws from its own torch generator, seeded from the seed the evaluator gave that stream
(``reset(seed=)`` or ``reset(seeds=)``): a stream's actions then depend only on its own seed, never on
which other streams share its batch or worker. Without seeds (a user's own loop), or with a number of
seeds other than the batch's, stream ``i`` of the batch is seeded with ``i``. Generators are made at
the first draw, when the batch size is known.
"""

from __future__ import annotations

import torch


def stream_seeds(seed: int | None = None, seeds: list[int] | None = None) -> list[int] | None:
    """The seeds a ``reset(seed=, seeds=)`` call names, as a list (None: none named)."""
    if seeds is not None:
        return list(seeds)
    return [seed] if seed is not None else None


class StreamSampler:
    def __init__(self, seeds: list[int] | None = None):
        self.seeds = seeds
        self.generators: list[torch.Generator] | None = None

    def sample(self, probabilities: torch.Tensor) -> torch.Tensor:
        """One action per row of ``probabilities`` (batch, actions), on the CPU: a long tensor (batch,)."""
        if self.generators is None:
            batch = len(probabilities)
            seeds = self.seeds if self.seeds and len(self.seeds) == batch else range(batch)
            self.generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        return torch.stack([torch.multinomial(p, 1, generator=g)[0] for p, g in zip(probabilities, self.generators)])
