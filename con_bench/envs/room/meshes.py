"""Triangle meshes of everything in a ConRoom house, in one form for both renderers.

Primitives (boxes, cylinders, spheres) are tessellated here and meshes are read from
``pybullet_data`` with trimesh, so the rasteriser draws the same geometry that pybullet holds.
Each triangle carries a flat colour (the mesh texture averaged over the face for textured meshes).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np

from con_bench.envs.room.catalog import BOX, CYLINDER, MESH_OBJECTS, SPHERE, MeshObject
from con_bench.errors import InvalidInput

CYLINDER_SEGMENTS = 16


def pybullet_data_path() -> str:
    import pybullet_data

    return pybullet_data.getDataPath()


@dataclass(frozen=True)
class ObjectMesh:
    """A small object's mesh in its upright local frame: centred on x/y, resting on z = 0."""

    vertices: np.ndarray  # (V, 3) float64, metres
    faces: np.ndarray  # (F, 3) int
    face_colours: np.ndarray  # (F, 3) uint8
    scale: float  # applied to the file's coordinates
    rotation: np.ndarray  # (3, 3) applied before scaling: the file's frame -> upright
    offset: np.ndarray  # (3,) added after rotation and scaling

    @property
    def half_extents(self) -> np.ndarray:
        return (self.vertices.max(0) - self.vertices.min(0)) / 2


@functools.cache
def object_mesh(name: str) -> ObjectMesh:
    spec = next(m for m in MESH_OBJECTS if m.name == name)
    return _load(spec)


def _load(spec: MeshObject) -> ObjectMesh:
    import trimesh

    mesh = trimesh.load(os.path.join(pybullet_data_path(), spec.file), force="mesh", process=False)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    # Y-up meshes turn +90 degrees about x so that their y axis points up (z).
    rotation = np.eye(3) if spec.up_axis == "z" else np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    upright = vertices @ rotation.T
    scale = spec.size / float((upright.max(0) - upright.min(0)).max())
    upright *= scale
    low, high = upright.min(0), upright.max(0)
    offset = -np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
    if spec.colour is not None:
        colours = np.tile(np.array(spec.colour, dtype=np.uint8), (len(faces), 1))
    else:
        vertex_colours = np.asarray(mesh.visual.to_color().vertex_colors)[:, :3].astype(np.float64)
        colours = vertex_colours[faces].mean(axis=1).round().astype(np.uint8)
    return ObjectMesh(upright + offset, faces, colours, scale, rotation, offset)


def box_triangles(centre, half) -> np.ndarray:
    """(12, 3, 3) triangles of an axis-aligned box, wound counter-clockwise seen from outside."""
    c, h = np.asarray(centre, float), np.asarray(half, float)
    corners = c + h * np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float)
    quads = ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5))
    return np.array([corners[[q[0], q[i], q[i + 1]]] for q in quads for i in (1, 2)])


def cylinder_triangles(centre, radius: float, half_height: float, segments: int = CYLINDER_SEGMENTS) -> np.ndarray:
    c = np.asarray(centre, float)
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angle) * radius, np.sin(angle) * radius, np.zeros(segments)], 1)
    bottom, top = c + ring - [0, 0, half_height], c + ring + [0, 0, half_height]
    low, high = c - [0, 0, half_height], c + [0, 0, half_height]
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris += [
            [bottom[i], bottom[j], top[j]],
            [bottom[i], top[j], top[i]],
            [high, top[i], top[j]],
            [low, bottom[j], bottom[i]],
        ]
    return np.array(tris)


@functools.cache
def _unit_sphere() -> np.ndarray:
    """A subdivided icosahedron (320 faces)."""
    t = (1 + 5**0.5) / 2
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        float,
    )
    f = [
        (0, 11, 5),
        (0, 5, 1),
        (0, 1, 7),
        (0, 7, 10),
        (0, 10, 11),
        (1, 5, 9),
        (5, 11, 4),
        (11, 10, 2),
        (10, 7, 6),
        (7, 1, 8),
        (3, 9, 4),
        (3, 4, 2),
        (3, 2, 6),
        (3, 6, 8),
        (3, 8, 9),
        (4, 9, 5),
        (2, 4, 11),
        (6, 2, 10),
        (8, 6, 7),
        (9, 8, 1),
    ]
    tris = v[np.array(f)]
    for _ in range(2):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tris = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return tris / np.linalg.norm(tris, axis=2, keepdims=True)


def sphere_triangles(centre, radius: float) -> np.ndarray:
    return np.asarray(centre, float) + radius * _unit_sphere()


def primitive_triangles(shape: str, centre, size) -> np.ndarray:
    if shape == BOX:
        return box_triangles(centre, size)
    if shape == CYLINDER:
        return cylinder_triangles(centre, size[0], size[1])
    if shape == SPHERE:
        return sphere_triangles(centre, size[0])
    raise InvalidInput(f"unknown primitive shape {shape!r}")
