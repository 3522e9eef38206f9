"""The ConRoom renderer: a z-buffered triangle rasteriser compiled with numba.

pybullet's TinyRenderer pays per pixel for every primitive, floor and walls included, which caps a
furnished house near 30 frames/s at 394x224. A ConRoom house is static and lit by one fixed light,
so every triangle's colour is computed once when the house is built; a frame then costs one pass
that intersects each pixel's ray with the floor (or ceiling) plane and reads the floor texture, and
one rasterisation of the wall and item triangles whose bounding spheres are in view. The same pass
writes the depth (metres along the view axis) and the instance-id buffer that success checks read.
It draws the same primitives and meshes as the pybullet scene; tests/test_room_render.py checks its
depth and instance masks against pybullet's TinyRenderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

NEAR = 0.05
# The kernels are compiled without fastmath: reassociated or fused arithmetic could move triangle
# edges by a pixel between CPUs, and success counts pixels (it costs about 10% of a frame).
LIGHT = np.array([0.45, 0.6, 1.0]) / np.linalg.norm([0.45, 0.6, 1.0])
AMBIENT, DIFFUSE = 0.55, 0.45


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    vertical_fov_degrees: float
    height_m: float  # camera height above the floor
    pitch_degrees: float  # negative looks down

    @property
    def focal(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vertical_fov_degrees) / 2)

    def basis(self, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World directions of the camera's forward, right and up axes at heading ``yaw``."""
        pitch = math.radians(self.pitch_degrees)
        cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
        forward = np.array([cp * cy, cp * sy, sp])
        right = np.array([sy, -cy, 0.0])
        return forward, right, np.array([-cy * sp, -sy * sp, cp])  # up = right x forward


@dataclass(frozen=True)
class RasterScene:
    """A house as flat arrays the kernel reads. Triangles come in groups (a wall, an item), each
    with a bounding sphere used to skip groups out of view."""

    triangles: np.ndarray  # (T, 3, 3) float64 world vertices
    colours: np.ndarray  # (T, 3) float32, lit
    normals: np.ndarray  # (T, 3) float64 unit face normals
    one_sided: np.ndarray  # (T,) bool: closed primitives, culled when seen from behind
    group_start: np.ndarray  # (G + 1,) int64 triangle offsets
    group_id: np.ndarray  # (G,) int32 id written to the id buffer (0: structure, k + 1: item k)
    group_sphere: np.ndarray  # (G, 4) centre and radius
    floor_texture: np.ndarray  # (Ny, Nx, 3) uint8, texel (i, j) covers y in [i, i+1) * texel
    texel: float
    ceiling_height: float
    ceiling_rgb: np.ndarray  # (3,) float32
    outside_rgb: np.ndarray  # (3,) float32


def build_raster_scene(groups, floor_texture, texel, ceiling_height, ceiling_rgb, outside_rgb) -> RasterScene:
    """``groups``: (id, triangles (n, 3, 3), base colours (n, 3) uint8, one_sided) per group."""
    tris = np.concatenate([g[1] for g in groups]).astype(np.float64)
    base = np.concatenate([g[2] for g in groups]).astype(np.float32)
    one_sided = np.concatenate([np.full(len(g[1]), g[3]) for g in groups])
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = normal / np.where(length > 0, length, 1.0)
    facing = normal @ LIGHT
    facing = np.where(one_sided, np.maximum(facing, 0.0), np.abs(facing))
    colours = base * (AMBIENT + DIFFUSE * facing)[:, None].astype(np.float32)
    start = np.cumsum([0] + [len(g[1]) for g in groups]).astype(np.int64)
    spheres = np.zeros((len(groups), 4))
    for k, g in enumerate(groups):
        points = g[1].reshape(-1, 3)
        centre = (points.min(0) + points.max(0)) / 2
        spheres[k] = (*centre, np.linalg.norm(points - centre, axis=1).max())
    return RasterScene(
        tris,
        np.minimum(colours, 255.0),
        normal,
        one_sided.astype(np.bool_),
        start,
        np.array([g[0] for g in groups], dtype=np.int32),
        spheres,
        np.ascontiguousarray(floor_texture),
        float(texel),
        float(ceiling_height),
        np.asarray(ceiling_rgb, np.float32),
        np.asarray(outside_rgb, np.float32),
    )


