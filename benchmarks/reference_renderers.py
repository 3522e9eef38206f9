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
from con_bench.envs.room.raster import NEAR, Rasteriser, _background_reference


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
    and ids counted one pixel at a time. The whole frame loop is its own copy of the first version
    (culling and near-plane clipping included), so the equivalence tests check the product's loop too."""

    frame_kernel = staticmethod(lambda *args: _render_reference(*args))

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
def _render_reference(
    triangles,
    colours,
    normals,
    one_sided,
    group_start,
    group_id,
    group_sphere,
    floor_texture,
    texel,
    ceiling_height,
    ceiling_rgb,
    outside_rgb,
    eye,
    forward,
    right,
    up,
    focal,
    tan_x,
    tan_y,
    rgb,
    depth,
    ids,
):
    _background_reference(
        floor_texture,
        texel,
        ceiling_height,
        ceiling_rgb,
        outside_rgb,
        eye,
        forward,
        right,
        up,
        focal,
        rgb,
        depth,
        ids,
    )
    slack_x = math.sqrt(1.0 + tan_x * tan_x)
    slack_y = math.sqrt(1.0 + tan_y * tan_y)
    cam = np.empty((3, 3))
    poly = np.empty((4, 3))
    tri = np.empty((3, 3))
    for g in range(len(group_id)):
        dx = group_sphere[g, 0] - eye[0]
        dy = group_sphere[g, 1] - eye[1]
        dz = group_sphere[g, 2] - eye[2]
        radius = group_sphere[g, 3]
        zc = dx * forward[0] + dy * forward[1] + dz * forward[2]
        xc = dx * right[0] + dy * right[1] + dz * right[2]
        yc = dx * up[0] + dy * up[1] + dz * up[2]
        if zc + radius < NEAR or abs(xc) - radius * slack_x > zc * tan_x or abs(yc) - radius * slack_y > zc * tan_y:
            continue
        for t in range(group_start[g], group_start[g + 1]):
            if one_sided[t]:
                to_x = triangles[t, 0, 0] - eye[0]
                to_y = triangles[t, 0, 1] - eye[1]
                to_z = triangles[t, 0, 2] - eye[2]
                if normals[t, 0] * to_x + normals[t, 1] * to_y + normals[t, 2] * to_z >= 0.0:
                    continue
            n_front = 0
            for v in range(3):
                ox = triangles[t, v, 0] - eye[0]
                oy = triangles[t, v, 1] - eye[1]
                oz = triangles[t, v, 2] - eye[2]
                cam[v, 0] = ox * right[0] + oy * right[1] + oz * right[2]
                cam[v, 1] = ox * up[0] + oy * up[1] + oz * up[2]
                cam[v, 2] = ox * forward[0] + oy * forward[1] + oz * forward[2]
                if cam[v, 2] >= NEAR:
                    n_front += 1
            if n_front == 0:
                continue
            if n_front == 3:
                _draw_triangle_reference(cam, colours[t], group_id[g], focal, rgb, depth, ids)
                continue
            # Clip against the near plane (Sutherland-Hodgman): the polygon has 3 or 4 corners.
            n = 0
            for v in range(3):
                a, b = cam[v], cam[(v + 1) % 3]
                a_in, b_in = a[2] >= NEAR, b[2] >= NEAR
                if a_in:
                    poly[n] = a
                    n += 1
                if a_in != b_in:
                    s = (NEAR - a[2]) / (b[2] - a[2])
                    for c in range(3):
                        poly[n, c] = a[c] + s * (b[c] - a[c])
                    n += 1
            for k in range(1, n - 1):
                tri[0] = poly[0]
                tri[1] = poly[k]
                tri[2] = poly[k + 1]
                _draw_triangle_reference(tri, colours[t], group_id[g], focal, rgb, depth, ids)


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
