"""Hand-built ConRoom houses for tests that need exact geometry."""

from __future__ import annotations

import numpy as np

from con_bench.envs.room.catalog import ROOM_TYPE_ID
from con_bench.envs.room.layout import HouseLayout, Room, make_item, wall_boxes


def two_rooms_no_door() -> HouseLayout:
    """Two 4 x 4 m rooms side by side (x in 0..4 and 4..8), a wall at x = 4 and no doorway.
    Room 0 holds a plant, a chair and a tray at (2, 2.6); room 1 a tray just behind the wall."""
    kind = ROOM_TYPE_ID["living room"]
    rooms = (
        Room(kind, (0, 0, 20, 20), (150, 110, 70), (220, 210, 190)),
        Room(kind, (20, 0, 40, 20), (150, 110, 70), (200, 210, 225)),
    )
    grid = np.zeros((20, 40), dtype=np.int64)
    grid[:, 20:] = 1
    items = (
        make_item("plant", 0, (0.6, 3.4, 0.0)),
        make_item("chair", 0, (0.6, 0.6, 0.0)),
        make_item("tray", 0, (2.0, 2.6, 0.0)),
        make_item("tray", 1, (4.35, 2.0, 0.0)),
    )
    return HouseLayout((40, 20), rooms, tuple(wall_boxes(grid, set())), (), items, texture_seed=0)
