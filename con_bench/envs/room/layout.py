"""Procedural ConRoom houses: floor plan, doorways, room types, furniture and small objects.

Everything here is a pure function of the random generator, so a seed gives the same house bit for
bit. Lengths are metres; the floor plan lives on a 0.2 m grid (``GRID``): rooms are rectangles
from recursive splits of the house outline, every wall sits on a grid line, and each pair of rooms
in a random spanning tree of the adjacency graph (plus some extra pairs) shares a 1 m doorway, so
every room is reachable. Items are placed by rejection sampling: no footprint overlaps another, no
item blocks a doorway, and free floor stays one connected region for an agent of radius
``CLEARANCE`` (so every room stays reachable however the house is furnished).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from con_bench.envs.room.catalog import (
    CATEGORY_ID,
    FURNITURE,
    FURNITURE_BY_NAME,
    ROOM_TYPE_ID,
    ROOM_TYPES,
    Furniture,
)
from con_bench.envs.room.meshes import object_mesh, primitive_triangles
from con_bench.errors import InvalidInput

GRID = 0.2  # m per floor-plan cell
WALL_THICKNESS = 0.1
WALL_HEIGHT = 2.5
DOOR_CELLS = 5  # doorway width in cells (1.0 m between wall centrelines)
MIN_ROOM_CELLS = 15  # shortest room side (3.0 m)
ROOM_COUNTS = (3, 4, 5, 6, 7, 8)
ROOM_COUNT_WEIGHTS = (0.10, 0.20, 0.25, 0.20, 0.15, 0.10)  # most houses have 4-6 rooms
ROOM_AREA = (16.0, 30.0)  # m^2 per room, uniform, before the outline is split
HOUSE_AREA = (60.0, 250.0)  # m^2, the outline's area is clipped to this
SPLIT_RANGE = (0.35, 0.65)  # a split cuts a room at this fraction of its long side (even rooms)
EXTRA_DOOR_PROBABILITY = 0.15  # doors beyond the spanning tree: a few loops, most rooms one way in
MAX_INSTANCES = (1, 2)  # a house holds at most 1 or 2 (equally likely) instances of a category ...
MAX_CHAIRS = 4  # ... except chairs
CLEARANCE = 0.3  # radius for which free floor must stay connected (the agent is 0.2 m)
CHECK_RESOLUTION = 0.1  # m per cell of the connectivity check
NUM_HEADINGS = 60  # the agent turns in 6 degree steps


@dataclass(frozen=True)
class Room:
    kind: int  # index into ROOM_TYPES
    cells: tuple[int, int, int, int]  # x0, y0, x1, y1 in grid cells (wall centrelines)
    floor_rgb: tuple[int, int, int]
    wall_rgb: tuple[int, int, int]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return tuple(c * GRID for c in self.cells)

    @property
    def inner(self) -> tuple[float, float, float, float]:
        """The floor between the walls' inner faces."""
        x0, y0, x1, y1 = self.bounds
        h = WALL_THICKNESS / 2
        return x0 + h, y0 + h, x1 - h, y1 - h


@dataclass(frozen=True)
class Wall:
    box: tuple[float, float, float, float]  # footprint x0, y0, x1, y1
    low_room: int  # room on the side of smaller x (vertical walls) or y (horizontal); -1 outside
    high_room: int
    vertical: bool  # runs along y


@dataclass(frozen=True)
class Door:
    rooms: tuple[int, int]
    box: tuple[float, float, float, float]  # the gap in the wall line (zero thickness)


@dataclass(frozen=True)
class Item:
    """A placed furniture piece or small object; one goal instance of its category."""

    category: int
    room: int
    position: tuple[float, float, float]  # footprint centre on the floor (or the table top)
    yaw: float  # radians about z
    colours: tuple[tuple[int, int, int], ...]  # furniture: one colour per palette slot; objects: ()
    box: tuple[float, float, float, float, float, float]  # world AABB x0, y0, z0, x1, y1, z1

    @property
    def footprint(self) -> tuple[float, float, float, float]:
        return self.box[0], self.box[1], self.box[3], self.box[4]


