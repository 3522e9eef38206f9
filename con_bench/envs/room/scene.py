"""One ConRoom house in pybullet, and the same house for the rasteriser.

``HouseScene`` builds the house from a ``HouseLayout`` in its own headless pybullet client: one
static body per wall box, per furniture primitive and per small-object mesh. pybullet answers the
line-of-sight queries (ray casts) and draws the house for its own renderers; ``collides`` asks it
about the agent's cylinder (the env's collisions are the exact 2D tests of ``collision.py``, which
agree with it; the naive benchmark scene and the tests use this one). The rasteriser gets the
same primitives and meshes as triangles, with the floor as a texture it reads per pixel.
``close()`` releases the pybullet client.
"""

from __future__ import annotations

import os

import numpy as np
import pybullet

from con_bench.envs.room.catalog import (
    BOX,
    CATEGORIES,
    CYLINDER,
    FURNITURE_BY_NAME,
    MESH_OBJECTS_BY_NAME,
    ROOM_TYPES,
    SPHERE,
)
from con_bench.envs.room.collision import AGENT_BODY, AGENT_RADIUS
from con_bench.envs.room.layout import (
    WALL_HEIGHT,
    HouseLayout,
    furniture_triangles,
    object_triangles,
    yaw_matrix,
)
from con_bench.envs.room.meshes import box_triangles, object_mesh, pybullet_data_path
from con_bench.envs.room.raster import RasterScene, build_raster_scene
from con_bench.errors import InvalidInput

TEXEL = 0.025  # floor texture resolution (m)
CEILING_RGB = (236, 236, 232)
OUTSIDE_RGB = (60, 62, 66)
EXTERIOR_WALL_RGB = (150, 150, 150)


def floor_texture(layout: HouseLayout) -> np.ndarray:
    """(Ny, Nx, 3) uint8: each room's floor pattern (planks, tiles or carpet) in its colour."""
    rng = np.random.default_rng(layout.texture_seed)
    width, depth = layout.size
    nx, ny = int(round(width / TEXEL)), int(round(depth / TEXEL))
    xs, ys = (np.arange(nx) + 0.5) * TEXEL, (np.arange(ny) + 0.5) * TEXEL
    texture = np.zeros((ny, nx, 3), dtype=np.float32)
    texture[:] = OUTSIDE_RGB
    for room in layout.rooms:
        x0, y0, x1, y1 = room.bounds
        cols = np.flatnonzero((xs >= x0) & (xs < x1))
        rows = np.flatnonzero((ys >= y0) & (ys < y1))
        gx, gy = np.meshgrid(xs[cols] - x0, ys[rows] - y0)
        pattern = ROOM_TYPES[room.kind].floor_pattern
        if pattern == "planks":
            along_x = rng.random() < 0.5
            across, along = (gy, gx) if along_x else (gx, gy)
            plank = np.floor(across / 0.2).astype(int)
            offset = rng.random(plank.max() + 1) * 1.2
            piece = np.floor((along + offset[plank]) / 1.2).astype(int)
            shade = rng.uniform(0.85, 1.1, size=(plank.max() + 1, piece.max() + 2))[plank, piece]
            seam = (np.mod(across, 0.2) < TEXEL) | (np.mod(along + offset[plank], 1.2) < TEXEL)
            factor = np.where(seam, 0.6, shade)
        elif pattern == "tiles":
            tile_x, tile_y = np.floor(gx / 0.4).astype(int), np.floor(gy / 0.4).astype(int)
            factor = np.where((tile_x + tile_y) % 2 == 0, 1.0, 0.9)
            factor = np.where((np.mod(gx, 0.4) < TEXEL) | (np.mod(gy, 0.4) < TEXEL), 0.7, factor)
        else:
            factor = rng.uniform(0.93, 1.07, size=gx.shape)
        texture[np.ix_(rows, cols)] = np.asarray(room.floor_rgb, np.float32) * factor[..., None]
    return np.clip(texture, 0, 255).astype(np.uint8)


