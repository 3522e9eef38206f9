"""Seed splits and the official evaluation protocol of every con-bench env.

Seeds index scenes (a seed builds one maze or house). The splits are disjoint ranges, the same for
every env so a seed never moves between splits:

| split | seeds |
|---|---|
| train | 0 .. 999,999 (dataset generation draws only from here) |
| val   | 1,000,000 .. 1,000,999 |
| test  | 2,000,000 .. 2,000,999 |

The official protocol evaluates the first ``n_envs`` test seeds for ``steps`` steps each, with the
env's own task cap, as in the paper (16 environments, 5000 steps, 500 steps per maze task; ConRoom
houses are larger, so their tasks get 1000 steps, as in the paper's ProcTHOR setting). Every field a
``Protocol`` is built without comes from its env's official protocol, so ``Protocol("ConRoom-v0",
n_envs=2)`` keeps ConRoom's 1000-step task cap.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from numbers import Integral

from con_bench.errors import InvalidInput

SPLITS: dict[str, range] = {
    "train": range(0, 1_000_000),
    "val": range(1_000_000, 1_001_000),
    "test": range(2_000_000, 2_001_000),
}


# The official protocol of each env: what the leaderboard accepts, and every Protocol's defaults.
_OFFICIAL_FIELDS: dict[str, dict] = {
    "ConMaze-v0": {"split": "test", "n_envs": 16, "steps": 5000, "task_max_steps": 500, "seed_offset": 0},
    "ConRoom-v0": {"split": "test", "n_envs": 16, "steps": 5000, "task_max_steps": 1000, "seed_offset": 0},
}


@dataclass(frozen=True)
class Protocol:
    """An evaluation protocol; a field left out (``None``) takes the value of the env's official
    protocol, so a smaller run never silently changes what it does not name (the task cap)."""

    env_id: str
    split: str | None = None
    n_envs: int | None = None
    steps: int | None = None
    task_max_steps: int | None = None
    seed_offset: int | None = None

    def __post_init__(self) -> None:
        missing = [f.name for f in fields(self) if getattr(self, f.name) is None]
        if missing:
            self._take_official(missing)
        if self.split not in SPLITS:
            raise InvalidInput(f"unknown split {self.split!r}; choose from {sorted(SPLITS)}")
        for name, least in (("n_envs", 1), ("steps", 1), ("task_max_steps", 1), ("seed_offset", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Integral) or value < least:
                raise InvalidInput(f"protocol {name} must be a whole number >= {least}, got {getattr(self, name)!r}")
        split_seeds(self.split, self.n_envs, self.seed_offset)  # a split too small for them: named now

    def _take_official(self, missing: list[str]) -> None:
        if self.env_id not in _OFFICIAL_FIELDS:
            raise InvalidInput(
                f"env {self.env_id!r} has no official protocol to take {', '.join(missing)} from: give them "
                f"(known envs: {sorted(_OFFICIAL_FIELDS)})"
            )
        for name in missing:
            object.__setattr__(self, name, _OFFICIAL_FIELDS[self.env_id][name])  # frozen: set once, here

    def seeds(self) -> list[int]:
        return split_seeds(self.split, self.n_envs, self.seed_offset)

    def to_dict(self) -> dict:
        return asdict(self)


def split_seeds(split: str, n: int, offset: int = 0) -> list[int]:
    if split not in SPLITS:
        raise InvalidInput(f"unknown split {split!r}; choose from {sorted(SPLITS)}")
    seeds = SPLITS[split]
    if n < 1 or offset < 0 or offset + n > len(seeds):
        raise InvalidInput(f"split {split!r} has {len(seeds)} seeds; cannot take {n} from offset {offset}")
    return list(seeds[offset : offset + n])


# Made after split_seeds is defined: a Protocol checks its seeds when made.
OFFICIAL: dict[str, Protocol] = {env_id: Protocol(env_id) for env_id in _OFFICIAL_FIELDS}


def split_of(seed: int) -> str | None:
    return next((name for name, seeds in SPLITS.items() if seed in seeds), None)


def official_protocol(env_id: str) -> Protocol:
    if env_id not in OFFICIAL:
        raise InvalidInput(f"no official protocol for env {env_id!r}; known: {sorted(OFFICIAL)}")
    return OFFICIAL[env_id]
