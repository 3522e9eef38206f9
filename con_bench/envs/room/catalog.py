"""What ConRoom houses are made of: the goal categories, how each one is built, and the room types.

Furniture is built from primitives (boxes, cylinders, spheres) so that pybullet and the rasteriser
draw exactly the same shapes; small objects are meshes that ship in ``pybullet_data``. Every
category has one look (its shape and a narrow colour range) so it can be told apart at 394x224.

Local frames: x is the item's width, y its depth with the front at +y (the back of a wall item
faces the wall), z up from the floor; yaw turns the item about its footprint centre.
"""

from __future__ import annotations

from dataclasses import dataclass

BOX, CYLINDER, SPHERE = "box", "cylinder", "sphere"


@dataclass(frozen=True)
class Part:
    """One primitive of a piece of furniture. ``size`` is half extents (box), (radius, half height)
    (cylinder along z) or (radius,) (sphere); ``centre`` is in the item's local frame (m)."""

    shape: str
    centre: tuple[float, float, float]
    size: tuple[float, ...]
    colour: int  # index into the category's palette


@dataclass(frozen=True)
class Furniture:
    name: str
    parts: tuple[Part, ...]
    palette: tuple[tuple[int, int, int], ...]  # colour choices per palette slot, one drawn per instance
    against_wall: bool
    top_height: float | None = None  # small objects may stand on it at this height


@dataclass(frozen=True)
class MeshObject:
    name: str
    file: str  # path inside pybullet_data
    size: float  # the mesh is scaled so its largest extent is this (m)
    up_axis: str  # the mesh axis that points up ("y" or "z")
    colour: tuple[int, int, int] | None  # flat colour for untextured meshes; None: the mesh's texture


def _legs(half_x: float, half_y: float, height: float, radius: float, colour: int) -> tuple[Part, ...]:
    return tuple(
        Part(CYLINDER, (sx * half_x, sy * half_y, height / 2), (radius, height / 2), colour)
        for sx in (-1, 1)
        for sy in (-1, 1)
    )


FURNITURE = (
    Furniture(
        "bed",
        (
            Part(BOX, (0, 0, 0.18), (0.8, 1.0, 0.18), 0),
            Part(BOX, (0, 0.05, 0.46), (0.76, 0.93, 0.1), 1),
            Part(BOX, (0, -0.98, 0.55), (0.82, 0.04, 0.55), 0),
            Part(BOX, (0, -0.72, 0.6), (0.55, 0.14, 0.06), 2),
        ),
        (
            ((120, 80, 50), (90, 60, 40), (60, 60, 70)),
            ((70, 110, 170), (170, 60, 60), (90, 150, 90)),
            ((235, 235, 230),),
        ),
        against_wall=True,
    ),
    Furniture(
        "sofa",
        (
            Part(BOX, (0, 0.05, 0.22), (0.8, 0.4, 0.22), 0),
            Part(BOX, (0, -0.33, 0.5), (0.8, 0.12, 0.5), 0),
            Part(BOX, (-0.9, 0.05, 0.34), (0.1, 0.4, 0.16), 1),
            Part(BOX, (0.9, 0.05, 0.34), (0.1, 0.4, 0.16), 1),
        ),
        (((150, 40, 40), (40, 70, 140), (60, 120, 80)), ((110, 30, 30), (30, 50, 100), (40, 90, 60))),
        against_wall=True,
    ),
    Furniture(
        "chair",
        (
            Part(BOX, (0, 0, 0.46), (0.24, 0.24, 0.03), 0),
            Part(BOX, (0, -0.22, 0.75), (0.23, 0.025, 0.26), 0),
            *_legs(0.2, 0.2, 0.43, 0.022, 1),
        ),
        (((200, 160, 60), (60, 160, 200), (220, 110, 40)), ((40, 40, 40),)),
        against_wall=False,
    ),
    Furniture(
        "table",
        (Part(BOX, (0, 0, 0.73), (0.6, 0.4, 0.025), 0), *_legs(0.54, 0.34, 0.71, 0.03, 1)),
        (((170, 120, 70), (140, 100, 60), (200, 170, 120)), ((90, 65, 40), (60, 45, 30))),
        against_wall=False,
        top_height=0.755,
    ),
    Furniture(
        "fridge",
        (
            Part(BOX, (0, 0, 0.9), (0.35, 0.33, 0.9), 0),
            Part(BOX, (0, 0.335, 1.15), (0.34, 0.01, 0.005), 1),
            Part(CYLINDER, (0.25, 0.36, 1.45), (0.015, 0.2), 1),
            Part(CYLINDER, (0.25, 0.36, 0.8), (0.015, 0.2), 1),
        ),
        (((230, 232, 235), (200, 205, 210)), ((80, 80, 85),)),
        against_wall=True,
    ),
    Furniture(
        "plant",
        (
            Part(CYLINDER, (0, 0, 0.18), (0.16, 0.18), 0),
            Part(SPHERE, (0, 0, 0.62), (0.3,), 1),
            Part(SPHERE, (0.12, 0.05, 0.9), (0.2,), 1),
        ),
        (((180, 90, 50), (120, 120, 130)), ((40, 140, 50), (60, 120, 40))),
        against_wall=False,
    ),
    Furniture(
        "lamp",
        (
            Part(CYLINDER, (0, 0, 0.02), (0.16, 0.02), 0),
            Part(CYLINDER, (0, 0, 0.75), (0.02, 0.72), 0),
            Part(CYLINDER, (0, 0, 1.5), (0.21, 0.15), 1),
        ),
        (((50, 50, 50), (160, 140, 60)), ((250, 235, 170), (245, 245, 240))),
        against_wall=False,
    ),
    Furniture(
        "tv",
        (
            Part(BOX, (0, 0, 0.22), (0.6, 0.22, 0.22), 0),
            Part(BOX, (0, -0.05, 0.82), (0.58, 0.03, 0.34), 1),
            Part(BOX, (0, -0.02, 0.82), (0.53, 0.005, 0.3), 2),
        ),
        (((110, 80, 55), (50, 50, 55)), ((20, 20, 22),), ((40, 60, 110), (30, 90, 100))),
        against_wall=True,
    ),
)

