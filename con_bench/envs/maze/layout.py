"""Procedural 15x15 maze layouts: walls, landmarks, start pose and per-maze appearance.

Follows the generator of the paper authors' MazeWorld (see docs/envs.md): carve a few small rooms,
join every region with a randomised Kruskal spanning tree over the odd-coordinate lattice, then
knock out extra connector walls until the interior wall density falls to a per-maze target in
[0.2, 0.4], which creates loops. Everything is drawn from the caller's ``np.random.Generator``, so a
layout is a pure function of the seed.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from con_bench.errors import InvalidInput

GRID_SIZE = 15
NUM_HEADINGS = 4
# Heading h faces HEADING_DELTAS[h] = (d_row, d_col): north, east, south, west. turn_right is h + 1.
HEADING_DELTAS = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)], dtype=np.int64)
HEADING_NAMES = ("north", "east", "south", "west")

SHAPES = ("pillar", "ball", "cube", "cone")


@dataclass(frozen=True)
class Landmark:
    name: str
    rgb: tuple[int, int, int]
    shape: str


# The goal vocabulary: goal id i means LANDMARKS[i]. Colours are saturated and spaced in hue so
# they stay apart from the deliberately desaturated wall palettes; shapes add a second cue.
LANDMARKS: tuple[Landmark, ...] = (
    Landmark("red pillar", (230, 30, 30), "pillar"),
    Landmark("orange ball", (255, 140, 0), "ball"),
    Landmark("yellow cube", (245, 225, 20), "cube"),
    Landmark("lime cone", (160, 240, 40), "cone"),
    Landmark("green pillar", (20, 160, 40), "pillar"),
    Landmark("teal ball", (0, 140, 140), "ball"),
    Landmark("cyan cube", (40, 230, 240), "cube"),
    Landmark("sky-blue cone", (90, 160, 255), "cone"),
    Landmark("blue pillar", (30, 50, 230), "pillar"),
    Landmark("purple ball", (130, 40, 200), "ball"),
    Landmark("magenta cube", (235, 40, 215), "cube"),
    Landmark("pink cone", (255, 150, 195), "cone"),
    Landmark("white ball", (250, 250, 250), "ball"),
    Landmark("brown cube", (140, 80, 30), "cube"),
    Landmark("black pillar", (15, 15, 15), "pillar"),
)
NUM_LANDMARKS = len(LANDMARKS)
LANDMARK_RGB = np.array([lm.rgb for lm in LANDMARKS], dtype=np.float32)
LANDMARK_SHAPE = np.array([SHAPES.index(lm.shape) for lm in LANDMARKS], dtype=np.int64)
MIN_LANDMARKS_PER_MAZE, MAX_LANDMARKS_PER_MAZE = 6, 9

TEXTURE_SIZE = 16
WALL_PATTERNS = ("plain", "bricks", "stripes", "bands", "checker", "diagonal")


@dataclass(frozen=True)
class MazeLayout:
    walls: np.ndarray  # (GRID_SIZE, GRID_SIZE) bool, True = wall; the border is always wall
    landmark_ids: np.ndarray  # (L,) indices into LANDMARKS, distinct
    landmark_cells: np.ndarray  # (L,) flat cell indices (row * GRID_SIZE + col), distinct, free
    start_cell: int
    start_heading: int
    wall_texture: np.ndarray  # (TEXTURE_SIZE, TEXTURE_SIZE, 3) uint8
    wall_pattern: str
    floor_rgb: np.ndarray  # (3,) uint8
    ceiling_rgb: np.ndarray  # (3,) uint8

    @property
    def wall_density(self) -> float:
        return float(self.walls[1:-1, 1:-1].mean())


def generate_layout(rng: np.random.Generator, size: int = GRID_SIZE) -> MazeLayout:
    if size < 7 or size % 2 == 0:
        raise InvalidInput(f"maze size must be odd and at least 7, got {size}")
    walls = _carve_maze(rng, size)
    free_cells = np.flatnonzero(~walls.ravel())
    n_landmarks = int(rng.integers(MIN_LANDMARKS_PER_MAZE, MAX_LANDMARKS_PER_MAZE + 1))
    landmark_ids = np.sort(rng.choice(NUM_LANDMARKS, size=n_landmarks, replace=False)).astype(np.int64)
    cells = rng.choice(free_cells, size=n_landmarks + 1, replace=False).astype(np.int64)
    pattern, texture, floor_rgb, ceiling_rgb = _draw_appearance(rng)
    for array in (walls, landmark_ids, cells, texture, floor_rgb, ceiling_rgb):
        array.flags.writeable = False  # layouts are shared with agents through privileged info
    return MazeLayout(
        walls=walls,
        landmark_ids=landmark_ids,
        landmark_cells=cells[:-1],
        start_cell=int(cells[-1]),
        start_heading=int(rng.integers(NUM_HEADINGS)),
        wall_texture=texture,
        wall_pattern=pattern,
        floor_rgb=floor_rgb,
        ceiling_rgb=ceiling_rgb,
    )


def _carve_maze(rng: np.random.Generator, size: int) -> np.ndarray:
    walls = np.ones((size, size), dtype=bool)
    n = size // 2  # lattice nodes per side; node (i, j) sits at cell (2i + 1, 2j + 1)
    parent = np.arange(n * n)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(a: int, b: int) -> bool:
        ra, rb = find(a), find(b)
        if ra == rb:
            return False
        parent[rb] = ra
        return True

    walls[1::2, 1::2] = False
    for _ in range(int(rng.integers(1, 4))):
        # A room spans 2-3 lattice nodes per side; every node inside joins one region.
        h, w = (int(v) for v in rng.integers(2, 4, size=2))
        i0, j0 = int(rng.integers(0, n - h + 1)), int(rng.integers(0, n - w + 1))
        walls[2 * i0 + 1 : 2 * (i0 + h), 2 * j0 + 1 : 2 * (j0 + w)] = False
        for i in range(i0, i0 + h):
            for j in range(j0, j0 + w):
                union(i0 * n + j0, i * n + j)

    edges = [(i * n + j, i * n + j + 1) for i in range(n) for j in range(n - 1)]
    edges += [(i * n + j, (i + 1) * n + j) for i in range(n - 1) for j in range(n)]
    for k in rng.permutation(len(edges)):
        a, b = edges[k]
        if union(a, b):
            walls[(2 * (a // n) + 1 + 2 * (b // n) + 1) // 2, (2 * (a % n) + 1 + 2 * (b % n) + 1) // 2] = False

    # Connector walls sit between two lattice nodes (exactly one odd coordinate); removing them
    # adds loops without ever opening the border or the (even, even) pillars' grid structure.
    target_density = rng.uniform(0.2, 0.4)
    rows, cols = np.nonzero(walls)
    interior = (rows > 0) & (rows < size - 1) & (cols > 0) & (cols < size - 1)
    connector = interior & ((rows % 2) != (cols % 2))
    candidates = np.flatnonzero(connector)
    n_interior = (size - 2) ** 2
    n_walls = int(walls[1:-1, 1:-1].sum())
    for k in rng.permutation(candidates):
        if n_walls / n_interior <= target_density:
            break
        walls[rows[k], cols[k]] = False
        n_walls -= 1
    return walls


def _hsv_to_rgb8(h: float, s: float, v: float) -> np.ndarray:
    return np.array([round(255 * c) for c in colorsys.hsv_to_rgb(h, s, v)], dtype=np.uint8)


def _draw_appearance(rng: np.random.Generator) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    hue = float(rng.uniform())
    base = _hsv_to_rgb8(hue, rng.uniform(0.08, 0.3), rng.uniform(0.6, 0.85)).astype(np.float32)
    accent = _hsv_to_rgb8(
        (hue + rng.uniform(-0.08, 0.08)) % 1.0, rng.uniform(0.1, 0.35), rng.uniform(0.35, 0.55)
    ).astype(np.float32)
    pattern = WALL_PATTERNS[int(rng.integers(len(WALL_PATTERNS)))]
    t = TEXTURE_SIZE
    v, u = np.mgrid[0:t, 0:t]
    if pattern == "plain":
        mask = np.zeros((t, t), dtype=bool)
    elif pattern == "bricks":
        row = v // 4
        mask = (v % 4 == 0) | (((u + 4 * (row % 2)) % 8) == 0)
    elif pattern == "stripes":
        mask = (u // 2) % 2 == 0
    elif pattern == "bands":
        mask = (v // 4) % 2 == 0
    elif pattern == "checker":
        mask = ((u // 4) + (v // 4)) % 2 == 0
    else:  # diagonal
        mask = ((u + v) // 3) % 2 == 0
    texture = np.where(mask[..., None], accent, base)
    # Per-texel grain from the maze's own generator, so that plain walls still show motion as the view moves.
    texture = texture * rng.uniform(0.9, 1.1, size=(t, t, 1))
    texture = np.clip(texture, 0, 255).astype(np.uint8)
    floor_rgb = _hsv_to_rgb8(float(rng.uniform()), rng.uniform(0.05, 0.3), rng.uniform(0.3, 0.5))
    ceiling_rgb = _hsv_to_rgb8(float(rng.uniform()), rng.uniform(0.0, 0.15), rng.uniform(0.55, 0.8))
    return pattern, texture, floor_rgb, ceiling_rgb
