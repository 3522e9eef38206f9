"""The compiled fast paths render exactly what the reference paths render, bit for bit.

ConMaze's renderer (the all-numpy ray march and palette gather) and ConRoom's rasteriser (the first
kernels) are kept, in benchmarks/reference_renderers.py, as the specification; the fast paths only
skip or hoist work whose result is known, so every frame,
depth map, instance mask and info must match exactly, not within a tolerance.
"""

import math
from contextlib import nullcontext

import numpy as np
import pytest

from benchmarks.reference_renderers import _draw_triangle_reference, id_counts_reference, reference_renderer, swapped
from con_bench.envs.maze.core import ConMazeCore
from con_bench.envs.maze.layout import GRID_SIZE
from con_bench.envs.maze.raycaster import _march, cast_rays
from con_bench.envs.room import raster
from con_bench.envs.room.env import ConRoomEnv
from con_bench.envs.room.navigation import heading_yaw


# -- ConMaze ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "image_size, fov",
    [((64, 64), 90.0), ((24, 33), 70.0)],  # an odd width puts a ray straight along the heading
)
def test_maze_views_equal_the_numpy_reference(image_size, fov):
    seeds = [0, 1, 2, 3, 4, 5]
    tables = []
    for reference in (True, False):
        core = ConMazeCore(len(seeds), image_size, fov, 500, 5000, False, track_visibility=True)
        with swapped(core.renderer) if reference else nullcontext():
            core.load(np.arange(len(seeds)), [np.random.default_rng(s) for s in seeds])
        tables.append((core.views.copy(), core.visible.copy(), core.walls.copy()))
    (ref_views, ref_visible, walls), (views, visible, _) = tables
    free = ~walls.reshape(len(seeds), -1)[:, np.arange(ref_views.shape[1]) // 4]
    assert free.sum() > 100 * len(seeds) and ref_views[free].any()  # the comparison covers real views
    np.testing.assert_array_equal(views, ref_views)
    np.testing.assert_array_equal(visible, ref_visible)


def test_maze_march_equals_cast_rays_on_random_rays():
    rng = np.random.default_rng(7)
    walls = rng.random((4, GRID_SIZE, GRID_SIZE)) < 0.35
    walls[:, [0, -1], :] = walls[:, :, [0, -1]] = True
    n = 4000
    scene = rng.integers(len(walls), size=n)
    origin = rng.uniform(1.0, GRID_SIZE - 1.0, size=(n, 2))
    direction = rng.normal(size=(n, 2))
    direction[:300, 0] = 0.0  # rays along a grid axis: one delta is infinite
    direction[300:600, 1] = -0.0
    expected = cast_rays(walls, scene, origin, direction)
    depth, side, frac = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n)
    _march(walls.reshape(len(walls), -1), GRID_SIZE, scene, origin, direction, depth, side, frac)
    np.testing.assert_array_equal(depth, expected.depth)
    np.testing.assert_array_equal(side, expected.side)
    np.testing.assert_array_equal(frac, expected.frac)


# -- ConRoom ------------------------------------------------------------------------------------
def _frames(env, poses, reference):
    out = []
    with reference_renderer(env) if reference else nullcontext():
        for x, y, heading in poses:
            rgb, depth, ids = env.house.render(x, y, heading)
            out.append((rgb.copy(), depth.copy(), ids.copy()))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_room_frames_equal_the_reference_kernels(seed):
    env = ConRoomEnv(depth=True)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    poses = [(env.x, env.y, env.heading)]
    for action in rng.integers(6, size=80):
        env.step(int(action))
        poses.append((env.x, env.y, env.heading))
    # Close-up views of items too: their triangles are large and clipped by the near plane.
    for item in env.layout.items[:6]:
        x0, y0, x1, y1 = item.footprint
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        poses += [(cx + 0.35 * math.cos(a), cy + 0.35 * math.sin(a), h) for a, h in ((0.0, 30), (math.pi / 2, 45))]
    reference, fast = _frames(env, poses, True), _frames(env, poses, False)
    for (ref_rgb, ref_depth, ref_ids), (rgb, depth, ids) in zip(reference, fast):
        np.testing.assert_array_equal(rgb, ref_rgb)
        np.testing.assert_array_equal(depth, ref_depth)
        np.testing.assert_array_equal(ids, ref_ids)
    assert any(r[2].any() for r in reference)  # some frames show items