@dataclass(frozen=True)
class HouseLayout:
    size_cells: tuple[int, int]  # house width (x) and depth (y) in grid cells
    rooms: tuple[Room, ...]
    walls: tuple[Wall, ...]
    doors: tuple[Door, ...]
    items: tuple[Item, ...]
    texture_seed: int  # seeds the floor patterns

    @property
    def size(self) -> tuple[float, float]:
        return self.size_cells[0] * GRID, self.size_cells[1] * GRID


def furniture_triangles(furniture: Furniture, colours, position, yaw) -> tuple[np.ndarray, np.ndarray]:
    """World triangles (T, 3, 3) and their colours (T, 3) of one furniture piece."""
    rotation = yaw_matrix(yaw)
    tris, cols = [], []
    for part in furniture.parts:
        t = primitive_triangles(part.shape, part.centre, part.size)
        tris.append(t @ rotation.T + np.asarray(position))
        cols.append(np.tile(np.asarray(colours[part.colour], np.uint8), (len(t), 1)))
    return np.concatenate(tris), np.concatenate(cols)


def object_triangles(name: str, position, yaw) -> tuple[np.ndarray, np.ndarray]:
    mesh = object_mesh(name)
    vertices = mesh.vertices @ yaw_matrix(yaw).T + np.asarray(position)
    return vertices[mesh.faces], mesh.face_colours


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _local_extent(furniture: Furniture) -> np.ndarray:
    """(2, 3) local AABB of a furniture piece."""
    points = np.concatenate([primitive_triangles(p.shape, p.centre, p.size).reshape(-1, 3) for p in furniture.parts])
    return np.stack([points.min(0), points.max(0)])


_FURNITURE_EXTENT = {f.name: _local_extent(f) for f in FURNITURE}


# -- the floor plan -----------------------------------------------------------------------------
def _split_rooms(rng: np.random.Generator, width: int, depth: int, n_rooms: int) -> list[tuple[int, int, int, int]]:
    rooms = [(0, 0, width, depth)]
    while len(rooms) < n_rooms:
        splittable = [r for r in rooms if max(r[2] - r[0], r[3] - r[1]) >= 2 * MIN_ROOM_CELLS]
        if not splittable:
            break
        room = max(splittable, key=lambda r: (r[2] - r[0]) * (r[3] - r[1]))
        rooms.remove(room)
        x0, y0, x1, y1 = room
        along_x = x1 - x0 >= y1 - y0
        low, high = (x0, x1) if along_x else (y0, y1)
        first = max(low + MIN_ROOM_CELLS, low + int(np.ceil(SPLIT_RANGE[0] * (high - low))))
        last = min(high - MIN_ROOM_CELLS, low + int(SPLIT_RANGE[1] * (high - low)))
        cut = int(rng.integers(first, max(first, last) + 1))
        rooms += [(x0, y0, cut, y1), (cut, y0, x1, y1)] if along_x else [(x0, y0, x1, cut), (x0, cut, x1, y1)]
    return sorted(rooms, key=lambda r: -(r[2] - r[0]) * (r[3] - r[1]))


def _shared_edges(rooms) -> list[tuple[int, int, bool, int, int, int]]:
    """(a, b, vertical, line, start, end) for every pair of rooms whose walls share room for a door."""
    edges = []
    for a, ra in enumerate(rooms):
        for b, rb in enumerate(rooms):
            if b <= a:
                continue
            for vertical, (lo_a, hi_a, lo_b, hi_b, s0a, s1a, s0b, s1b) in (
                (True, (ra[0], ra[2], rb[0], rb[2], ra[1], ra[3], rb[1], rb[3])),
                (False, (ra[1], ra[3], rb[1], rb[3], ra[0], ra[2], rb[0], rb[2])),
            ):
                line = hi_a if hi_a == lo_b else (lo_a if lo_a == hi_b else None)
                if line is None:
                    continue
                start, end = max(s0a, s0b), min(s1a, s1b)
                if end - start >= DOOR_CELLS + 2:
                    edges.append((a, b, vertical, line, start, end))
    return edges


