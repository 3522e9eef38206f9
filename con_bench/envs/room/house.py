"""One ConRoom house as the env uses it: geometry, lattice, success, visibility and rendering.

``House`` is built from a ``HouseLayout`` and knows nothing about tasks or poses over time: it
answers questions about a pose (where an action leads, what the camera shows, which instances
count as found, which cells are in view) and hands privileged agents a ``PrivilegedScene``, a
self-contained read-only snapshot that stays valid for its house after the env has moved on.
``ConRoomEnv`` (env.py) wraps it with the task stream, the agent's pose and Gymnasium's API.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order

from con_bench.envs.planning import (
    CellSteering,
    NavGraph,
    PrivilegedScene,
    distances_to,
    goal_distance_table,
    read_only,
)
from con_bench.envs.room.collision import HouseCollision
from con_bench.envs.room.layout import GRID, NUM_HEADINGS, HouseLayout
from con_bench.envs.room.navigation import (
    HEADING_STEP,
    MOVE_BACKWARD,
    MOVE_FORWARD,
    STOP,
    TURN_LEFT,
    TURN_LEFT_SMALL,
    TURN_RIGHT,
    TURN_RIGHT_SMALL,
    Lattice,
    footprint_distance,
    grid_cell,
    heading_yaw,
    move_target,
)
from con_bench.envs.room.raster import Camera, Rasteriser
from con_bench.envs.room.scene import HouseScene, floor_texture, raster_scene

RENDERERS = ("raster", "tiny", "egl")
PLAN_MARGIN = 0.1  # planners aim this much inside the success distance: the real pose is off-centre
FAR = 30.0  # metres: depth beyond this is clipped
VIEW_MARGIN = 0.05  # a success pose must show the instance this far (share of the frame) inside the border
MOVE_ACTIONS = (MOVE_FORWARD, MOVE_BACKWARD, TURN_LEFT, TURN_RIGHT, TURN_LEFT_SMALL, TURN_RIGHT_SMALL)


class GoalDistances:
    """Lattice distances to success for each goal category (in actions, rounded), computed when
    first asked for."""

    def __init__(
        self, next_state: np.ndarray, step_cost: np.ndarray, goal_states: dict[int, np.ndarray], stop_cost: int
    ):
        self._next_state = read_only(next_state)  # read-only: its reversed graph is cached between goals
        self._step_cost = step_cost
        self._goal_states = goal_states
        self._stop_cost = stop_cost
        self._cache: dict[int, np.ndarray] = {}

    def __getitem__(self, goal: int) -> np.ndarray:
        goal = int(goal)
        if goal not in self._cache:
            mask = np.zeros(len(self._next_state), dtype=bool)
            states = self._goal_states.get(goal)
            if states is not None:
                mask[states] = True
            dist = distances_to(self._next_state, mask, self._step_cost)  # inf everywhere without states
            table = goal_distance_table(dist, self._stop_cost)
            table.flags.writeable = False
            self._cache[goal] = table
        return self._cache[goal]


class RoomDynamics:
    """ConRoom's exact motion model over poses (x, y, heading index), and the grid geometry that
    planners need to steer by it. Self-contained: it holds one house's collision shapes."""

    move_forward = MOVE_FORWARD
    heading_step = HEADING_STEP  # turn action -> change of heading index
    num_headings = NUM_HEADINGS
    cell_size = GRID

    def __init__(self, collision: HouseCollision, columns: int, rows: int):
        self.collision = collision
        self.grid_shape = (rows, columns)  # cell = row * columns + column

    def step(self, pose: tuple, action: int) -> tuple:
        """The pose ``action`` leads to; a move that would collide leaves the agent in place."""
        x, y, heading = pose
        if action in (MOVE_FORWARD, MOVE_BACKWARD):
            nx, ny = move_target(x, y, heading, action)
            if self.cell_of(nx, ny) < 0 or self.collision.collides(nx, ny):
                return pose
            return nx, ny, heading
        if action in HEADING_STEP:
            return x, y, (heading + HEADING_STEP[action]) % NUM_HEADINGS
        return pose  # stop

    def cell_of(self, x: float, y: float) -> int:
        """The cell holding point (x, y); -1 off the grid."""
        rows, columns = self.grid_shape
        return grid_cell(x, y, columns, rows)

    def state_of(self, pose: tuple) -> int:
        return self.cell_of(pose[0], pose[1]) * NUM_HEADINGS + int(pose[2])

    @staticmethod
    def yaw(heading: int) -> float:
        return heading_yaw(heading)


