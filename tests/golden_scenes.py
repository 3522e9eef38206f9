"""Golden scenes: a fingerprint of what the scene generators and the envs produce for a few official
test seeds of each env, so that a change to a generator (one random draw reordered, a texture drawn
differently) cannot slip through unnoticed. Every leaderboard entry, every shipped checkpoint's data
and the hidden split rest on the generators staying bit-for-bit the same.

A fingerprint holds, per (env, seed): the SHA-256 of the privileged scene (layout, landmarks or
objects, textures), the SHA-256 of the first frames and of every frame of a short oracle run, and
that run's task records. ``tests/test_golden_scenes.py`` rebuilds them and compares.

Regenerate (only for a deliberate, versioned change of an env: it invalidates every results file,
leaderboard entry and dataset made before it) with ``python tests/golden_scenes.py --write``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import con_bench  # noqa: F401 - registers the envs
from con_bench.envs.experts import OracleExpert
from con_bench.streams.runner import run_streams

GOLDEN_FILE = Path(__file__).parent / "golden" / "scenes.json"
SEEDS = (2000000, 2000007, 2000015)  # official test scenes: the first, one inside, the last
STEPS = {"ConMaze-v0": 300, "ConRoom-v0": 150}
FIRST_FRAMES = 4


def _feed(digest, value) -> None:
    """Hash a scene description canonically: arrays by dtype, shape and bytes; dataclasses, dicts and
    sequences field by field; other objects (simulator handles) only by their type name."""
    if isinstance(value, np.ndarray):
        digest.update(f"array {value.dtype.str} {value.shape}".encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        digest.update(f"dataclass {type(value).__name__}".encode())
        for field in dataclasses.fields(value):
            digest.update(field.name.encode())
            _feed(digest, getattr(value, field.name))
    elif isinstance(value, dict):
        digest.update(f"dict {len(value)}".encode())
        for key in sorted(value, key=repr):
            _feed(digest, key)
            _feed(digest, value[key])
    elif isinstance(value, list | tuple):
        digest.update(f"seq {len(value)}".encode())
        for item in value:
            _feed(digest, item)
    elif isinstance(value, bool | int | float | str | type(None) | np.generic):
        digest.update(repr(value.item() if isinstance(value, np.generic) else value).encode())
    else:
        digest.update(f"object {type(value).__name__}".encode())


def scene_sha256(scene) -> str:
    digest = hashlib.sha256()
    _feed(digest, scene)
    return digest.hexdigest()


def frame_sha256(observation: dict) -> str:
    return hashlib.sha256(np.ascontiguousarray(observation["image"]).tobytes()).hexdigest()


def fingerprint(env_id: str, seed: int) -> dict:
    steps = STEPS[env_id]
    env = gym.make(env_id, privileged=True, max_steps=steps)
    oracle = OracleExpert()
    oracle.reset()
    frames, all_frames = [], hashlib.sha256()
    state = {}

    def act(step, observation, info):
        if step == 0:
            state["scene"] = scene_sha256(info["privileged"]["scene"])
        frame = frame_sha256(observation)
        if len(frames) < FIRST_FRAMES:
            frames.append(frame)
        all_frames.update(frame.encode())
        return oracle.act(observation, info)

    (records,) = run_streams(env, [seed], act, steps)
    env.close()
    return {
        "env_id": env_id,
        "seed": seed,
        "steps": steps,
        "scene_sha256": state["scene"],
        "first_frames_sha256": frames,
        "frames_sha256": all_frames.hexdigest(),
        "oracle_tasks": [r.to_dict() for r in records],
    }


def all_fingerprints() -> list[dict]:
    return [fingerprint(env_id, seed) for env_id in STEPS for seed in SEEDS]


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit(
            "python tests/golden_scenes.py --write regenerates tests/golden/scenes.json (read the docstring first)"
        )
    GOLDEN_FILE.write_text(json.dumps(all_fingerprints(), indent=1) + "\n")
    print(f"wrote {GOLDEN_FILE}")