def wall_groups(layout: HouseLayout) -> list[tuple[np.ndarray, np.ndarray]]:
    """(triangles, colours) per wall box; each side shows the wall colour of the room it faces."""
    groups = []
    for wall in layout.walls:
        x0, y0, x1, y1 = wall.box
        tris = box_triangles(
            ((x0 + x1) / 2, (y0 + y1) / 2, WALL_HEIGHT / 2), ((x1 - x0) / 2, (y1 - y0) / 2, WALL_HEIGHT / 2)
        )
        normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        axis = 0 if wall.vertical else 1
        colours = np.tile(np.array(EXTERIOR_WALL_RGB, np.uint8), (len(tris), 1))
        for room, sign in ((wall.low_room, -1), (wall.high_room, 1)):
            if room >= 0:
                colours[np.sign(normal[:, axis]) == sign] = layout.rooms[room].wall_rgb
        groups.append((tris, colours))
    return groups


def raster_scene(layout: HouseLayout, texture: np.ndarray) -> RasterScene:
    groups = [(0, tris, colours, True) for tris, colours in wall_groups(layout)]
    for k, item in enumerate(layout.items):
        name = CATEGORIES[item.category]
        if name in FURNITURE_BY_NAME:
            tris, colours = furniture_triangles(FURNITURE_BY_NAME[name], item.colours, item.position, item.yaw)
            groups.append((k + 1, tris, colours, True))
        else:
            tris, colours = object_triangles(name, item.position, item.yaw)
            groups.append((k + 1, tris, colours, False))
    return build_raster_scene(groups, texture, TEXEL, WALL_HEIGHT, CEILING_RGB, OUTSIDE_RGB)


def _quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def _matrix_quaternion(m: np.ndarray) -> tuple[float, float, float, float]:
    w = np.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return (float(x), float(y), float(z), float(w))


