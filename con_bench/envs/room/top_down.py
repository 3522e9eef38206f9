"""A top-down map of a ConRoom house for humans and docs: floors, walls, item footprints in their
colours (the current goal's instances outlined in red), and the agent with its view direction."""

from __future__ import annotations

import cv2
import numpy as np

from con_bench.envs.map_cache import StaticLayers
from con_bench.envs.room.catalog import CATEGORIES
from con_bench.envs.room.layout import HouseLayout
from con_bench.envs.room.meshes import object_mesh
from con_bench.envs.room.scene import floor_texture

WALL_RGB = (40, 40, 40)
ITEM_RGB = (30, 30, 30)
GOAL_RGB = (230, 60, 40)
AGENT_RGB = (20, 160, 60)


def map_point(layout: HouseLayout, x: float, y: float, pixels_per_metre: int = 40) -> tuple[int, int]:
    """The pixel (x, y) of floor point (x, y) on ``render_top_down``'s map (its rows run north to south)."""
    height = int(round(layout.size[1] * pixels_per_metre))
    return int(round(x * pixels_per_metre)), height - 1 - int(round(y * pixels_per_metre))


def render_top_down(
    layout: HouseLayout, x: float, y: float, yaw: float, goal: int, pixels_per_metre: int = 40
) -> np.ndarray:
    image = _static_maps(layout, goal, pixels_per_metre).copy()
    centre = _pixel(x, y, pixels_per_metre)
    cv2.circle(image, centre, max(2, int(0.2 * pixels_per_metre)), AGENT_RGB, -1)
    tip = _pixel(x + 0.45 * np.cos(yaw), y + 0.45 * np.sin(yaw), pixels_per_metre)
    cv2.line(image, centre, tip, AGENT_RGB, 2)
    return np.ascontiguousarray(image[::-1])  # y grows upwards on the map


def _pixel(x: float, y: float, pixels_per_metre: int) -> tuple[int, int]:
    return int(round(x * pixels_per_metre)), int(round(y * pixels_per_metre))


def render_map(layout: HouseLayout, goal: int, pixels_per_metre: int = 40) -> np.ndarray:
    """``render_top_down`` without the agent and not yet flipped (its rows run south to north)."""
    width, depth = layout.size
    w, h = int(round(width * pixels_per_metre)), int(round(depth * pixels_per_metre))
    image = cv2.resize(floor_texture(layout), (w, h), interpolation=cv2.INTER_AREA)

    def px(px_x: float, px_y: float) -> tuple[int, int]:
        return _pixel(px_x, px_y, pixels_per_metre)

    for item in sorted(layout.items, key=lambda i: i.position[2]):  # table tops drawn over tables
        x0, y0, x1, y1 = item.footprint
        fill = item.colours[0] if item.colours else object_mesh(CATEGORIES[item.category]).face_colours.mean(0)
        cv2.rectangle(image, px(x0, y0), px(x1, y1), tuple(int(c) for c in fill), -1)
        cv2.rectangle(
            image,
            px(x0, y0),
            px(x1, y1),
            GOAL_RGB if item.category == goal else ITEM_RGB,
            2 if item.category == goal else 1,
        )
    for wall in layout.walls:
        x0, y0, x1, y1 = wall.box
        cv2.rectangle(image, px(max(x0, 0), max(y0, 0)), px(min(x1, width), min(y1, depth)), WALL_RGB, -1)
    return image


_static_maps = StaticLayers(render_map)
