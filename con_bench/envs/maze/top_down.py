"""Top-down map of a maze for humans and docs (not an observation)."""

from __future__ import annotations

import cv2
import numpy as np

from con_bench.envs.map_cache import StaticLayers
from con_bench.envs.maze.layout import GRID_SIZE, HEADING_DELTAS, LANDMARKS, NUM_HEADINGS, MazeLayout


def map_point(pose: int, cell_pixels: int = 16) -> tuple[int, int]:
    """The agent's pixel (x, y) on ``render_top_down``'s map for ``pose``."""
    cell = pose // NUM_HEADINGS
    return int((cell % GRID_SIZE + 0.5) * cell_pixels), int((cell // GRID_SIZE + 0.5) * cell_pixels)


def render_top_down(layout: MazeLayout, pose: int, goal: int | None = None, cell_pixels: int = 16) -> np.ndarray:
    """RGB (15 * cell_pixels, 15 * cell_pixels, 3): walls in the maze's wall colour, landmarks as
    discs (the current goal ringed in white), the agent as a triangle pointing along its heading."""
    image = _static_maps(layout, goal, cell_pixels).copy()
    _draw_agent(image, pose, cell_pixels)
    return image


def render_map(layout: MazeLayout, goal: int | None = None, cell_pixels: int = 16) -> np.ndarray:
    """``render_top_down`` without the agent: what stays put while the agent seeks one goal."""
    c = cell_pixels
    size = GRID_SIZE * c
    wall_rgb = layout.wall_texture.reshape(-1, 3).mean(axis=0)
    cells = np.where(layout.walls[..., None], wall_rgb, layout.floor_rgb.astype(np.float64))
    image = np.ascontiguousarray(np.repeat(np.repeat(cells, c, axis=0), c, axis=1).astype(np.uint8))
    image[::c, :] = image[::c, :] * 0.8
    image[:, ::c] = image[:, ::c] * 0.8
    for landmark_id, cell in zip(layout.landmark_ids, layout.landmark_cells):
        centre = (int((cell % GRID_SIZE + 0.5) * c), int((cell // GRID_SIZE + 0.5) * c))
        cv2.circle(image, centre, max(2, int(c * 0.38)), LANDMARKS[landmark_id].rgb, -1, cv2.LINE_AA)
        if goal is not None and landmark_id == goal:
            cv2.circle(image, centre, max(3, int(c * 0.48)), (255, 255, 255), max(1, c // 10), cv2.LINE_AA)
    assert image.shape == (size, size, 3)
    return image


_static_maps = StaticLayers(render_map)


def _draw_agent(image: np.ndarray, pose: int, c: int) -> None:
    cell, heading = pose // NUM_HEADINGS, pose % NUM_HEADINGS
    centre = np.array([cell % GRID_SIZE + 0.5, cell // GRID_SIZE + 0.5]) * c
    forward = HEADING_DELTAS[heading][::-1].astype(np.float64)  # (x, y) in image coordinates
    side = np.array([-forward[1], forward[0]])
    tip, back = centre + forward * c * 0.4, centre - forward * c * 0.3
    triangle = np.array([tip, back + side * c * 0.3, back - side * c * 0.3]).astype(np.int32)
    cv2.fillPoly(image, [triangle], (250, 250, 250), cv2.LINE_AA)
    cv2.polylines(image, [triangle], True, (20, 20, 20), 1, cv2.LINE_AA)
