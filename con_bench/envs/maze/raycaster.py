"""Batched first-person ray casting for grid mazes.

One call renders N views at once (any mix of mazes and poses): a DDA ray march per image column
finds the wall hit, walls are textured and shaded by side and distance, and landmarks are drawn as
billboard sprites clipped against the per-column wall depth, so walls occlude them. The ray march
and the per-pixel texturing are numba kernels over all rays of all views together, the rest numpy.
The all-numpy version they replaced, which they must equal bit for bit, overrides those two steps
in a subclass beside the equivalence tests and benchmarks (benchmarks/reference_renderers.py). The
env renders every pose on a free cell once, when the maze is loaded (see core.py), so a step never
calls it.

Coordinates are (row, col) in cell units; a cell's centre is (r + 0.5, c + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from con_bench.envs.maze.layout import (
    HEADING_DELTAS,
    LANDMARK_RGB,
    LANDMARK_SHAPE,
    SHAPES,
    TEXTURE_SIZE,
)
from con_bench.errors import InvalidInput

# World sizes (width, height) of each landmark shape, in cell units; walls are 1 high, eye at 0.5.
SHAPE_SIZE = np.array([(0.36, 0.95), (0.6, 0.6), (0.52, 0.52), (0.6, 0.8)], dtype=np.float32)
assert len(SHAPE_SIZE) == len(SHAPES)
EYE_HEIGHT = 0.5
SIDE_SHADE = 0.72  # faces crossed while moving along rows are darker, so corners read clearly
VISIBILITY_RAYS = 64  # fixed, so what an expert "sees" does not depend on the image width
MIN_SPRITE_DEPTH = 0.25  # a landmark in the agent's own cell is underfoot, not drawn


def wall_brightness(depth: np.ndarray) -> np.ndarray:
    return np.clip(1.0 - depth / 20.0, 0.35, 1.0)


def sprite_brightness(depth: np.ndarray) -> np.ndarray:
    # Landmarks fade less than walls so they stay recognisable down a long corridor.
    return np.clip(1.0 - depth / 30.0, 0.6, 1.0)


@dataclass(frozen=True)
class RayHits:
    depth: np.ndarray  # (R,) perpendicular distance to the wall hit
    side: np.ndarray  # (R,) 0: hit a face crossed moving along columns, 1: along rows
    frac: np.ndarray  # (R,) position of the hit along the wall face, in [0, 1)
    seen_rays: np.ndarray | None  # (M,) ray index of every (ray, cell) pair traversed
    seen_cells: np.ndarray | None  # (M,) flat cell index, wall cells hit included


def cast_rays(
    walls: np.ndarray, scene: np.ndarray, origin: np.ndarray, direction: np.ndarray, record_cells: bool = False
) -> RayHits:
    """March R rays through ``walls[scene[i]]`` from ``origin[i]`` along ``direction[i]`` (row, col).

    The maze border must be walls, which bounds every ray.
    """
    n_rays = len(scene)
    size = walls.shape[-1]
    with np.errstate(divide="ignore"):
        delta = np.abs(1.0 / direction)  # distance along the ray between row / column boundaries
    cell = np.floor(origin).astype(np.int64)
    step = np.where(direction < 0, -1, 1)
    frac = origin - cell
    with np.errstate(invalid="ignore"):
        next_boundary = np.where(direction < 0, frac, 1.0 - frac) * delta
    next_boundary[np.isinf(delta)] = np.inf

    depth = np.empty(n_rays)
    side = np.empty(n_rays, dtype=np.int64)
    seen_rays, seen_cells = [], []
    active = np.arange(n_rays)
    if record_cells:
        seen_rays.append(active)
        seen_cells.append(cell[:, 0] * size + cell[:, 1])
    flat_walls = walls.reshape(len(walls), -1)
    while len(active):
        along_rows = next_boundary[:, 0] < next_boundary[:, 1]  # the next boundary crossed is a row's
        axis = np.where(along_rows, 0, 1)
        ar = np.arange(len(active))
        cell[ar, axis] += step[ar, axis]
        next_boundary[ar, axis] += delta[ar, axis]
        flat_cell = cell[:, 0] * size + cell[:, 1]
        if record_cells:
            seen_rays.append(active)
            seen_cells.append(flat_cell)
        hit = flat_walls[scene, flat_cell]
        if hit.any():
            h = np.flatnonzero(hit)
            depth[active[h]] = next_boundary[h, axis[h]] - delta[h, axis[h]]
            side[active[h]] = 1 - axis[h]  # crossing a row boundary = moving along rows = side 1
            keep = np.flatnonzero(~hit)  # take() with indices is several times faster than a mask
            active, cell, next_boundary, delta, step, scene = (
                a.take(keep, axis=0) for a in (active, cell, next_boundary, delta, step, scene)
            )
    # Hit position along the face: the coordinate not crossed at the hit.
    hit_point = origin + depth[:, None] * direction
    along = np.where(side == 0, hit_point[:, 0], hit_point[:, 1])
    return RayHits(
        depth=np.maximum(depth, 1e-6),
        side=side,
        frac=along - np.floor(along),
        seen_rays=np.concatenate(seen_rays) if record_cells else None,
        seen_cells=np.concatenate(seen_cells) if record_cells else None,
    )


class MazeRenderer:
    """Renders first-person views of grid mazes at a fixed resolution and field of view."""

    def __init__(self, width: int = 64, height: int = 64, fov_degrees: float = 90.0):
        if width < 8 or height < 8:
            raise InvalidInput(f"image must be at least 8x8, got {width}x{height}")
        if not 20.0 <= fov_degrees <= 150.0:
            raise InvalidInput(f"fov_degrees must be in [20, 150], got {fov_degrees}")
        self.width, self.height, self.fov_degrees = width, height, fov_degrees
        tan_half = np.tan(np.radians(fov_degrees) / 2)
        self.focal = (width / 2) / tan_half  # square pixels: the same focal length both ways
        self.column_offset = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_half  # (W,)
        self.row_centre = np.arange(height, dtype=np.float32) + 0.5  # (H,)
        ray_offsets = ((np.arange(VISIBILITY_RAYS) + 0.5) / VISIBILITY_RAYS * 2 - 1) * tan_half
        self._visibility_offset = ray_offsets

    def background(self, floor_rgb: np.ndarray, ceiling_rgb: np.ndarray) -> np.ndarray:
        """(H, 3) float32 ceiling-then-floor column, dimmed toward the horizon like the walls."""
        horizon = self.height / 2
        distance_to_horizon = np.abs(self.row_centre - horizon)
        depth = EYE_HEIGHT * self.focal / np.maximum(distance_to_horizon, 1e-3)
        rgb = np.where((self.row_centre < horizon)[:, None], ceiling_rgb, floor_rgb).astype(np.float32)
        return (rgb * wall_brightness(depth)[:, None]).astype(np.float32)

    def _rays(self, cells: np.ndarray, headings: np.ndarray, offsets: np.ndarray, grid_size: int):
        origin = np.stack([cells // grid_size, cells % grid_size], axis=-1) + 0.5  # (N, 2)
        forward = HEADING_DELTAS[headings].astype(np.float64)  # (N, 2)
        right = np.stack([forward[:, 1], -forward[:, 0]], axis=-1)
        direction = forward[:, None, :] + right[:, None, :] * offsets[None, :, None]  # (N, K, 2)
        k = len(offsets)
        return np.repeat(origin, k, axis=0), direction.reshape(-1, 2), origin, forward, right

    def visible_cells(self, walls: np.ndarray, cells: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """(N, n_cells) bool: cells a camera ray passes through or stops at, own cell included."""
        n = len(cells)
        ray_origin, ray_dir, _, _, _ = self._rays(cells, headings, self._visibility_offset, walls.shape[-1])
        scene = np.repeat(np.arange(n), VISIBILITY_RAYS)
        hits = cast_rays(walls, scene, ray_origin, ray_dir, record_cells=True)
        seen = np.zeros((n, walls.shape[-2] * walls.shape[-1]), dtype=bool)
        seen[hits.seen_rays // VISIBILITY_RAYS, hits.seen_cells] = True
        return seen

    def render(
        self,
        walls: np.ndarray,  # (N, S, S) bool
        textures: np.ndarray,  # (N, T, T, 3) uint8
        backgrounds: np.ndarray,  # (N, H, 3) float32, from background()
        landmark_ids: np.ndarray,  # (N, L) vocabulary ids, -1 = no landmark in this slot
        landmark_cells: np.ndarray,  # (N, L) flat cells
        cells: np.ndarray,  # (N,) flat camera cells
        headings: np.ndarray,  # (N,)
    ) -> np.ndarray:
        n, w, h = len(cells), self.width, self.height
        grid = walls.shape[-1]
        ray_origin, ray_dir, origin, forward, right = self._rays(cells, headings, self.column_offset, grid)
        scene = np.repeat(np.arange(n), w)
        ray_depth, ray_side, ray_frac = self.march_rays(walls, scene, ray_origin, ray_dir)
        depth = ray_depth.reshape(n, w)

        # Walls: each column is one textured vertical strip centred on the horizon, whose texel row
        # at image row i is (i + 0.5 - top) * texels_per_pixel in float32 (both paths alike).
        half_height = (0.5 * self.focal / depth).astype(np.float32)  # wall is 1 high, eye at 0.5
        top = h / 2 - half_height  # (N, W)
        texels_per_pixel = TEXTURE_SIZE / (2 * half_height)
        tex_col = np.minimum((ray_frac * TEXTURE_SIZE).astype(np.int64), TEXTURE_SIZE - 1).reshape(n, w)
        shade = (wall_brightness(depth) * np.where(ray_side.reshape(n, w) == 1, SIDE_SHADE, 1.0)).astype(np.float32)
        image = self.compose(top, texels_per_pixel, textures, tex_col, shade, backgrounds)
        self._draw_landmarks(image, landmark_ids, landmark_cells, origin, forward, right, depth, grid)
        return image

    def march_rays(self, walls, scene, ray_origin, ray_dir) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each ray's wall hit: depth, side (0: a row face) and position along the face, flat over all views."""
        n = len(ray_origin)
        depth, side, frac = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n)
        flat_walls = np.ascontiguousarray(walls, dtype=np.bool_).reshape(len(walls), -1)
        _march(flat_walls, walls.shape[-1], scene, ray_origin, np.ascontiguousarray(ray_dir), depth, side, frac)
        return depth, side, frac

    def compose(self, top, texels_per_pixel, textures, tex_col, shade, backgrounds) -> np.ndarray:
        """(N, H, W, 3) uint8 views: each column's shaded wall strip over the background."""
        image = np.empty((len(top), self.height, self.width, 3), dtype=np.uint8)
        _compose(
            top,
            texels_per_pixel,
            self.row_centre,
            np.ascontiguousarray(textures, dtype=np.uint8),
            tex_col,
            shade,
            backgrounds.astype(np.uint8),
            image,
        )
        return image

    def _draw_landmarks(self, image, landmark_ids, landmark_cells, origin, forward, right, column_depth, grid):
        n, h, w = image.shape[:3]
        lm_pos = np.stack([landmark_cells // grid, landmark_cells % grid], axis=-1) + 0.5  # (N, L, 2)
        rel = lm_pos - origin[:, None, :]
        depth = np.einsum("nlk,nk->nl", rel, forward)
        lateral = np.einsum("nlk,nk->nl", rel, right)
        present = (landmark_ids >= 0) & (depth > MIN_SPRITE_DEPTH)
        if not present.any():
            return
        view, slot = np.nonzero(present)
        ids = landmark_ids[view, slot]
        d = depth[view, slot]
        shape = LANDMARK_SHAPE[ids]
        size_w = np.maximum(self.focal * SHAPE_SIZE[shape, 0] / d, 1.0)
        size_h = np.maximum(self.focal * SHAPE_SIZE[shape, 1] / d, 1.0)
        centre_x = w / 2 + self.focal * lateral[view, slot] / d
        bottom = h / 2 + self.focal * EYE_HEIGHT / d
        first = np.clip(np.ceil(centre_x - size_w / 2 - 0.5), 0, w).astype(np.int64)
        last = np.clip(np.ceil(centre_x + size_w / 2 - 0.5), 0, w).astype(np.int64)  # exclusive
        count = last - first
        # Depth rank within each view (0 = farthest), so nearer landmarks are painted over farther.
        order = np.lexsort((-d, view))
        rank = np.empty_like(order)
        starts = np.searchsorted(view[order], view[order])
        rank[order] = np.arange(len(order)) - starts

        sprite = np.repeat(np.arange(len(view)), count)  # one entry per covered image column
        if not len(sprite):
            return
        column = first[sprite] + (np.arange(len(sprite)) - np.repeat(np.cumsum(count) - count, count))
        unoccluded = d[sprite] < column_depth[view[sprite], column]
        sprite, column = sprite[unoccluded], column[unoccluded]
        u = (column + 0.5 - centre_x[sprite]) / size_w[sprite]  # across, in [-0.5, 0.5]
        v = (bottom[sprite, None] - self.row_centre[None, :]) / size_h[sprite, None]  # up, (C, H)
        covered, light = _shape_mask(shape[sprite], u[:, None], v)
        colour = LANDMARK_RGB[ids[sprite]] * sprite_brightness(d[sprite])[:, None]  # (C, 3)
        for r in range(int(rank.max()) + 1):
            sel = np.flatnonzero(rank[sprite] == r)
            ci, row = np.nonzero(covered[sel])
            s = sel[ci]
            image[view[sprite[s]], row, column[s]] = (colour[s] * light[s, row][:, None]).astype(np.uint8)


@numba.njit(cache=True)
def _axis_setup(o, d):
    """(first cell, step, distance between boundaries, distance to the first boundary) on one axis."""
    cell = int(math.floor(o))
    if d == 0.0:
        return cell, 1, math.inf, math.inf
    delta = abs(1.0 / d)
    frac = o - cell
    return cell, (-1 if d < 0 else 1), delta, (frac if d < 0 else 1.0 - frac) * delta


@numba.njit(cache=True)
def _march(flat_walls, size, scene, origin, direction, depth, side, frac):
    """``cast_rays`` without cell recording, one ray at a time: the same DDA in the same float64
    operations, so depth, side and frac are bit-for-bit those of the numpy march."""
    for r in range(len(scene)):
        row, step_row, delta_row, next_row = _axis_setup(origin[r, 0], direction[r, 0])
        col, step_col, delta_col, next_col = _axis_setup(origin[r, 1], direction[r, 1])
        walls = flat_walls[scene[r]]
        while True:
            if next_row < next_col:  # crossing a row boundary: moving along rows, side 1
                row += step_row
                next_row += delta_row
                if walls[row * size + col]:
                    hit = next_row - delta_row
                    side[r] = 1
                    along = origin[r, 1] + hit * direction[r, 1]
                    break
            else:
                col += step_col
                next_col += delta_col
                if walls[row * size + col]:
                    hit = next_col - delta_col
                    side[r] = 0
                    along = origin[r, 0] + hit * direction[r, 0]
                    break
        depth[r] = max(hit, 1e-6)
        frac[r] = along - math.floor(along)


@numba.njit(cache=True)
def _compose(top, texels_per_pixel, row_centre, textures, tex_col, shade, backgrounds, image):
    """Fill ``image`` (N, H, W, 3): each column's shaded texture strip where the wall covers the row,
    the background elsewhere. The reference's palette gather in one pass, with the same float32
    arithmetic (no fastmath), so the pixels are bit-for-bit equal."""
    n, h, w = image.shape[0], image.shape[1], image.shape[2]
    texture_size = textures.shape[1]
    strips = np.empty((w, texture_size, 3), dtype=np.uint8)
    for v in range(n):
        for j in range(w):
            for t in range(texture_size):
                for c in range(3):
                    strips[j, t, c] = np.uint8(np.float32(textures[v, t, tex_col[v, j], c]) * shade[v, j])
        for i in range(h):
            row = row_centre[i]
            for j in range(w):
                tex_row = (row - top[v, j]) * texels_per_pixel[v, j]
                if tex_row >= 0 and tex_row < texture_size:
                    t = int(tex_row)
                    for c in range(3):
                        image[v, i, j, c] = strips[j, t, c]
                else:
                    for c in range(3):
                        image[v, i, j, c] = backgrounds[v, i, c]


def _shape_mask(shape: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coverage and shading of each shape at sprite coordinates u (across) and v (up, 0..1)."""
    inside_box = (v >= 0) & (v < 1) & (np.abs(u) <= 0.5)
    radial = (2 * u) ** 2 + (2 * v - 1) ** 2
    pillar, ball, cube, cone = (shape[:, None] == SHAPES.index(s) for s in SHAPES)
    covered = inside_box & np.where(ball, radial <= 1.0, np.where(cone, np.abs(2 * u) <= 1.0 - v, True))
    round_shade = np.sqrt(np.clip(1.0 - (2 * u) ** 2, 0.0, 1.0))
    light = np.select(
        [pillar, ball, cube],
        [0.6 + 0.4 * round_shade, 0.5 + 0.5 * np.sqrt(np.clip(1.0 - radial, 0.0, 1.0)), np.where(v > 0.82, 1.0, 0.8)],
        default=0.65 + 0.35 * (1.0 - np.abs(2 * u)),
    )
    return covered & (pillar | ball | cube | cone), light.astype(np.float32)
