"""Rendering on hand-built mazes: occlusion, distance shading, visibility."""

import numpy as np

from con_bench.envs.maze.layout import GRID_SIZE, LANDMARKS
from con_bench.envs.maze.raycaster import SIDE_SHADE, MazeRenderer, cast_rays

EAST, WEST = 1, 3
RED_PILLAR = 0


def _corridor():
    """Row 7 is a corridor from column 1 to 13; row 5 holds a pocket hidden behind row 6's wall."""
    walls = np.ones((GRID_SIZE, GRID_SIZE), dtype=bool)
    walls[7, 1:14] = False
    walls[5, 8:12] = False
    return walls


def _render(renderer, walls, landmarks, cell, heading):
    n = 1
    ids = np.full((n, 9), -1)
    cells = np.zeros((n, 9), dtype=int)
    for i, (landmark_id, landmark_cell) in enumerate(landmarks):
        ids[0, i], cells[0, i] = landmark_id, landmark_cell
    texture = np.full((1, 16, 16, 3), 150, dtype=np.uint8)
    background = renderer.background(np.array([40, 40, 40]), np.array([90, 90, 90]))[None]
    return renderer.render(walls[None], texture, background, ids, cells, np.array([cell]), np.array([heading]))[0]


def _has_colour(image, rgb):
    """Some pixel has the landmark's colour up to distance dimming and shading."""
    pixels = image.reshape(-1, 3).astype(float)
    rgb = np.array(rgb, dtype=float)
    norm = np.linalg.norm(pixels, axis=1) + 1e-9
    cosine = pixels @ rgb / (norm * np.linalg.norm(rgb))
    return bool(((cosine > 0.995) & (norm > 0.3 * np.linalg.norm(rgb))).any())


def test_landmark_down_the_corridor_is_visible_and_one_behind_a_wall_is_not():
    renderer = MazeRenderer(64, 64)
    walls = _corridor()
    start = 7 * GRID_SIZE + 1
    empty = _render(renderer, walls, [], start, EAST)
    far = _render(renderer, walls, [(RED_PILLAR, 7 * GRID_SIZE + 12)], start, EAST)
    hidden = _render(renderer, walls, [(RED_PILLAR, 5 * GRID_SIZE + 10)], start, EAST)
    behind = _render(renderer, walls, [(RED_PILLAR, 7 * GRID_SIZE + 12)], start, WEST)
    assert _has_colour(far, LANDMARKS[RED_PILLAR].rgb)
    assert not np.array_equal(far, empty)
    np.testing.assert_array_equal(hidden, empty)  # occluded by the wall between rows 5 and 7
    assert not _has_colour(behind, LANDMARKS[RED_PILLAR].rgb)


def test_adjacent_wall_fills_the_view_and_far_walls_are_darker():
    renderer = MazeRenderer(64, 64)
    walls = _corridor()
    start = 7 * GRID_SIZE + 1
    facing_wall = _render(renderer, walls, [], start, WEST)
    background = renderer.background(np.array([40, 40, 40]), np.array([90, 90, 90]))
    assert not np.any(np.all(facing_wall[:, 32] == background.astype(np.uint8), axis=-1))
    down_corridor = _render(renderer, walls, [], start, EAST)
    near = facing_wall[32, 32].astype(int).sum()
    far = down_corridor[32, 32].astype(int).sum()  # the end wall, 12.5 cells away
    assert far < near * 0.75


def test_sides_are_shaded_differently():
    renderer = MazeRenderer(64, 64)
    walls = _corridor()
    start = 7 * GRID_SIZE + 1
    # Both walls are half a cell away and share the texture; only the face orientation differs.
    column_face = _render(renderer, walls, [], start, WEST)[32, 32].astype(float)
    row_face = _render(renderer, walls, [], start, 0)[32, 32].astype(float)  # facing north
    np.testing.assert_allclose(row_face / column_face, SIDE_SHADE, atol=0.02)


def test_ray_geometry():
    walls = _corridor()[None]
    origin = np.array([[7.5, 1.5], [7.5, 1.5], [7.5, 3.5]])
    direction = np.array([[0.0, 1.0], [-1.0, 0.0], [-1.0, 1.0]])
    hits = cast_rays(walls, np.zeros(3, dtype=int), origin, direction)
    np.testing.assert_allclose(hits.depth, [12.5, 0.5, 0.5])
    assert hits.side.tolist() == [0, 1, 1]
    np.testing.assert_allclose(hits.frac, [0.5, 0.5, 0.0], atol=1e-9)


def test_visible_cells_follow_line_of_sight():
    renderer = MazeRenderer(64, 64)
    walls = _corridor()
    start = 7 * GRID_SIZE + 1
    seen = renderer.visible_cells(walls[None], np.array([start]), np.array([EAST]))[0]
    corridor = [7 * GRID_SIZE + c for c in range(1, 14)]
    assert seen[corridor].all()
    assert seen[7 * GRID_SIZE + 14]  # the end wall is seen
    pocket = [5 * GRID_SIZE + c for c in range(8, 12)]
    assert not seen[pocket].any()
    behind = renderer.visible_cells(walls[None], np.array([start + 5]), np.array([WEST]))[0]
    assert not behind[7 * GRID_SIZE + 12]


def test_batched_render_equals_one_by_one():
    renderer = MazeRenderer(32, 24, fov_degrees=70)
    walls = np.stack([_corridor(), _corridor()])
    walls[1, 7, 9] = True
    ids = np.array([[RED_PILLAR, 1] + [-1] * 7, [2, -1] + [-1] * 7])
    cells = np.array([[7 * 15 + 9, 7 * 15 + 12] + [0] * 7, [7 * 15 + 5, 0] + [0] * 7])
    textures = np.random.default_rng(0).integers(0, 255, size=(2, 16, 16, 3), dtype=np.uint8)
    bg = np.stack([renderer.background(np.array([10, 20, 30]), np.array([200, 100, 0]))] * 2)
    poses = (np.array([7 * 15 + 2, 7 * 15 + 3]), np.array([EAST, EAST]))
    both = renderer.render(walls, textures, bg, ids, cells, *poses)
    for i in range(2):
        one = renderer.render(
            walls[i : i + 1],
            textures[i : i + 1],
            bg[i : i + 1],
            ids[i : i + 1],
            cells[i : i + 1],
            poses[0][i : i + 1],
            poses[1][i : i + 1],
        )
        np.testing.assert_array_equal(both[i], one[0])
    assert both.shape == (2, 24, 32, 3)
