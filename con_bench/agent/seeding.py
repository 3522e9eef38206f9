"""The seed an agent is given for a stream: derived from the scene's seed, never the scene's seed.

``agent_seed(env_seed)`` is the first 63 bits of SHA-256 of a fixed tag and the env seed in decimal.
It depends only on the stream, so a run is reproducible on any number of workers, but an agent cannot
rebuild the scene from it. The leaderboard's hidden scenes (``con_bench.leaderboard.integrity``) draw
their seeds from the same 63-bit range.
"""

from __future__ import annotations

import hashlib

AGENT_SEED_TAG = b"con-bench agent seed v1:"
SEED_BITS = 63


def hash63(digest: bytes) -> int:
    """The first 63 bits of a digest, as a non-negative int."""
    return int.from_bytes(digest[:8], "big") >> (64 - SEED_BITS)


def agent_seed(env_seed: int) -> int:
    """The seed an agent's ``reset`` receives for the stream on scene ``env_seed``."""
    return hash63(hashlib.sha256(AGENT_SEED_TAG + str(int(env_seed)).encode()).digest())