def test_room_stream_equals_the_reference_kernels():
    """Observations (image and depth), rewards and infos of a whole short stream."""
    streams = []
    for reference in (True, False):
        env = ConRoomEnv(depth=True, privileged=True)
        with reference_renderer(env) if reference else nullcontext():
            obs, info = env.reset(seed=11)
            steps = [(obs, info)]
            for action in np.random.default_rng(3).integers(6, size=60):
                obs, reward, terminated, truncated, info = env.step(int(action))
                steps.append((obs, info, reward, terminated, truncated))
        streams.append(steps)
    for ref, fast in zip(*streams):
        np.testing.assert_array_equal(fast[0]["image"], ref[0]["image"])
        np.testing.assert_array_equal(fast[0]["depth"], ref[0]["depth"])
        assert fast[0]["goal"] == ref[0]["goal"]
        assert fast[2:] == ref[2:]
        assert fast[1].keys() == ref[1].keys()
        for key in ref[1]:
            if key == "privileged":  # its scene is the house's, built before any frame
                for name in ("pose", "cell", "heading", "position", "exact_pose", "visible_cells"):
                    np.testing.assert_array_equal(fast[1][key][name], ref[1][key][name])
            else:
                np.testing.assert_array_equal(fast[1][key], ref[1][key])


def _random_triangles(rng, n):
    """Camera-space triangles in front of the near plane: small, huge, slivers and off-screen."""
    z = rng.uniform(raster.NEAR, 12.0, size=(n, 3))
    scale = rng.choice([0.02, 0.3, 3.0, 40.0], size=(n, 1))
    centre = rng.uniform(-1.5, 1.5, size=(n, 1, 2))
    xy = centre + scale[:, :, None] * rng.normal(size=(n, 3, 2))
    slivers = rng.random(n) < 0.2
    xy[slivers, 2] = xy[slivers, 0] + 1e-7 * rng.normal(size=(slivers.sum(), 2))  # nearly degenerate
    p = np.concatenate([xy * z[..., None] / 3.0, z[..., None]], axis=-1)
    return np.ascontiguousarray(p)


@pytest.mark.parametrize("seed", [0, 1])
def test_room_triangle_kernel_equals_the_reference_on_random_triangles(seed):
    height, width, focal = 224, 394, 201.9
    buffers = []
    colours = np.random.default_rng(seed + 100).uniform(0, 255, size=(3000, 3)).astype(np.float32)
    for draw in (_draw_triangle_reference, raster._draw_triangle):
        rgb = np.zeros((height, width, 3), dtype=np.uint8)
        depth = np.full((height, width), 1e9, dtype=np.float32)
        ids = np.zeros((height, width), dtype=np.int32)
        for k, p in enumerate(_random_triangles(np.random.default_rng(seed), 3000)):
            draw(p, colours[k], k % 1000, focal, rgb, depth, ids)
        buffers.append((rgb, depth, ids))
    (ref_rgb, ref_depth, ref_ids), (rgb, depth, ids) = buffers
    assert (ref_depth < 1e9).mean() > 0.5  # the triangles cover most of the frame
    np.testing.assert_array_equal(rgb, ref_rgb)
    np.testing.assert_array_equal(depth, ref_depth)
    np.testing.assert_array_equal(ids, ref_ids)


def test_room_background_of_a_rolled_camera_equals_the_reference():
    """A camera whose right axis leaves the floor plane (not one the env builds) takes the general path."""
    env = ConRoomEnv()
    env.reset(seed=4)
    scene, cam = env.house._raster, env.camera
    forward, right, up = cam.basis(heading_yaw(env.heading))
    roll = 0.2
    right, up = math.cos(roll) * right + math.sin(roll) * up, math.cos(roll) * up - math.sin(roll) * right
    out = []
    for background in (raster._background_reference, raster._background):
        rgb = np.zeros((cam.height, cam.width, 3), dtype=np.uint8)
        depth = np.zeros((cam.height, cam.width), dtype=np.float32)
        ids = np.ones((cam.height, cam.width), dtype=np.int32)
        eye = np.array([env.x, env.y, cam.height_m])
        args = (scene.floor_texture, scene.texel, scene.ceiling_height, scene.ceiling_rgb, scene.outside_rgb, eye)
        background(*args, forward, right, up, cam.focal, rgb, depth, ids)
        out.append((rgb, depth, ids))
    for a, b in zip(*out):
        np.testing.assert_array_equal(b, a)


def test_id_counts_equal_bincount():
    rng = np.random.default_rng(0)
    ids = np.where(rng.random((224, 394)) < 0.8, 0, rng.integers(0, 17, size=(224, 394))).astype(np.int32)
    expected = np.bincount(ids.ravel(), minlength=17)
    np.testing.assert_array_equal(raster.id_counts(ids, 17), expected)
    np.testing.assert_array_equal(id_counts_reference(ids, 17), expected)
