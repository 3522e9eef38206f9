"""The renderers' first versions: the specification the fast kernels must equal bit for bit.

Kept beside the equivalence tests (tests/test_speed_equivalence.py) and the speed benchmarks
(env_throughput.py, room_throughput.py, video_speed.py) that use them, not in the package: a
product module carries no path only a test takes. Each is a subclass of the product's renderer that
replaces the steps the fast kernels sped up; ``reference_renderer(env)`` swaps one into an env for
the length of a ``with`` block (the renderer object stays the same, so every house or maze of the env
follows), and ``full_redraws()`` draws every top-down map anew instead of from its cached layer.

Import it as ``benchmarks.reference_renderers`` from the repository root (the tests do), or as
``reference_renderers`` from a script in this folder.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from unittest import mock

import numba
import numpy as np

from con_bench.envs.map_cache import StaticLayers
from con_bench.envs.maze.layout import TEXTURE_SIZE
from con_bench.envs.maze.raycaster import MazeRenderer, cast_rays
from con_bench.envs.room.raster import Rasteriser, _background_reference


class ReferenceMazeRenderer(MazeRenderer):
    """The all-numpy ConMaze renderer: the DDA of ``cast_rays`` and a palette gather per pixel."""

    def march_rays(self, walls, scene, ray_origin, ray_dir):
        hits = cast_rays(walls, scene, ray_origin, ray_dir)
        return hits.depth, hits.side, hits.frac

    def compose(self, top, texels_per_pixel, textures, tex_col, shade, backgrounds) -> np.ndarray:
        # Every pixel is looked up in a per-view palette holding each column's shaded texture strip
        # followed by the background column: one integer index pass and one gather.
        n, w, h = len(top), self.width, self.height
        column_base = (np.arange(w, dtype=np.int32) * TEXTURE_SIZE)[None, None, :]
        background_base = (w * TEXTURE_SIZE + np.arange(h, dtype=np.int32))[None, :, None]
        strips = textures[np.arange(n)[:, None], :, tex_col]  # (N, W, T, 3), small: W * T per view
        strips = (strips * shade[:, :, None, None]).astype(np.uint8)
        tex_row = (self.row_centre[None, :, None] - top[:, None, :]) * texels_per_pixel[:, None, :]  # (N, H, W)
        inside = (tex_row >= 0) & (tex_row < TEXTURE_SIZE)
        palette_size = w * TEXTURE_SIZE + h
        pixel = np.where(
            inside,
            column_base + tex_row.astype(np.int32),
            background_base,
        )
        pixel += (np.arange(n, dtype=np.int32) * palette_size)[:, None, None]
        palette = np.concatenate([strips.reshape(n, w * TEXTURE_SIZE, 3), backgrounds.astype(np.uint8)], axis=1)
        # Gathering 3-byte items as one opaque dtype is ~7x faster than fancy-indexing (M, 3) rows.
        rgb_items = palette.reshape(-1, 3).view(np.dtype((np.void, 3))).ravel()
        return np.take(rgb_items, pixel).view(np.uint8).reshape(n, h, w, 3)


class ReferenceRasteriser(Rasteriser):
    """ConRoom's first kernels: the background ray by ray, each triangle over its whole bounding box,
    and ids counted one pixel at a time."""

    def draw_background(self, scene, eye, forward, right, up) -> None:
        _background_reference(
            scene.floor_texture,
            scene.texel,
            scene.ceiling_height,
            scene.ceiling_rgb,
            scene.outside_rgb,
            eye,
            forward,
            right,
            up,
            self.camera.focal,
            self.rgb,
            self.depth,
            self.ids,
        )

    def draw_triangles(self, scene, triangles, sources, groups) -> None:
        _draw_triangles_reference(
            triangles, sources, groups, scene.colours, scene.group_id, self.camera.focal, self.rgb, self.depth, self.ids
        )

    def id_counts(self, ids: np.ndarray, n: int) -> np.ndarray:
        return id_counts_reference(ids, n)


@numba.njit(cache=True)
def id_counts_reference(ids, n):
    counts = np.zeros(n, dtype=np.int64)
    flat = ids.ravel()
    for k in range(flat.size):
        counts[flat[k]] += 1
    return counts


@numba.njit(cache=True)
def _draw_triangle_reference(p, colour, tri_id, focal, rgb, depth, ids):
    """Rasterise one camera-space triangle p (3, 3), already in front of the near plane."""
    height, width = depth.shape
    cx, cy = width / 2.0, height / 2.0
    sx0 = cx + focal * p[0, 0] / p[0, 2]
    sy0 = cy - focal * p[0, 1] / p[0, 2]
    sx1 = cx + focal * p[1, 0] / p[1, 2]
    sy1 = cy - focal * p[1, 1] / p[1, 2]
    sx2 = cx + focal * p[2, 0] / p[2, 2]
    sy2 = cy - focal * p[2, 1] / p[2, 2]
    area = (sx1 - sx0) * (sy2 - sy0) - (sx2 - sx0) * (sy1 - sy0)
    if abs(area) < 1e-12:
        return
    iz0, iz1, iz2 = 1.0 / p[0, 2], 1.0 / p[1, 2], 1.0 / p[2, 2]
    x_lo = max(int(math.floor(min(sx0, min(sx1, sx2)) - 0.5)), 0)
    x_hi = min(int(math.ceil(max(sx0, max(sx1, sx2)) - 0.5)), width - 1)
    y_lo = max(int(math.floor(min(sy0, min(sy1, sy2)) - 0.5)), 0)
    y_hi = min(int(math.ceil(max(sy0, max(sy1, sy2)) - 0.5)), height - 1)
    inv_area = 1.0 / area
    r, g, b = np.uint8(colour[0]), np.uint8(colour[1]), np.uint8(colour[2])
    for i in range(y_lo, y_hi + 1):
        py = i + 0.5
        for j in range(x_lo, x_hi + 1):
            px = j + 0.5
            w0 = ((sx1 - px) * (sy2 - py) - (sx2 - px) * (sy1 - py)) * inv_area
            w1 = ((sx2 - px) * (sy0 - py) - (sx0 - px) * (sy2 - py)) * inv_area
            w2 = 1.0 - w0 - w1
            if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                continue
            z = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
            if z < depth[i, j]:
                depth[i, j] = z
                ids[i, j] = tri_id
                rgb[i, j, 0] = r
                rgb[i, j, 1] = g
                rgb[i, j, 2] = b


@numba.njit(cache=True)
def _draw_triangles_reference(triangles, sources, groups, colours, group_id, focal, rgb, depth, ids):
    for k in range(len(triangles)):
        _draw_triangle_reference(triangles[k], colours[sources[k]], group_id[groups[k]], focal, rgb, depth, ids)


@contextmanager
def reference_renderer(env) -> Iterator[None]:
    """Render ``env`` (ConMaze-v0 or ConRoom-v0, single or vector, wrapped or not) with the reference
    renderer inside the block. ConMaze renders a maze's views when it is loaded: reset inside it."""
    core = getattr(env.unwrapped, "core", None)
    renderer = core.renderer if core is not None else env.unwrapped.rasteriser
    with swapped(renderer):
        yield


@contextmanager
def swapped(renderer: MazeRenderer | Rasteriser) -> Iterator[None]:
    """``renderer`` (a MazeRenderer or a Rasteriser) renders as its reference inside the block."""
    reference = ReferenceMazeRenderer if isinstance(renderer, MazeRenderer) else ReferenceRasteriser
    before, renderer.__class__ = renderer.__class__, reference
    try:
        yield
    finally:
        renderer.__class__ = before


@contextmanager
def full_redraws() -> Iterator[None]:
    """Every top-down map drawn in full on every call, as before maps had a cached static layer."""
    with mock.patch.object(StaticLayers, "__call__", lambda layers, layout, *args: layers.draw(layout, *args)):
        yield
