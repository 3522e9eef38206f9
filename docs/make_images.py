"""Regenerate the pictures in docs/images/ (python docs/make_images.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from con_bench.envs.maze import ConMazeEnv
from con_bench.envs.room.env import ConRoomEnv

OUT = Path(__file__).parent / "images"
SEEDS = (0, 1, 2, 3)


def _save(name: str, rgb: np.ndarray) -> None:
    OUT.mkdir(exist_ok=True)
    cv2.imwrite(str(OUT / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    print("wrote", OUT / name)


def _best_view(env: ConMazeEnv) -> int:
    """The free pose that sees the most landmarks, for a telling first-person picture."""
    core = env.core
    layout = core.layouts[0]
    poses = np.flatnonzero(~layout.walls.ravel()[core.state_cell])
    seen = core.visible[0][poses][:, layout.landmark_cells].sum(axis=1)
    return int(poses[np.argmax(seen)])


def main() -> None:
    first_person, top_down = [], []
    for seed in SEEDS:
        env = ConMazeEnv(image_size=128, privileged=True)
        env.reset(seed=seed)
        env.core.pose[0] = _best_view(env)
        first_person.append(env.core.images(np.zeros(1, dtype=int))[0])
        top_down.append(cv2.resize(env.render_top_down(cell_pixels=16), (128, 128), interpolation=cv2.INTER_AREA))
    gap = np.full((128, 4, 3), 255, dtype=np.uint8)
    _save("maze_first_person.png", np.concatenate(sum(([im, gap] for im in first_person), [])[:-1], axis=1))
    _save("maze_top_down.png", np.concatenate(sum(([im, gap] for im in top_down), [])[:-1], axis=1))

    env = ConMazeEnv(image_size=64)
    env.reset(seed=0)
    frames = [env.step(a)[0]["image"] for a in (0, 0, 1, 0, 0, 2, 0)]
    _save("maze_64px_sequence.png", np.concatenate(frames, axis=1))
    room_images()


def _telling_room_pose(env: ConRoomEnv, rng: np.random.Generator) -> tuple[float, float, int]:
    """Of 150 random free poses, the one that shows the most items."""
    lattice = env.lattice
    free = np.flatnonzero(~lattice.blocked)
    best, best_seen = None, -1
    for cell in rng.choice(free, size=min(150, len(free)), replace=False):
        x, y = lattice.centres[cell]
        pose = (float(x), float(y), int(rng.integers(60)))
        env.set_pose(*pose)
        seen = int((env.instance_pixels() >= env.min_visible_pixels).sum())
        if seen > best_seen:
            best, best_seen = pose, seen
    return best


def room_images() -> None:
    first_person, top_down = [], []
    for seed in SEEDS:
        env = ConRoomEnv()
        env.reset(seed=seed)
        pose = _telling_room_pose(env, np.random.default_rng(seed))
        obs, _ = env.reset(seed=seed, options={"pose": pose})
        first_person.append(obs["image"])
        top = env.render_top_down(pixels_per_metre=32)
        height = 224
        top_down.append(cv2.resize(top, (round(top.shape[1] * height / top.shape[0]), height)))
        env.close()
    gap = np.full((224, 4, 3), 255, dtype=np.uint8)
    rows = [
        np.concatenate([first_person[0], gap, first_person[1]], 1),
        np.concatenate([first_person[2], gap, first_person[3]], 1),
    ]
    _save("room_first_person.png", np.concatenate([rows[0], np.full((4, rows[0].shape[1], 3), 255, np.uint8), rows[1]]))
    _save("room_top_down.png", np.concatenate(sum(([im, gap] for im in top_down), [])[:-1], axis=1))


if __name__ == "__main__":
    main()