MESH_OBJECTS = (
    MeshObject("mug", "objects/mug.obj", 0.22, "z", (200, 40, 40)),
    MeshObject("duck", "duck.obj", 0.32, "y", None),
    MeshObject("teddy bear", "teddy2_VHACD_CHs.obj", 0.42, "z", (150, 95, 50)),
    MeshObject("soccer ball", "soccerball.obj", 0.26, "z", None),
    MeshObject("tray", "tray/tray_textured2.obj", 0.5, "z", None),
    MeshObject("bunny", "bunny.obj", 0.32, "z", (215, 200, 230)),
)

FURNITURE_BY_NAME = {f.name: f for f in FURNITURE}
MESH_OBJECTS_BY_NAME = {m.name: m for m in MESH_OBJECTS}
CATEGORIES = tuple(f.name for f in FURNITURE) + tuple(m.name for m in MESH_OBJECTS)
NUM_CATEGORIES = len(CATEGORIES)
CATEGORY_ID = {name: i for i, name in enumerate(CATEGORIES)}


@dataclass(frozen=True)
class RoomType:
    name: str
    floor_pattern: str  # "planks", "tiles" or "carpet"
    floor_colours: tuple[tuple[int, int, int], ...]
    wall_colours: tuple[tuple[int, int, int], ...]
    furniture: tuple[tuple[str, float], ...]  # (category, probability of one instance); listed first = placed first
    objects: tuple[str, ...]  # small objects that may appear here
    min_objects: int
    max_objects: int


ROOM_TYPES = (
    RoomType(
        "kitchen",
        "tiles",
        ((215, 215, 205), (190, 200, 210), (200, 180, 160)),
        ((240, 230, 200), (210, 230, 215), (235, 235, 235)),
        (("fridge", 1.0), ("table", 0.9), ("chair", 0.7), ("chair", 0.4), ("plant", 0.3)),
        ("mug", "tray", "duck", "bunny"),
        1,
        3,
    ),
    RoomType(
        "living room",
        "planks",
        ((150, 105, 65), (175, 135, 90), (120, 85, 55)),
        ((225, 215, 190), (200, 210, 225), (230, 205, 195)),
        (("sofa", 1.0), ("tv", 0.9), ("table", 0.6), ("lamp", 0.7), ("plant", 0.6), ("chair", 0.3)),
        ("soccer ball", "teddy bear", "mug", "bunny", "duck"),
        1,
        3,
    ),
    RoomType(
        "bedroom",
        "carpet",
        ((140, 150, 170), (170, 150, 140), (150, 165, 140)),
        ((220, 220, 240), (240, 225, 215), (215, 235, 225)),
        (("bed", 1.0), ("lamp", 0.7), ("tv", 0.3), ("plant", 0.4), ("chair", 0.3)),
        ("teddy bear", "soccer ball", "duck", "bunny"),
        1,
        3,
    ),
    RoomType(
        "bathroom",
        "tiles",
        ((225, 225, 230), (180, 210, 215), (210, 210, 190)),
        ((200, 225, 235), (235, 235, 240), (215, 235, 220)),
        (("plant", 0.6),),
        ("duck", "tray", "bunny"),
        1,
        2,
    ),
    RoomType(
        "office",
        "carpet",
        ((120, 120, 125), (95, 110, 130), (130, 115, 100)),
        ((230, 230, 225), (215, 220, 205), (205, 215, 230)),
        (("table", 1.0), ("chair", 0.9), ("lamp", 0.6), ("plant", 0.5), ("tv", 0.3)),
        ("mug", "tray", "soccer ball", "teddy bear"),
        1,
        3,
    ),
)
ROOM_TYPE_ID = {room.name: i for i, room in enumerate(ROOM_TYPES)}