class Rasteriser:
    """Renders RGB, depth and instance ids of one RasterScene from any camera pose.

    A frame is one compiled call: the floor/ceiling background, then each triangle of the groups in
    view, in the scene's order, cut at the near plane and rasterised. The first version of the whole
    frame, kept as the specification that this one must equal bit for bit, is a subclass beside the
    equivalence tests and benchmarks (benchmarks/reference_renderers.py), sharing no kernel with it."""

    # The compiled frame (defined below, hence the lambda); the reference subclass names its own.
    frame_kernel = staticmethod(lambda *args: _render(*args))

    def __init__(self, camera: Camera):
        self.camera = camera
        h, w = camera.height, camera.width
        self.rgb = np.zeros((h, w, 3), dtype=np.uint8)
        self.depth = np.zeros((h, w), dtype=np.float32)
        self.ids = np.zeros((h, w), dtype=np.int32)

    def render(self, scene: RasterScene, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fill and return (rgb, depth, ids); the arrays are reused by the next call."""
        cam = self.camera
        forward, right, up = cam.basis(yaw)
        eye = np.array([x, y, cam.height_m])
        tan_x = (cam.width / 2) / cam.focal
        tan_y = (cam.height / 2) / cam.focal
        self.frame_kernel(
            scene.triangles,
            scene.colours,
            scene.normals,
            scene.one_sided,
            scene.group_start,
            scene.group_id,
            scene.group_sphere,
            scene.floor_texture,
            scene.texel,
            scene.ceiling_height,
            scene.ceiling_rgb,
            scene.outside_rgb,
            eye,
            forward,
            right,
            up,
            cam.focal,
            tan_x,
            tan_y,
            self.rgb,
            self.depth,
            self.ids,
        )
        return self.rgb, self.depth, self.ids

    def id_counts(self, ids: np.ndarray, n: int) -> np.ndarray:
        """(n,) pixels of each id 0..n-1 in an id image."""
        return id_counts(ids, n)


@numba.njit(cache=True)
def id_counts(ids: np.ndarray, n: int) -> np.ndarray:
    """(n,) pixels of each id 0..n-1 in an id image (np.bincount converts the image to intp first: half the speed)."""
    counts = np.zeros(n, dtype=np.int64)
    flat = ids.ravel()
    # Most pixels are structure (id 0): counting them one by one is a chain of dependent increments.
    others = 0
    for k in range(flat.size):
        v = flat[k]
        if v != 0:
            counts[v] += 1
            others += 1
    counts[0] = flat.size - others
    return counts


@numba.njit(cache=True)
def _background_reference(
    floor_texture, texel, ceiling_height, ceiling_rgb, outside_rgb, eye, forward, right, up, focal, rgb, depth, ids
):
    height, width = depth.shape
    ny, nx = floor_texture.shape[0], floor_texture.shape[1]
    cx, cy = width / 2.0, height / 2.0
    for i in range(height):
        b = -(i + 0.5 - cy) / focal
        for j in range(width):
            a = (j + 0.5 - cx) / focal
            dx = forward[0] + a * right[0] + b * up[0]
            dy = forward[1] + a * right[1] + b * up[1]
            dz = forward[2] + a * right[2] + b * up[2]
            ids[i, j] = 0
            if dz < -1e-9:
                t = -eye[2] / dz
                px, py = eye[0] + t * dx, eye[1] + t * dy
                tx, ty = int(math.floor(px / texel)), int(math.floor(py / texel))
                if 0 <= tx < nx and 0 <= ty < ny:
                    for c in range(3):
                        rgb[i, j, c] = floor_texture[ty, tx, c]
                else:
                    for c in range(3):
                        rgb[i, j, c] = np.uint8(outside_rgb[c])
                depth[i, j] = t
            elif dz > 1e-9:
                depth[i, j] = (ceiling_height - eye[2]) / dz
                for c in range(3):
                    rgb[i, j, c] = np.uint8(ceiling_rgb[c])
            else:
                depth[i, j] = 1e9
                for c in range(3):
                    rgb[i, j, c] = np.uint8(outside_rgb[c])


# The fast kernels below compute every pixel with exactly the reference's floating-point operations
# (so frames, depth and ids are bit-for-bit the same); they only skip or hoist work whose result
# is known: a row's ray elevation, its floor distance, and the bounding-box pixels far outside a
# triangle's edges.


@numba.njit(cache=True)
def _background(
    floor_texture, texel, ceiling_height, ceiling_rgb, outside_rgb, eye, forward, right, up, focal, rgb, depth, ids
):
    height, width = depth.shape
    ny, nx = floor_texture.shape[0], floor_texture.shape[1]
    cx, cy = width / 2.0, height / 2.0
    # forward[k] + a * right[k] + b * up[k] evaluates as (forward[k] + a * right[k]) + b * up[k]:
    # the bracket depends on the column only, b * up[k] on the row only.
    column_x = np.empty(width)
    column_y = np.empty(width)
    column_z = np.empty(width)
    for j in range(width):
        a = (j + 0.5 - cx) / focal
        column_x[j] = forward[0] + a * right[0]
        column_y[j] = forward[1] + a * right[1]
        column_z[j] = forward[2] + a * right[2]
    for j in range(width):
        if column_z[j] != column_z[0]:  # a rolled camera: dz varies along rows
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
            return
    # A level camera (right[2] == 0, as Camera.basis builds it) sees one ray elevation dz per row, so
    # one floor distance t per row; only the floor point and its texel vary along it.
    inverse_texel = 1.0 / texel
    tex_x = np.empty(width, dtype=np.int64)
    tex_y = np.empty(width, dtype=np.int64)
    for i in range(height):
        b = -(i + 0.5 - cy) / focal
        bx, by = b * up[0], b * up[1]
        dz = column_z[0] + b * up[2]
        ids[i, :] = 0
        if dz < -1e-9:
            t = -eye[2] / dz
            depth[i, :] = t
            for j in range(width):
                px = eye[0] + t * (column_x[j] + bx)
                py = eye[1] + t * (column_y[j] + by)
                # floor(px / texel) from the product by the inverse, which is within 1e-9 of the quotient
                # here: where it is that close to an integer, divide as the reference does.
                qx, qy = px * inverse_texel, py * inverse_texel
                kx, ky = math.floor(qx), math.floor(qy)
                tex_x[j], tex_y[j] = int(kx), int(ky)
                if not (1e-6 < qx - kx < 1.0 - 1e-6 and abs(qx) < 1e6):
                    tex_x[j] = int(math.floor(px / texel))
                if not (1e-6 < qy - ky < 1.0 - 1e-6 and abs(qy) < 1e6):
                    tex_y[j] = int(math.floor(py / texel))
            for j in range(width):
                tx, ty = tex_x[j], tex_y[j]
                if 0 <= tx < nx and 0 <= ty < ny:
                    for c in range(3):
                        rgb[i, j, c] = floor_texture[ty, tx, c]
                else:
                    for c in range(3):
                        rgb[i, j, c] = np.uint8(outside_rgb[c])
        elif dz > 1e-9:
            depth[i, :] = (ceiling_height - eye[2]) / dz
            for j in range(width):
                for c in range(3):
                    rgb[i, j, c] = np.uint8(ceiling_rgb[c])
        else:
            depth[i, :] = 1e9
            for j in range(width):
                for c in range(3):
                    rgb[i, j, c] = np.uint8(outside_rgb[c])


# Unit roundoff of float64, for the error bound of the edge weights.
_ROUNDOFF = 2.0**-53
_NARROW_MIN_WIDTH = 8  # narrower bounding boxes are scanned whole: the span arithmetic costs more


@numba.njit(cache=True)
def _edge_span(lo, hi, empty, weight, slope, err):
    """Narrow the column offsets [lo, hi] to those d where weight + d * slope >= -2 * err."""
    bound = -(weight + 2.0 * err)
    if slope > 0.0:
        lo = max(lo, bound / slope)
    elif slope < 0.0:
        hi = min(hi, bound / slope)
    elif bound > 0.0:
        empty = True
    return lo, hi, empty


@numba.njit(cache=True)
def _draw_triangle(p, colour, tri_id, focal, rgb, depth, ids):
    """``_draw_triangle_reference`` with each bounding-box row cut to a span that provably holds
    every pixel the reference draws: pixels outside it fail an edge test by more than the rounding
    error of the weights, so they are skipped without changing any pixel."""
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
    narrow = x_hi - x_lo >= _NARROW_MIN_WIDTH
    # Within the box every |sx_k - px| and |sy_k - py| is below the triangle's extent + 1, which
    # bounds each computed weight's error (a few roundings of products below 2 * extent_x *
    # extent_y * |inv_area|) by far less than ``err``.
    extent_x = max(sx0, max(sx1, sx2)) - min(sx0, min(sx1, sx2)) + 1.0
    extent_y = max(sy0, max(sy1, sy2)) - min(sy0, min(sy1, sy2)) + 1.0
    err = 64.0 * _ROUNDOFF * (2.0 * extent_x * extent_y * abs(inv_area) + 1.0)
    # Change of each weight per pixel along a row (exact weights are linear in px).
    slope0 = (sy1 - sy2) * inv_area
    slope1 = (sy2 - sy0) * inv_area
    slope2 = (sy0 - sy1) * inv_area
    reach = x_hi - x_lo
    # No pixel of the triangle is nearer than its nearest corner (the computed z of a pixel that
    # passes the edge tests is at least that corner's z less a few roundings): pixels already
    # nearer than that cannot change, whatever the weights say.
    z_floor = min(p[0, 2], min(p[1, 2], p[2, 2])) * (1.0 - 1e-9)
    for i in range(y_lo, y_hi + 1):
        py = i + 0.5
        j_start, j_end = x_lo, x_hi
        if narrow:
            # Weights at the row's first pixel, computed as the reference computes them (within err
            # of exact); a pixel d columns on is drawn only if c_k + d * slope_k >= -2 * err for all k.
            pc = x_lo + 0.5
            c0 = ((sx1 - pc) * (sy2 - py) - (sx2 - pc) * (sy1 - py)) * inv_area
            c1 = ((sx2 - pc) * (sy0 - py) - (sx0 - pc) * (sy2 - py)) * inv_area
            c2 = 1.0 - c0 - c1
            lo, hi = 0.0, float(reach)
            empty = False
            lo, hi, empty = _edge_span(lo, hi, empty, c0, slope0, err)
            lo, hi, empty = _edge_span(lo, hi, empty, c1, slope1, err)
            lo, hi, empty = _edge_span(lo, hi, empty, c2, slope2, err)
            if empty or lo > hi + 2.0:
                continue
            # One column of slack each side covers the rounding of the bounds themselves.
            j_start = x_lo + max(int(math.floor(lo)) - 1, 0)
            j_end = x_lo + min(int(math.ceil(hi)) + 1, reach)
        for j in range(j_start, j_end + 1):
            if depth[i, j] < z_floor:
                continue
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
def _render(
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
    _background(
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
    frame = (eye, forward, right, up, rgb, depth, ids)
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
        _draw_group(triangles, colours, normals, one_sided, group_start, group_id, g, frame, focal, cam, poly, tri)


@numba.njit(cache=True)
def _draw_group(triangles, colours, normals, one_sided, group_start, group_id, g, frame, focal, cam, poly, tri):
    """Group ``g``'s triangles, in the scene's order: back faces of one-sided ones dropped, each cut at
    the near plane (Sutherland-Hodgman: one or two triangles) and rasterised."""
    eye, forward, right, up, rgb, depth, ids = frame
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
            _draw_triangle(cam, colours[t], group_id[g], focal, rgb, depth, ids)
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
            _draw_triangle(tri, colours[t], group_id[g], focal, rgb, depth, ids)
