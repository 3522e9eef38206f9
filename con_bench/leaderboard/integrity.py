"""Leaderboard integrity: the hidden scenes, the verification rule and its signatures.

Three things stop an agent from winning by knowing the scene instead of navigating it:

- **The agent never receives the env seed.** ``agent_seed(env_seed)`` (con_bench/agent/seeding.py:
  SHA-256 of a fixed tag and the env seed, 63 bits) seeds the agent's own randomness; runs stay
  reproducible and independent of ``--workers``, but the agent cannot rebuild the scene from what it
  is handed.
- **Hidden scenes.** ``hidden_seeds(key, n)`` draws scene seeds as HMAC-SHA256(key, index), reduced
  into a 63-bit range disjoint from the ``train``/``val``/``test`` splits. Only the leaderboard's
  maintainers hold the key (a file or ``$CON_BENCH_HIDDEN_KEY``, never the repository); without it
  nobody can know or enumerate the scenes.
- **The consistency rule** (``judge``): an honest agent does about as well on unseen scenes as on the
  public test scenes; one that recognises the public scenes collapses on hidden ones. The hidden
  success rate must not fall below the public one's 95% CI lower bound minus ``SR_MARGIN``, and the
  hidden steps to goal must not exceed the public CI upper bound times ``STEPS_FACTOR``.

A verification record is signed with an HMAC of the key (``sign``), so the maintainers' check can tell
a record they made from one written by hand.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from pathlib import Path

from con_bench.agent.seeding import SEED_BITS, hash63
from con_bench.errors import InvalidInput

HIDDEN_SCENE_TAG = b"con-bench hidden scene v1:"
SIGNATURE_TAG = b"con-bench verification signature v1"
HIDDEN_SEED_BASE = 2**32  # above every public split (they end below 2**22)
KEY_ENV_VAR = "CON_BENCH_HIDDEN_KEY"
MIN_KEY_BYTES = 16

SR_MARGIN = 0.10
STEPS_FACTOR = 1.25
RULE_TEXT = (
    f"hidden SR >= public SR 95% CI lower bound - {SR_MARGIN:.2f}, and "
    f"hidden steps to goal <= public steps 95% CI upper bound x {STEPS_FACTOR:.2f}"
)


class IntegrityError(InvalidInput):
    """A key, an agent file or a results file cannot be used for verification; the message says why."""


def hidden_seeds(key: bytes, n: int) -> list[int]:
    """The first ``n`` hidden scene seeds of ``key``: in [2**32, 2**63), so never a public seed."""
    span = 2**SEED_BITS - HIDDEN_SEED_BASE
    return [
        HIDDEN_SEED_BASE + hash63(hmac.new(key, HIDDEN_SCENE_TAG + str(i).encode(), hashlib.sha256).digest()) % span
        for i in range(n)
    ]


def load_key(key_file: str | Path | None) -> bytes:
    """The hidden-split key: from ``key_file``, else from ``$CON_BENCH_HIDDEN_KEY``."""
    if key_file is not None:
        path = Path(key_file)
        try:
            key = path.read_bytes().strip()
        except OSError as error:
            raise IntegrityError(f"cannot read the hidden-split key file {path}: {error.strerror}") from None
        origin = f"key file {path}"
    elif os.environ.get(KEY_ENV_VAR):
        key, origin = os.environ[KEY_ENV_VAR].strip().encode(), f"${KEY_ENV_VAR}"
    else:
        raise IntegrityError(
            f"no hidden-split key: pass --key-file or set ${KEY_ENV_VAR} (only the leaderboard's maintainers hold it)"
        )
    if len(key) < MIN_KEY_BYTES:
        raise IntegrityError(f"the hidden-split key ({origin}) is shorter than {MIN_KEY_BYTES} bytes")
    return key


def key_id(key: bytes) -> str:
    """A short public name of a key (which key made a record), revealing nothing of it."""
    return hashlib.sha256(b"con-bench key id:" + key).hexdigest()[:16]


def judge(public: dict, hidden: dict) -> dict:
    """Apply the consistency rule to two scorer summaries; each check and the bound it used."""
    checks = {}
    sr, hidden_sr = public["success_rate"], hidden["success_rate"]["value"]
    if sr["ci"] is None or hidden_sr is None:
        checks["success_rate"] = {"bound": None, "hidden": hidden_sr, "pass": False}
    else:
        bound = round(sr["ci"][0] - SR_MARGIN, 6)
        checks["success_rate"] = {"bound": bound, "hidden": hidden_sr, "pass": hidden_sr >= bound}
    steps, hidden_steps = public["steps_to_goal"], hidden["steps_to_goal"]["value"]
    if steps["ci"] is None or hidden_steps is None:
        checks["steps_to_goal"] = {"bound": None, "hidden": hidden_steps, "pass": False}
    else:
        bound = round(steps["ci"][1] * STEPS_FACTOR, 6)
        checks["steps_to_goal"] = {"bound": bound, "hidden": hidden_steps, "pass": hidden_steps <= bound}
    return checks


def _canonical(record: dict) -> bytes:
    return json.dumps({k: v for k, v in record.items() if k != "signature"}, sort_keys=True).encode()


def sign(record: dict, key: bytes) -> str:
    signing_key = hmac.new(key, SIGNATURE_TAG, hashlib.sha256).digest()
    return hmac.new(signing_key, _canonical(record), hashlib.sha256).hexdigest()


def signature_valid(record: dict, key: bytes) -> bool:
    return hmac.compare_digest(str(record.get("signature", "")), sign(record, key))