class House:
    """One house ready to be navigated: see the module docstring.

    Args:
        layout: the house.
        camera: the agent's camera.
        num_actions: 6, or 7 with the stop action.
        success_distance: metres from the camera's floor point to an instance's footprint.
        min_visible_pixels: pixels of the instance mask an instance needs to count as seen.
        renderer: one of ``RENDERERS``: "raster" (built in) or pybullet's "tiny" or "egl".
    """

    def __init__(
        self,
        layout: HouseLayout,
        camera: Camera,
        num_actions: int,
        success_distance: float,
        min_visible_pixels: int,
        renderer: str = "raster",
        rasteriser: Rasteriser | None = None,
    ):
        self.layout = layout
        self.camera = camera
        self.num_actions = num_actions
        self.success_distance = success_distance
        self.min_visible_pixels = min_visible_pixels
        self.renderer = renderer
        pybullet_renders = renderer != "raster"
        # pybullet answers line-of-sight queries here, and renders where asked to.
        self.scene = HouseScene(
            layout, visuals=pybullet_renders, floor="rooms" if pybullet_renders else None, egl=renderer == "egl"
        )
        self.collision = HouseCollision(layout)
        self.lattice = Lattice(layout, self.collision, num_actions)
        self.dynamics = RoomDynamics(self.collision, self.lattice.columns, self.lattice.rows)
        self._rasteriser = rasteriser if rasteriser is not None else Rasteriser(camera)
        self._raster = None if pybullet_renders else raster_scene(layout, floor_texture(layout))
        self._body_ids = np.zeros(max(self.scene.body_item, default=0) + 2, dtype=np.int32)  # body -> item + 1
        for body, k in self.scene.body_item.items():
            self._body_ids[body] = k + 1
        self.item_cells = [self._cells_under(item.footprint) for item in layout.items]
        self.footprints = np.array([item.footprint for item in layout.items], dtype=np.float64).reshape(-1, 4)
        self.item_category = np.array([item.category for item in layout.items], dtype=np.int64)
        self.instance_states: list[np.ndarray] = []
        self.scene_goals = np.zeros(0, dtype=np.int64)
        self.goal_distance: GoalDistances | None = None
        self._cell_steering: CellSteering | None = None

    def close(self) -> None:
        self.scene.close()

    # -- set-up ---------------------------------------------------------------------------------
    def main_region(self) -> np.ndarray:
        """(num_cells,) bool: the free cells of the largest 8-connected free region."""
        lat = self.lattice
        free = ~lat.blocked.reshape(lat.rows, lat.columns)
        labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
        main = np.argmax(np.bincount(labels.ravel())[1:]) + 1
        return (labels == main).ravel()

    def reachable_cells(self, state: int) -> np.ndarray:
        """(num_cells,) bool: the free cells whose every heading the lattice reaches from ``state``."""
        next_state = self.lattice.next_state
        n, a = next_state.shape
        graph = csr_matrix(
            (np.ones(n * a, dtype=np.int8), (np.repeat(np.arange(n), a), next_state.ravel())), shape=(n, n)
        )
        states = breadth_first_order(graph, state, directed=True, return_predecessors=False)
        cells = np.zeros(self.lattice.num_cells, dtype=bool)
        cells[states // NUM_HEADINGS] = True  # turning in place reaches every heading of a cell
        return cells & ~self.lattice.blocked

    def settle(self, start_state: int, stop_cost: int) -> None:
        """Compute what counts as finding each instance from the poses reachable from
        ``start_state``, the goal categories that can be found, and their lattice distances."""
        reachable = self.reachable_cells(start_state)
        self.instance_states = [self.success_states(k, reachable) for k in range(len(self.layout.items))]
        goal_states: dict[int, list[np.ndarray]] = {}
        for item, states in zip(self.layout.items, self.instance_states):
            if len(states):
                goal_states.setdefault(item.category, []).append(states)
        self._goal_states = {g: np.unique(np.concatenate(s)) for g, s in goal_states.items()}
        self.scene_goals = np.array(sorted(self._goal_states), dtype=np.int64)
        self.goal_distance = GoalDistances(
            self.lattice.next_state, self.lattice.step_cost, self._goal_states, stop_cost
        )
        self._goal_cells = [np.unique(self._goal_states[g] // NUM_HEADINGS) for g in self.scene_goals]

    def floor_distances(self, x: float, y: float) -> np.ndarray:
        """(scene goals,) metres along the free floor (8-connected cells) from (x, y) to the nearest
        cell that finds each scene goal; inf where none is reachable."""
        if self._cell_steering is None:
            self._cell_steering = CellSteering(self.dynamics)
        here = np.zeros(self.lattice.num_cells, dtype=bool)
        here[self.lattice.cell_of(x, y)] = True
        cost = np.where(self.lattice.blocked, np.inf, 1.0)
        cost[here] = 1.0  # the agent may stand in a cell whose centre is blocked
        field = self._cell_steering.distances(cost, here) * GRID
        return np.array([field[cells].min() for cells in self._goal_cells])

    def _cells_under(self, footprint) -> np.ndarray:
        x0, y0, x1, y1 = footprint
        c = self.lattice.centres
        inside = (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1)
        centre = self.lattice.cell_of((x0 + x1) / 2, (y0 + y1) / 2)
        return np.union1d(np.flatnonzero(inside), [centre]).astype(np.int64)

    def success_states(self, k: int, reachable: np.ndarray) -> np.ndarray:
        """Lattice states from whose cell centre instance k is within reach (less PLAN_MARGIN), with
        one of three points on its vertical axis in view (with a margin) and in the line of sight
        (a pybullet ray through the point hits the instance first)."""
        item = self.layout.items[k]
        lat = self.lattice
        dist = footprint_distance(lat.centres[:, 0], lat.centres[:, 1], item.footprint)
        cells = np.flatnonzero((dist <= self.success_distance - PLAN_MARGIN) & reachable)
        if len(cells) == 0:
            return np.zeros(0, dtype=np.int64)
        x0, y0, z0, x1, y1, z1 = item.box
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        targets = np.array([[cx, cy, z0 + f * (z1 - z0)] for f in (0.25, 0.5, 0.9)])
        eyes = np.column_stack([lat.centres[cells], np.full(len(cells), self.camera.height_m)])
        starts, aims = np.repeat(eyes, len(targets), 0), np.tile(targets, (len(cells), 1))
        # Rays run on past the aim point: it may be in the air (above a seat, inside an open tray).
        hits = self.scene.first_hits(starts, starts + 2.5 * (aims - starts))
        sees = hits.reshape(len(cells), len(targets)) == k
        # Project the targets into the camera at every heading at once: (cells, targets, headings).
        bases = np.array([self.camera.basis(heading_yaw(h)) for h in range(NUM_HEADINGS)])  # (H, 3 axes, 3)
        offset = targets[None, :, :] - eyes[:, None, :]
        zc, xc, yc = np.einsum("ctk,hak->acth", offset, bases)
        cam = self.camera
        u = cam.width / 2 + cam.focal * xc / np.maximum(zc, 1e-6)
        v = cam.height / 2 - cam.focal * yc / np.maximum(zc, 1e-6)
        in_view = (zc > 0.1) & (u > VIEW_MARGIN * cam.width) & (u < (1 - VIEW_MARGIN) * cam.width)
        in_view &= (v > VIEW_MARGIN * cam.height) & (v < (1 - VIEW_MARGIN) * cam.height)
        ok = (in_view & sees[:, :, None]).any(axis=1)  # (cells, headings)
        cell_index, heading = np.nonzero(ok)
        return np.sort(cells[cell_index] * NUM_HEADINGS + heading)

    def privileged_scene(self, require_stop: bool) -> PrivilegedScene:
        lat = self.lattice
        nav = NavGraph(
            state_cell=read_only(lat.state_cell),
            next_state=read_only(lat.next_state),
            free_next_state=read_only(lat.free_next_state),
            entered_cell=read_only(lat.entered_cell),
            move_actions=MOVE_ACTIONS,
            stop_action=STOP if require_stop else None,
        )
        object_cells: dict[int, set] = {}
        success_states: dict[tuple[int, int], list] = {}
        for item, cells, states in zip(self.layout.items, self.item_cells, self.instance_states):
            if not len(states):
                continue
            object_cells.setdefault(item.category, set()).update(int(c) for c in cells)
            for c in cells:
                success_states.setdefault((item.category, int(c)), []).append(states)
        return PrivilegedScene(
            nav_graph=nav,
            goal_distance=self.goal_distance,
            blocked_cells=read_only(lat.blocked),
            object_cells={g: tuple(sorted(c)) for g, c in object_cells.items()},
            layout=self.layout,
            success_states={key: read_only(np.unique(np.concatenate(v))) for key, v in success_states.items()},
            dynamics=self.dynamics,
        )

    # -- a pose ---------------------------------------------------------------------------------
    def render(self, x: float, y: float, heading: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, ids (H, W) int32: item index + 1, 0 for
        walls, floor and ceiling) of the view from pose (x, y, heading)."""
        yaw = heading_yaw(heading)
        if self._raster is not None:
            return self._rasteriser.render(self._raster, x, y, yaw)
        return self._pybullet_render(x, y, yaw)

    def _pybullet_render(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import pybullet

        cam = self.camera
        forward, _, up = cam.basis(yaw)
        eye = np.array([x, y, cam.height_m])
        view = pybullet.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
        near = 0.05
        proj = pybullet.computeProjectionMatrixFOV(cam.vertical_fov_degrees, cam.width / cam.height, near, FAR)
        kind = pybullet.ER_TINY_RENDERER if self.renderer == "tiny" else pybullet.ER_BULLET_HARDWARE_OPENGL
        _, _, rgba, depth_buffer, seg = pybullet.getCameraImage(
            cam.width, cam.height, view, proj, shadow=0, renderer=kind, physicsClientId=self.scene.client
        )
        rgb = np.ascontiguousarray(np.reshape(rgba, (cam.height, cam.width, 4))[..., :3], dtype=np.uint8)
        d = np.reshape(depth_buffer, (cam.height, cam.width))
        depth = (FAR * near / (FAR - (FAR - near) * d)).astype(np.float32)
        seg = np.reshape(seg, (cam.height, cam.width)).astype(np.int64)
        lookup = self._body_ids
        ids = np.where((seg >= 0) & (seg < len(lookup)), lookup[np.clip(seg, 0, len(lookup) - 1)], 0)
        return rgb, depth, ids.astype(np.int32)

    def instance_pixels(self, ids: np.ndarray) -> np.ndarray:
        """(num_items,) pixels of each instance in an id image."""
        return self._rasteriser.id_counts(ids, len(self.layout.items) + 1)[1:]

    def instances_found(self, x: float, y: float, ids: np.ndarray) -> np.ndarray:
        """(num_items,) bool: each instance is near enough to (x, y) and covers enough of the view
        ``ids`` to count as found."""
        near = footprint_distance(x, y, self.footprints.T) <= self.success_distance
        return near & (self.instance_pixels(ids) >= self.min_visible_pixels)

    def visible_cells(self, x: float, y: float, heading: int, depth: np.ndarray, stride: int = 6) -> np.ndarray:
        """Cells the camera sees from the pose (from the depth of every ``stride``-th pixel), plus the
        cells within 0.6 m of it, which the camera looks over."""
        cam = self.camera
        forward, right, up = cam.basis(heading_yaw(heading))
        rows = np.arange(stride // 2, cam.height, stride)
        cols = np.arange(stride // 2, cam.width, stride)
        a = (cols + 0.5 - cam.width / 2) / cam.focal
        b = -(rows + 0.5 - cam.height / 2) / cam.focal
        d = np.minimum(depth[np.ix_(rows, cols)].astype(np.float64), 20.0)
        direction = forward[None, None, :] + a[None, :, None] * right + b[:, None, None] * up
        points = np.array([x, y, cam.height_m]) + d[..., None] * direction
        # A point on a surface belongs to the cell just behind it along the ray.
        points = points + 0.02 * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
        col = np.floor(points[..., 0] / GRID).astype(np.int64)
        row = np.floor(points[..., 1] / GRID).astype(np.int64)
        lat = self.lattice
        ok = (col >= 0) & (col < lat.columns) & (row >= 0) & (row < lat.rows)
        seen = row[ok] * lat.columns + col[ok]
        near = np.flatnonzero(np.hypot(lat.centres[:, 0] - x, lat.centres[:, 1] - y) <= 0.6)
        return np.union1d(seen, near)
