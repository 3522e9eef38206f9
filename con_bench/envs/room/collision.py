"""Whether ConRoom's agent, a vertical cylinder, fits at a floor point: exact 2D tests in numpy.

Everything in a house stands upright, so the agent's cylinder (radius ``AGENT_RADIUS``, spanning
``AGENT_BODY`` in height) meets a shape exactly when their heights overlap and the agent's disc
meets the shape's footprint: a rectangle for walls and boxes turned about z, a disc for cylinders
and spheres, the convex hull of the vertices for meshes (pybullet's collision shape for a mesh).
The shapes are the same primitives the pybullet scene holds (``HouseScene``; a test compares the
two on random points), as plain read-only arrays: a ``HouseCollision`` is a self-contained
snapshot of one house that planners may keep and query after the env has moved on.
"""

from __future__ import annotations

import functools

import numpy as np

from con_bench.envs.room.catalog import BOX, CATEGORIES, CYLINDER, FURNITURE_BY_NAME
from con_bench.envs.room.layout import HouseLayout, yaw_matrix
from con_bench.envs.room.meshes import object_mesh

AGENT_RADIUS = 0.2
AGENT_BODY = (0.03, 1.7)  # the collision cylinder spans these heights (m): it clears the floor


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """(K, 2) counter-clockwise hull of (N, 2) points (Andrew's monotone chain)."""
    pts = sorted(set(map(tuple, np.round(points, 9))))
    if len(pts) < 3:
        return np.array(pts, dtype=np.float64)

    def half(sequence):
        chain = []
        for p in sequence:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                chain.pop()
            chain.append(p)
        return chain[:-1]

    return np.array(half(pts) + half(pts[::-1]), dtype=np.float64)


@functools.cache
def _mesh_hull(name: str) -> np.ndarray:
    """(K, 2) footprint hull of a mesh object in its local frame (the parts within the body's heights)."""
    vertices = object_mesh(name).vertices
    inside = (vertices[:, 2] >= AGENT_BODY[0]) & (vertices[:, 2] <= AGENT_BODY[1])
    return _convex_hull(vertices[inside, :2]) if inside.any() else np.zeros((0, 2))


def _rectangle(centre, half_x: float, half_y: float, yaw: float) -> np.ndarray:
    corners = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y], [-half_x, half_y]])
    c, s = np.cos(yaw), np.sin(yaw)
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(centre[:2])


def _overlaps_body(z0: float, z1: float) -> bool:
    return z1 >= AGENT_BODY[0] and z0 <= AGENT_BODY[1]


class HouseCollision:
    """The footprints the agent's disc must not meet, for one house (see the module docstring)."""

    def __init__(self, layout: HouseLayout):
        polygons: list[np.ndarray] = []
        discs: list[tuple[float, float, float]] = []
        for wall in layout.walls:
            x0, y0, x1, y1 = wall.box
            polygons.append(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64))
        for item in layout.items:
            name = CATEGORIES[item.category]
            rotation = yaw_matrix(item.yaw)
            if name in FURNITURE_BY_NAME:
                for part in FURNITURE_BY_NAME[name].parts:
                    centre = rotation @ np.asarray(part.centre) + np.asarray(item.position)
                    if part.shape == BOX:
                        hx, hy, hz = part.size
                        if _overlaps_body(centre[2] - hz, centre[2] + hz):
                            polygons.append(_rectangle(centre, hx, hy, item.yaw))
                    elif part.shape == CYLINDER:
                        radius, half_height = part.size
                        if _overlaps_body(centre[2] - half_height, centre[2] + half_height):
                            discs.append((centre[0], centre[1], radius))
                    else:  # a sphere meets the cylinder's side like a disc while its centre is within the body
                        radius = part.size[0]
                        if AGENT_BODY[0] <= centre[2] <= AGENT_BODY[1]:
                            discs.append((centre[0], centre[1], radius))
            else:
                hull = _mesh_hull(name)
                if len(hull) and _overlaps_body(item.box[2], item.box[5]):
                    polygons.append(hull @ rotation[:2, :2].T + np.asarray(item.position[:2]))
        sizes = [len(p) for p in polygons]
        width = max(sizes, default=3)
        # Padded to one width: a pad repeats the first vertex, which adds a zero-length edge.
        vertices = np.array([np.concatenate([p, np.repeat(p[:1], width - len(p), 0)]) for p in polygons])
        self.vertices = vertices.reshape(-1, width, 2)  # (P, V, 2) counter-clockwise
        self.edges = np.roll(self.vertices, -1, axis=1) - self.vertices
        self.discs = np.array(discs, dtype=np.float64).reshape(-1, 3)
        low, high = self.vertices.min(1), self.vertices.max(1)
        self.polygon_bounds = np.concatenate([low, high], axis=1)  # (P, 4)
        for array in (self.vertices, self.edges, self.discs, self.polygon_bounds):
            array.flags.writeable = False

    def collides(self, x: float, y: float) -> bool:
        """Whether the agent standing at (x, y) meets anything."""
        return bool(self.collides_many(np.array([[x, y]]))[0])

    def collides_many(self, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(N,) bool for (N, 2) floor points."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(points), dtype=bool)
        r = AGENT_RADIUS
        for s in range(0, len(points), chunk):
            p = points[s : s + chunk]
            hit = np.zeros(len(p), dtype=bool)
            if len(self.discs):
                d = np.hypot(p[:, None, 0] - self.discs[:, 0], p[:, None, 1] - self.discs[:, 1])
                hit |= (d <= r + self.discs[:, 2]).any(1)
            b = self.polygon_bounds
            near = (
                (p[:, None, 0] >= b[:, 0] - r)
                & (p[:, None, 0] <= b[:, 2] + r)
                & (p[:, None, 1] >= b[:, 1] - r)
                & (p[:, None, 1] <= b[:, 3] + r)
            )
            rows, polys = np.nonzero(near & ~hit[:, None])
            if len(rows):
                rel = p[rows, None, :] - self.vertices[polys]  # (K, V, 2)
                edge = self.edges[polys]
                cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
                inside = (cross >= 0).all(1)
                length2 = (edge**2).sum(-1)
                t = np.clip((rel * edge).sum(-1) / np.maximum(length2, 1e-18), 0.0, 1.0)
                gap = rel - t[..., None] * edge
                touching = ((gap**2).sum(-1) <= r * r).any(1)
                np.logical_or.at(hit, rows, inside | touching)
            out[s : s + chunk] = hit
        return out