def _doors(rng: np.random.Generator, rooms) -> list[tuple[int, int, bool, int, int]]:
    """(a, b, vertical, line, first cell of the gap) for a spanning tree plus some extra doors."""
    edges = _shared_edges(rooms)
    order = rng.permutation(len(edges))
    parent = list(range(len(rooms)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    doors = []
    for k in order:
        a, b, vertical, line, start, end = edges[k]
        joins = root(a) != root(b)
        if joins or rng.random() < EXTRA_DOOR_PROBABILITY:
            parent[root(a)] = root(b)
            doors.append((a, b, vertical, line, int(rng.integers(start + 1, end - DOOR_CELLS))))
    return doors


def wall_boxes(room_grid: np.ndarray, door_units: set) -> list[Wall]:
    """Merge the unit edges between different rooms (or a room and outside) into wall boxes."""
    depth, width = room_grid.shape
    padded = np.pad(room_grid, 1, constant_values=-1)
    walls = []
    h = WALL_THICKNESS / 2
    for vertical in (True, False):
        lines = range(width + 1) if vertical else range(depth + 1)
        run_length = depth if vertical else width
        for line in lines:
            run = None
            for s in range(run_length + 1):
                if s < run_length:
                    if vertical:
                        low, high = padded[s + 1, line], padded[s + 1, line + 1]
                    else:
                        low, high = padded[line, s + 1], padded[line + 1, s + 1]
                    key = (low, high) if low != high and (vertical, line, s) not in door_units else None
                else:
                    key = None
                if run is not None and key != run[1]:
                    start, (low_room, high_room) = run
                    a, b = start * GRID - h, s * GRID + h
                    c0, c1 = line * GRID - h, line * GRID + h
                    box = (c0, a, c1, b) if vertical else (a, c0, b, c1)
                    walls.append(Wall(box, int(low_room), int(high_room), vertical))
                    run = None
                if key is not None and run is None:
                    run = (s, key)
    return walls


# -- furnishing ---------------------------------------------------------------------------------
class _FloorCheck:
    """Keeps free floor connected for a disc of radius CLEARANCE while items are added."""

    def __init__(self, size: tuple[float, float], walls: list[Wall]):
        width, depth = size
        self.xs = (np.arange(int(round(width / CHECK_RESOLUTION))) + 0.5) * CHECK_RESOLUTION
        self.ys = (np.arange(int(round(depth / CHECK_RESOLUTION))) + 0.5) * CHECK_RESOLUTION
        self.blocked = np.zeros((len(self.ys), len(self.xs)), dtype=bool)
        for wall in walls:
            self.blocked |= self._near(wall.box)

    def _near(self, box) -> np.ndarray:
        x0, y0, x1, y1 = box
        dx = np.maximum(np.maximum(x0 - self.xs, self.xs - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - self.ys, self.ys - y1), 0.0)
        return dx[None, :] ** 2 + dy[:, None] ** 2 < CLEARANCE**2

    def try_add(self, box) -> bool:
        blocked = self.blocked | self._near(box)
        labels, n = ndimage.label(~blocked)
        big = np.bincount(labels.ravel())[1:] >= 25  # pockets under 0.25 m^2 do not count
        if n == 0 or big.sum() != 1:
            return False
        self.blocked = blocked
        return True


def _overlaps(a, b, margin: float) -> bool:
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin


def _inside(box, area) -> bool:
    return box[0] >= area[0] and box[1] >= area[1] and box[2] <= area[2] and box[3] <= area[3]


def make_item(name: str, room: int, position, yaw: float = 0.0, colours=None) -> Item:
    """An item of category ``name`` standing at ``position`` (footprint centre; z is the height of
    what it stands on), for hand-built houses. Furniture takes each palette slot's first colour
    unless ``colours`` are given."""
    if name not in CATEGORY_ID:
        raise InvalidInput(f"unknown category {name!r}; known: {sorted(CATEGORY_ID)}")
    furniture = FURNITURE_BY_NAME.get(name)
    if furniture is not None:
        extent = _FURNITURE_EXTENT[name]
        colours = tuple(tuple(slot[0]) for slot in furniture.palette) if colours is None else tuple(colours)
    else:
        half = object_mesh(name).half_extents
        extent, colours = np.stack([-half * [1, 1, 0], half * [1, 1, 2]]), ()
    position = tuple(float(v) for v in position)
    return Item(CATEGORY_ID[name], room, position, float(yaw), colours, _rotated_box(extent, position, yaw))


def _rotated_box(extent: np.ndarray, position, yaw: float) -> tuple[float, ...]:
    corners = np.array([[x, y, z] for x in extent[:, 0] for y in extent[:, 1] for z in extent[:, 2]])
    world = corners @ yaw_matrix(yaw).T + np.asarray(position)
    low, high = world.min(0), world.max(0)
    return tuple(float(v) for v in (*low, *high))


def _place_furniture(rng, furniture: Furniture, room_index: int, room: Room, state) -> Item | None:
    extent = _FURNITURE_EXTENT[furniture.name]
    x0, y0, x1, y1 = room.inner
    for _ in range(40):
        if furniture.against_wall:
            side = int(rng.integers(4))  # the wall its back is against: south, east, north, west
            yaw = side * np.pi / 2
            back = -extent[0, 1] + 0.02
            half_width = (extent[1, 0] - extent[0, 0]) / 2
            along = [x0, y0, x0, y0][side] + half_width + rng.random() * ([x1 - x0, y1 - y0] * 2)[side]
            along = min(along, [x1, y1, x1, y1][side] - half_width)
            position = [(along, y0 + back), (x1 - back, along), (along, y1 - back), (x0 + back, along)][side]
        else:
            yaw = int(rng.integers(4)) * np.pi / 2
            position = (x0 + rng.random() * (x1 - x0), y0 + rng.random() * (y1 - y0))
        box = _rotated_box(extent, (*position, 0.0), yaw)
        footprint = (box[0], box[1], box[3], box[4])
        if not _inside(footprint, room.inner) or any(_overlaps(footprint, f, 0.1) for f in state["footprints"]):
            continue
        if any(_overlaps(footprint, zone, 0.0) for zone in state["door_zones"]):
            continue
        if not state["floor"].try_add(footprint):
            continue
        colours = tuple(tuple(int(c) for c in slot[rng.integers(len(slot))]) for slot in furniture.palette)
        state["footprints"].append(footprint)
        return make_item(furniture.name, room_index, (*position, 0.0), yaw, colours)
    return None


def _place_object(rng, name: str, room_index: int, room: Room, tables: list[Item], state) -> Item | None:
    half = object_mesh(name).half_extents
    extent = np.stack([-half * [1, 1, 0], half * [1, 1, 2]])
    for _ in range(40):
        yaw = float(rng.random() * 2 * np.pi)
        on_table = tables and rng.random() < 0.5
        if on_table:
            table = tables[rng.integers(len(tables))]
            tx0, ty0, _, tx1, ty1, top = table.box
            area = (tx0 + 0.05, ty0 + 0.05, tx1 - 0.05, ty1 - 0.05)
            z = top
        else:
            area, z = room.inner, 0.0
        position = (area[0] + rng.random() * (area[2] - area[0]), area[1] + rng.random() * (area[3] - area[1]), z)
        box = _rotated_box(extent, position, yaw)
        footprint = (box[0], box[1], box[3], box[4])
        if not _inside(footprint, area) or any(_overlaps(footprint, f, 0.05) for f in state["object_footprints"]):
            continue
        if not on_table:
            if any(_overlaps(footprint, f, 0.1) for f in state["footprints"]):
                continue
            if any(_overlaps(footprint, zone, 0.0) for zone in state["door_zones"]):
                continue
            if not state["floor"].try_add(footprint):
                continue
            state["footprints"].append(footprint)
        state["object_footprints"].append(footprint)
        return make_item(name, room_index, position, yaw)
    return None


# -- the house ----------------------------------------------------------------------------------
def generate_house(rng: np.random.Generator, num_rooms: int | None = None) -> HouseLayout:
    """A furnished house of ``num_rooms`` rooms (3-8 at random when None, weighted toward 4-6;
    fewer when the outline cannot be split that often)."""
    if num_rooms is None:
        n_rooms = int(rng.choice(ROOM_COUNTS, p=ROOM_COUNT_WEIGHTS))
    else:
        n_rooms = int(num_rooms)
        if not 1 <= n_rooms <= max(ROOM_COUNTS):
            raise InvalidInput(f"num_rooms must be in 1..{max(ROOM_COUNTS)}, got {num_rooms}")
    area = float(np.clip(rng.uniform(*ROOM_AREA, size=n_rooms).sum(), *HOUSE_AREA))
    aspect = rng.uniform(0.75, 1.33)
    width = max(MIN_ROOM_CELLS + 4, int(round(np.sqrt(area * aspect) / GRID)))
    depth = max(MIN_ROOM_CELLS + 4, int(round(np.sqrt(area / aspect) / GRID)))
    cells = _split_rooms(rng, width, depth, n_rooms)

    kinds = [ROOM_TYPE_ID["living room"]]
    others = [ROOM_TYPE_ID[k] for k in ("kitchen", "bedroom", "bathroom", "office")]
    kinds += [int(k) for k in rng.permutation(others)[: len(cells) - 1]]
    repeats = [ROOM_TYPE_ID[k] for k in ("bedroom", "bedroom", "bathroom", "office")]
    kinds += [int(rng.choice(repeats)) for _ in range(len(cells) - len(kinds))]
    if len(cells) == 1:
        kinds = [int(rng.choice([ROOM_TYPE_ID["living room"], ROOM_TYPE_ID["bedroom"], ROOM_TYPE_ID["office"]]))]
    rooms = []
    for c, kind in zip(cells, kinds):
        rtype = ROOM_TYPES[kind]
        floor = rtype.floor_colours[rng.integers(len(rtype.floor_colours))]
        wall = rtype.wall_colours[rng.integers(len(rtype.wall_colours))]
        rooms.append(Room(kind, c, floor, wall))

    room_grid = np.full((depth, width), -1, dtype=np.int64)
    for i, (x0, y0, x1, y1) in enumerate(cells):
        room_grid[y0:y1, x0:x1] = i
    door_units, doors, door_zones = set(), [], []
    for a, b, vertical, line, first in _doors(rng, cells):
        for s in range(first, first + DOOR_CELLS):
            door_units.add((vertical, line, s))
        lo, hi, at = first * GRID, (first + DOOR_CELLS) * GRID, line * GRID
        box = (at, lo, at, hi) if vertical else (lo, at, hi, at)
        doors.append(Door((a, b), box))
        door_zones.append(
            (at - 0.8, lo - 0.1, at + 0.8, hi + 0.1) if vertical else (lo - 0.1, at - 0.8, hi + 0.1, at + 0.8)
        )
    walls = wall_boxes(room_grid, door_units)

    state = {
        "footprints": [],
        "object_footprints": [],
        "door_zones": door_zones,
        "floor": _FloorCheck((width * GRID, depth * GRID), walls),
    }
    items: list[Item] = []
    count = dict.fromkeys(CATEGORY_ID, 0)
    cap = {name: int(rng.choice(MAX_INSTANCES)) for name in CATEGORY_ID}
    cap["chair"] = MAX_CHAIRS

    def room_for(name: str) -> bool:
        return count[name] < cap[name]

    for i, room in enumerate(rooms):
        rtype = ROOM_TYPES[room.kind]
        tables = []
        for name, probability in rtype.furniture:
            if rng.random() < probability and room_for(name):
                item = _place_furniture(rng, FURNITURE_BY_NAME[name], i, room, state)
                if item is not None:
                    items.append(item)
                    count[name] += 1
                    if FURNITURE_BY_NAME[name].top_height is not None:
                        tables.append(item)
        for _ in range(int(rng.integers(rtype.min_objects, rtype.max_objects + 1))):
            name = rtype.objects[rng.integers(len(rtype.objects))]
            if not room_for(name):
                continue
            item = _place_object(rng, name, i, room, tables, state)
            if item is not None:
                items.append(item)
                count[name] += 1

    texture_seed = int(rng.integers(2**63))
    return HouseLayout((width, depth), tuple(rooms), tuple(walls), tuple(doors), tuple(items), texture_seed)