class HouseScene:
    """A house in its own pybullet client. ``visuals=True`` also gives pybullet visual shapes (for
    rendering with pybullet's own renderers); ``floor`` then adds "rooms" (a coloured slab per
    room) or "plane" (pybullet_data's textured plane.urdf); ``egl`` loads the EGL plugin first."""

    def __init__(self, layout: HouseLayout, visuals: bool = False, floor: str | None = None, egl: bool = False):
        self.layout = layout
        self.client = pybullet.connect(pybullet.DIRECT)
        self.visuals = visuals
        self.body_item: dict[int, int] = {}  # pybullet body id -> item index (walls and floor: absent)
        try:
            if egl:  # before any body: the plugin renders only what is created after it loads
                self._load_egl()
            self._build(visuals, floor)
        except Exception:
            self.close()
            raise

    # -- building -------------------------------------------------------------------------------
    def _load_egl(self) -> None:
        import importlib.util

        egl = importlib.util.find_spec("eglRenderer")
        plugin = -1
        if egl is not None and egl.origin:
            plugin = pybullet.loadPlugin(egl.origin, "_eglRendererPlugin", physicsClientId=self.client)
        if plugin < 0:
            raise RuntimeError("pybullet's EGL renderer plugin did not load (it needs libEGL and a driver)")

    def _body(self, collision: int, visual: int, position, orientation=(0, 0, 0, 1)) -> int:
        return pybullet.createMultiBody(0, collision, visual, position, orientation, physicsClientId=self.client)

    def _primitive(self, shape: str, size, rgb, position, orientation) -> int:
        c = self.client
        if shape == BOX:
            kw = {"halfExtents": list(size)}
            kind = pybullet.GEOM_BOX
        elif shape == CYLINDER:
            kw, kind = {"radius": size[0], "height": 2 * size[1]}, pybullet.GEOM_CYLINDER
        elif shape == SPHERE:
            kw, kind = {"radius": size[0]}, pybullet.GEOM_SPHERE
        else:
            raise InvalidInput(f"unknown primitive shape {shape!r}")
        collision = pybullet.createCollisionShape(kind, physicsClientId=c, **kw)
        if kind == pybullet.GEOM_CYLINDER and self.visuals:
            kw = {"radius": size[0], "length": 2 * size[1]}
        visual = -1
        if self.visuals:
            visual = pybullet.createVisualShape(kind, rgbaColor=[*(np.asarray(rgb) / 255), 1], physicsClientId=c, **kw)
        return self._body(collision, visual, position, orientation)

    def _build(self, visuals: bool, floor: str | None) -> None:
        c = self.client
        layout = self.layout
        for wall, (_, colours) in zip(layout.walls, wall_groups(layout)):
            x0, y0, x1, y1 = wall.box
            rgb = colours[0] if wall.low_room < 0 else layout.rooms[wall.low_room].wall_rgb
            self._primitive(
                BOX,
                ((x1 - x0) / 2, (y1 - y0) / 2, WALL_HEIGHT / 2),
                rgb,
                ((x0 + x1) / 2, (y0 + y1) / 2, WALL_HEIGHT / 2),
                (0, 0, 0, 1),
            )
        for k, item in enumerate(layout.items):
            name = CATEGORIES[item.category]
            yaw = item.yaw
            rotation = yaw_matrix(yaw)
            if name in FURNITURE_BY_NAME:
                for part in FURNITURE_BY_NAME[name].parts:
                    centre = rotation @ np.asarray(part.centre) + np.asarray(item.position)
                    body = self._primitive(part.shape, part.size, item.colours[part.colour], centre, _quaternion(yaw))
                    self.body_item[body] = k
            else:
                mesh = object_mesh(name)
                path = os.path.join(pybullet_data_path(), MESH_OBJECTS_BY_NAME[name].file)
                frame = {"fileName": path, "meshScale": [mesh.scale] * 3, "physicsClientId": c}
                orient = _matrix_quaternion(mesh.rotation)
                collision = pybullet.createCollisionShape(
                    pybullet.GEOM_MESH,
                    collisionFramePosition=mesh.offset.tolist(),
                    collisionFrameOrientation=orient,
                    **frame,
                )
                visual = -1
                if visuals:
                    colour = MESH_OBJECTS_BY_NAME[name].colour
                    rgba = [1, 1, 1, 1] if colour is None else [*(np.asarray(colour) / 255), 1]
                    visual = pybullet.createVisualShape(
                        pybullet.GEOM_MESH,
                        visualFramePosition=mesh.offset.tolist(),
                        visualFrameOrientation=orient,
                        rgbaColor=rgba,
                        **frame,
                    )
                body = self._body(collision, visual, item.position, _quaternion(yaw))
                self.body_item[body] = k
        if floor == "plane":
            pybullet.setAdditionalSearchPath(pybullet_data_path(), physicsClientId=c)
            pybullet.loadURDF("plane.urdf", physicsClientId=c)
        elif floor == "rooms":
            for room in layout.rooms:
                x0, y0, x1, y1 = room.bounds
                self._primitive(
                    BOX,
                    ((x1 - x0) / 2, (y1 - y0) / 2, 0.005),
                    room.floor_rgb,
                    ((x0 + x1) / 2, (y0 + y1) / 2, -0.005),
                    (0, 0, 0, 1),
                )
        elif floor is not None:
            raise InvalidInput(f"floor must be 'rooms', 'plane' or None, got {floor!r}")
        low, high = AGENT_BODY
        shape = pybullet.createCollisionShape(
            pybullet.GEOM_CYLINDER, radius=AGENT_RADIUS, height=high - low, physicsClientId=c
        )
        self.agent = self._body(shape, -1, (0, 0, -10))
        self.agent_offset = (low + high) / 2

    # -- queries --------------------------------------------------------------------------------
    def collides(self, x: float, y: float) -> bool:
        """Whether the agent's cylinder standing at (x, y) intersects anything."""
        c = self.client
        pybullet.resetBasePositionAndOrientation(self.agent, (x, y, self.agent_offset), (0, 0, 0, 1), physicsClientId=c)
        low, high = AGENT_BODY
        r = AGENT_RADIUS
        near = pybullet.getOverlappingObjects((x - r, y - r, low), (x + r, y + r, high), physicsClientId=c) or ()
        for body, _ in near:
            if body != self.agent and pybullet.getClosestPoints(self.agent, body, 0.0, physicsClientId=c):
                return True
        return False

    def first_hits(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(N,) item index of the first thing each ray hits: -1 for walls, -2 for nothing."""
        out = np.full(len(starts), -2, dtype=np.int64)
        batch = pybullet.MAX_RAY_INTERSECTION_BATCH_SIZE - 1
        for s in range(0, len(starts), batch):
            hits = pybullet.rayTestBatch(
                starts[s : s + batch].tolist(), ends[s : s + batch].tolist(), physicsClientId=self.client
            )
            for k, hit in enumerate(hits):
                if hit[0] >= 0:
                    out[s + k] = self.body_item.get(hit[0], -1)
        return out

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            if pybullet.isConnected(self.client):
                pybullet.disconnect(self.client)
            self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
