from collections import deque

import numpy as np
import pytest

from con_bench.envs.maze.layout import GRID_SIZE, LANDMARKS, generate_layout


def _reachable(walls, start):
    seen, queue = {start}, deque([start])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (r + dr, c + dc)
            if not walls[n] and n not in seen:
                seen.add(n)
                queue.append(n)
    return seen


@pytest.mark.parametrize("seed", range(40))
def test_layout_rules(seed):
    layout = generate_layout(np.random.default_rng(seed))
    walls = layout.walls
    assert walls.shape == (GRID_SIZE, GRID_SIZE)
    assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
    assert 0.15 <= layout.wall_density <= 0.42
    free = {tuple(rc) for rc in np.argwhere(~walls)}
    start = divmod(layout.start_cell, GRID_SIZE)
    assert _reachable(walls, start) == free  # one connected region
    n_edges = sum(1 for r, c in free for n in ((r + 1, c), (r, c + 1)) if n in free)
    assert n_edges > len(free) - 1  # more edges than a tree: loops exist
    assert 6 <= len(layout.landmark_ids) <= 9
    assert len(set(layout.landmark_ids.tolist())) == len(layout.landmark_ids)
    assert all(0 <= i < len(LANDMARKS) for i in layout.landmark_ids)
    cells = layout.landmark_cells.tolist()
    assert len(set(cells)) == len(cells)
    assert all(not walls.ravel()[c] for c in cells)
    assert layout.start_cell not in cells


def test_vocabulary_is_distinct():
    assert len(LANDMARKS) >= 12
    assert len({lm.name for lm in LANDMARKS}) == len(LANDMARKS)
    rgb = np.array([lm.rgb for lm in LANDMARKS], dtype=float)
    gaps = np.linalg.norm(rgb[:, None] - rgb[None], axis=-1) + np.eye(len(rgb)) * 1e9
    assert gaps.min() > 45  # no two landmark colours are near-duplicates


def test_layouts_are_read_only():
    layout = generate_layout(np.random.default_rng(0))
    with pytest.raises(ValueError):
        layout.walls[1, 1] = True


def test_rejects_bad_sizes():
    with pytest.raises(ValueError, match="odd"):
        generate_layout(np.random.default_rng(0), size=14)
