"""Short filmed clips for the stream-video frame tests: the composed frames, before any encoding.

Each clip is a short stream where tasks end both ways (an oracle that reaches goals, random steps that
time out), so the frames cover the end-of-task borders, goal changes and a trail longer than its cap.
``tests/video_frames.json`` holds the hashes of these clips' frames as the drawing code made them
before the static map was cached (``python tests/video_clips.py`` writes it anew: only do that for a
deliberate change of what a frame looks like).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import con_bench  # noqa: F401  (registers the envs)
from con_bench.envs.experts import OracleExpert
from con_bench.streams.video import GIF_VIEW_HEIGHT, VIEW_HEIGHT, StreamVideo

FIXTURE = Path(__file__).resolve().parent / "video_frames.json"

# name: env id, vectorisation ("single", or the gym.make_vec mode), filmed stream, steps, task steps,
# view height (MP4 or GIF frames), scene seed
CLIPS = {
    "maze": ("ConMaze-v0", "single", 0, 90, 14, VIEW_HEIGHT, 2000003),
    "maze-gif": ("ConMaze-v0", "single", 0, 40, 10, GIF_VIEW_HEIGHT, 2000004),
    "maze-vector": ("ConMaze-v0", "vector_entry_point", 1, 40, 10, VIEW_HEIGHT, 2000005),
    "room": ("ConRoom-v0", "single", 0, 30, 8, VIEW_HEIGHT, 2000006),
    "room-sync": ("ConRoom-v0", "sync", 1, 12, 5, GIF_VIEW_HEIGHT, 2000007),
}


def film(name: str, tmp: Path, video_class=StreamVideo) -> list[np.ndarray]:
    """The frames ``video_class`` composes for clip ``name`` (nothing is encoded)."""
    env_id, mode, stream, steps, task_steps, view_height, seed = CLIPS[name]
    oracle = mode != "sync"  # a sync vector env cannot stack the privileged info the oracle reads
    settings = dict(max_steps=steps, task_max_steps=task_steps, privileged=oracle)
    if mode == "single":
        env = gym.make(env_id, **settings)
    else:
        env = gym.make_vec(env_id, num_envs=stream + 1, vectorization_mode=mode, **settings)
    observation, info = env.reset(seed=seed)
    video = video_class(tmp / f"{name}.mp4", env, stream)
    video.view_height = view_height
    frames: list[np.ndarray] = []
    video.writer.add = frames.append  # the composed frames themselves, not an encoding of them
    expert, rng = OracleExpert(seed=seed) if oracle else None, np.random.default_rng(seed)
    actions = env.action_space.n if mode == "single" else env.single_action_space.n
    for step in range(steps):
        mine = _stream(observation, info, stream) if mode != "single" else (observation, info)
        # stretches of oracle steps (tasks reached) and of random steps (tasks timed out)
        action = expert.act(*mine) if oracle and (step // 20) % 2 == 0 else int(rng.integers(actions))
        if mode != "single":
            action = np.full(stream + 1, action)
        observation, _, _, _, info = env.step(action)
        video.step(*(_stream(observation, info, stream) if mode != "single" else (observation, info)))
    env.close()
    return frames


def _stream(observation: dict, info: dict, b: int) -> tuple[dict, dict]:
    return {k: v[b] for k, v in observation.items()}, {k: v[b] for k, v in info.items() if not k.startswith("_")}


def frame_hash(frame: np.ndarray) -> str:
    digest = hashlib.sha256(np.ascontiguousarray(frame).tobytes()).hexdigest()
    return f"{frame.shape[0]}x{frame.shape[1]}:{digest[:16]}"


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        hashes = {name: [frame_hash(f) for f in film(name, Path(tmp))] for name in CLIPS}
    FIXTURE.write_text(json.dumps(hashes, indent=0) + "\n")
    print(f"wrote {FIXTURE}: " + ", ".join(f"{k} {len(v)} frames" for k, v in hashes.items()))
