import gc
import os

import gymnasium as gym
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env

import con_bench  # noqa: F401  (registers the envs)
from con_bench.envs.experts import OracleExpert
from con_bench.envs.room.catalog import CATEGORIES, NUM_CATEGORIES
from con_bench.envs.room.collision import HouseCollision
from con_bench.envs.room.env import ConRoomEnv
from con_bench.envs.room.layout import generate_house
from con_bench.envs.room.navigation import (
    MOVE_BACKWARD,
    MOVE_FORWARD,
    STOP,
    TURN_LEFT,
    TURN_RIGHT_SMALL,
    footprint_distance,
)
from con_bench.envs.room.scene import HouseScene
from con_bench.envs.task_stream import PUBLIC_INFO_KEYS
from tests.room_houses import two_rooms_no_door

TRAY_NEAR, TRAY_BEHIND_WALL = 2, 3  # item indices in two_rooms_no_door()


def test_gymnasium_check_env():
    check_env(gym.make("ConRoom-v0", render_mode="rgb_array").unwrapped, skip_render_check=False)
    check_env(gym.make("ConRoom-v0", require_stop=True, depth=True, image_size=(56, 98)).unwrapped)


def test_stable_baselines3_check_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(ConRoomEnv(image_size=(112, 197)), warn=True)


def test_spaces_info_and_goals():
    env = gym.make("ConRoom-v0", depth=True)
    assert env.observation_space["image"].shape == (224, 394, 3)
    assert env.action_space == gym.spaces.Discrete(6)
    assert NUM_CATEGORIES >= 12 and env.observation_space["goal"].n == NUM_CATEGORIES
    obs, info = env.reset(seed=3)
    assert set(info) == set(PUBLIC_INFO_KEYS)
    assert obs["image"].dtype == np.uint8 and obs["depth"].dtype == np.float32
    assert obs in env.observation_space
    assert info["goal_text"] == f"find a {CATEGORIES[obs['goal']]}"
    assert 0 < info["shortest_path_length"] < 1000
    obs2, *_ = env.step(0)
    assert not np.shares_memory(obs["image"], obs2["image"])  # observations are not reused buffers
    env.close()


def test_same_seed_same_house_and_frames():
    a, b = ConRoomEnv(), ConRoomEnv()
    obs_a, _ = a.reset(seed=11)
    obs_b, _ = b.reset(seed=11)
    assert a.layout == b.layout and (a.x, a.y, a.heading) == (b.x, b.y, b.heading)
    assert np.array_equal(obs_a["image"], obs_b["image"])
    for action in np.random.default_rng(0).integers(6, size=40):
        obs_a, ra, _, _, info_a = a.step(int(action))
        obs_b, rb, _, _, info_b = b.step(int(action))
        assert np.array_equal(obs_a["image"], obs_b["image"]) and info_a == info_b
    a.reset(seed=12)
    assert a.layout != b.layout
    a.close()
    b.close()


@pytest.mark.parametrize("seed", range(12))
def test_generated_houses_are_sound(seed):
    env = ConRoomEnv()
    env.reset(seed=seed)
    layout = env.layout
    assert 3 <= len(layout.rooms) <= 8
    # Every room is reachable from the start.
    reachable = env.house.reachable_cells(env.state).reshape(env.lattice.rows, env.lattice.columns)
    for room in layout.rooms:
        x0, y0, x1, y1 = room.cells
        assert reachable[y0:y1, x0:x1].any(), f"room {room} unreachable"
    # No two footprints on the floor overlap, nor two objects on one table; all lie inside their room.
    on_floor = [item for item in layout.items if item.position[2] == 0.0]
    on_tables = [item for item in layout.items if item.position[2] > 0.0]
    for group in (on_floor, on_tables):
        for i, a in enumerate(group):
            for b in group[i + 1 :]:
                fa, fb = a.footprint, b.footprint
                assert fa[2] <= fb[0] or fb[2] <= fa[0] or fa[3] <= fb[1] or fb[3] <= fa[1], (a, b)
    for item in layout.items:
        x0, y0, x1, y1 = layout.rooms[item.room].inner
        f = item.footprint
        assert x0 <= f[0] and y0 <= f[1] and f[2] <= x1 and f[3] <= y1
        if item.position[2] > 0.0:  # stands on a table that holds it
            assert any(
                t.box[5] == item.position[2] and t.footprint[0] <= f[0] and f[2] <= t.footprint[2] for t in on_floor
            )
    # The agent starts in free space and every goal it can be given has a finite shortest path.
    assert not env.house.collision.collides(env.x, env.y)
    for goal in env.scene_goals:
        assert env.goal_distance[goal][env.state] < np.iinfo(np.int32).max
    env.close()


def test_house_statistics_over_test_seeds():
    """ProcTHOR-sized houses: 3-8 rooms (mostly 4-6) of about 15-35 m2, 60-250 m2 in all, and 1-2
    instances of a category (chairs up to 4)."""
    rooms, room_areas, house_areas, instances = [], [], [], []
    for seed in range(2_000_000, 2_000_032):
        layout = generate_house(np.random.default_rng(seed))
        rooms.append(len(layout.rooms))
        room_areas += [(r.bounds[2] - r.bounds[0]) * (r.bounds[3] - r.bounds[1]) for r in layout.rooms]
        house_areas.append(layout.size[0] * layout.size[1])
        counts = np.bincount([item.category for item in layout.items], minlength=NUM_CATEGORIES)
        chair = CATEGORIES.index("chair")
        assert counts[chair] <= 4 and np.delete(counts, chair).max() <= 2, counts
        instances += [c for g, c in enumerate(counts) if c and g != chair]
    assert min(rooms) >= 3 and max(rooms) <= 8 and 4.0 <= np.mean(rooms) <= 6.0, rooms
    assert np.mean((np.array(rooms) >= 4) & (np.array(rooms) <= 6)) >= 0.5
    assert 60 <= min(house_areas) and max(house_areas) <= 250, house_areas
    room_areas = np.array(room_areas)
    assert room_areas.min() >= 10 and room_areas.max() <= 45
    assert np.mean((room_areas >= 15) & (room_areas <= 35)) >= 0.85
    assert 1.2 <= np.mean(instances) <= 1.8, np.mean(instances)


def test_collisions_agree_with_pybullet():
    """The env's 2D collision tests against pybullet's cylinder on points around every item."""
    agree = total = 0
    for seed in range(3):
        layout = generate_house(np.random.default_rng(seed))
        scene, collision = HouseScene(layout), HouseCollision(layout)
        rng = np.random.default_rng(seed)
        points = []
        for item in layout.items:
            x0, y0, x1, y1 = item.footprint
            points.append(np.column_stack([rng.uniform(x0 - 0.3, x1 + 0.3, 40), rng.uniform(y0 - 0.3, y1 + 0.3, 40)]))
        points = np.concatenate(points)
        ours = collision.collides_many(points)
        theirs = np.array([scene.collides(x, y) for x, y in points])
        scene.close()
        agree += int((ours == theirs).sum())
        total += len(points)
        assert ours.any() and not ours.all()
    assert agree / total >= 0.995, agree / total


def test_an_old_privileged_scene_never_sees_the_next_house():
    env = ConRoomEnv(privileged=True)
    _, info = env.reset(seed=1)
    scene = info["privileged"]["scene"]
    pose = info["privileged"]["exact_pose"]
    moves = [scene.dynamics.step(pose, a) for a in range(6)]
    blocked, layout = scene.blocked_cells.copy(), scene.layout
    env.reset(seed=2)
    assert env.layout is not layout and scene.layout is layout
    assert [scene.dynamics.step(pose, a) for a in range(6)] == moves
    assert np.array_equal(scene.blocked_cells, blocked)
    assert all(not isinstance(v, ConRoomEnv) for v in vars(scene.dynamics).values())
    with pytest.raises(ValueError):
        scene.blocked_cells[0] = True  # read-only
    env.close()


def test_houses_use_the_whole_vocabulary():
    seen = set()
    for seed in range(40):
        seen |= {item.category for item in generate_house(np.random.default_rng(seed)).items}
    assert seen == set(range(NUM_CATEGORIES))


def test_collisions_leave_the_agent_in_place():
    env = ConRoomEnv()
    env.reset(seed=0, options={"layout": two_rooms_no_door(), "pose": (3.6, 2.0, 0)})
    env.step(MOVE_FORWARD)  # 3.8: the cylinder (r = 0.2) would cut the wall face at 3.95
    assert (env.x, env.y) == (3.6, 2.0)
    env.step(MOVE_BACKWARD)
    assert env.x == pytest.approx(3.4) and env.y == pytest.approx(2.0)
    env.step(TURN_LEFT)
    assert env.heading == 5
    env.step(TURN_RIGHT_SMALL)
    assert env.heading == 4
    env.step(MOVE_FORWARD)  # at 24 degrees
    assert env.x == pytest.approx(3.4 + 0.2 * np.cos(np.radians(24)))
    assert env.y == pytest.approx(2.0 + 0.2 * np.sin(np.radians(24)))
    env.close()


def _found(pose):
    env = ConRoomEnv()
    env.reset(seed=0, options={"layout": two_rooms_no_door(), "pose": pose})
    found, pixels = env.instances_found(), env.instance_pixels()
    distances = [float(footprint_distance(env.x, env.y, item.footprint)) for item in env.layout.items]
    env.close()
    return found, pixels, distances


def test_success_needs_both_reach_and_sight():
    threshold = ConRoomEnv().min_visible_pixels
    # Near and in view (facing +y, 15 x 6 degrees).
    found, pixels, distance = _found((2.0, 1.4, 15))
    assert distance[TRAY_NEAR] <= 1.0 and pixels[TRAY_NEAR] >= threshold and found[TRAY_NEAR]
    # In view but far.
    found, pixels, distance = _found((2.0, 0.5, 15))
    assert distance[TRAY_NEAR] > 1.0 and pixels[TRAY_NEAR] >= threshold and not found[TRAY_NEAR]
    # Near but facing away.
    found, pixels, distance = _found((2.0, 1.4, 45))
    assert distance[TRAY_NEAR] <= 1.0 and pixels[TRAY_NEAR] == 0 and not found[TRAY_NEAR]
    # Near but behind a wall (facing it).
    found, pixels, distance = _found((3.6, 2.0, 0))
    assert distance[TRAY_BEHIND_WALL] <= 0.6 and pixels[TRAY_BEHIND_WALL] == 0 and not found[TRAY_BEHIND_WALL]


def test_stop_claims_success_only_at_a_goal():
    env = ConRoomEnv(require_stop=True)
    layout = two_rooms_no_door()
    obs, info = env.reset(seed=0, options={"layout": layout, "pose": (2.0, 1.4, 15)})
    # The tray is found from here, so the first goal is never the tray (already satisfied).
    assert CATEGORIES[obs["goal"]] != "tray"
    _, reward, _, _, info = env.step(STOP)
    assert reward == 0.0 and not info["task_success"]
    env.close()


def test_unreachable_instances_are_never_goals():
    env = ConRoomEnv()
    env.reset(seed=0, options={"layout": two_rooms_no_door(), "pose": (2.0, 1.4, 15)})
    # Both trays share a category; only the reachable one has success poses.
    states = env.house.instance_states
    assert len(states[TRAY_BEHIND_WALL]) == 0 and len(states[TRAY_NEAR]) > 0
    assert set(CATEGORIES[g] for g in env.scene_goals) == {"plant", "chair", "tray"}
    env.close()


def test_bad_input_is_named():
    env = ConRoomEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action 9"):
        env.step(9)
    with pytest.raises(ValueError, match="pose"):
        env.reset(options={"layout": two_rooms_no_door(), "pose": (3.9, 2.0, 0)})  # inside the wall
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"house": 1})
    with pytest.raises(ValueError, match="renderer"):
        ConRoomEnv(renderer="opengl")
    env.close()


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads Linux /proc")
def test_two_hundred_envs_leak_no_connections_or_memory():
    def cycle(seed):
        env = ConRoomEnv(num_rooms=2)
        env.reset(seed=seed)
        for _ in range(5):
            env.step(0)
        client = env.house.scene.client
        env.close()
        assert not pybullet.isConnected(client)

    for seed in range(20):  # warm-up: numba, meshes and allocator pools
        cycle(seed)
    gc.collect()
    before = _rss_mib()
    for seed in range(20, 200):
        cycle(seed)
    gc.collect()
    assert _rss_mib() - before < 40, f"RSS grew {_rss_mib() - before:.1f} MiB over 180 envs"
    assert not any(pybullet.isConnected(c) for c in range(64))


def test_sync_vector_env_runs_independent_houses():
    envs = gym.make_vec("ConRoom-v0", num_envs=2, vectorization_mode="sync", max_steps=30)
    obs, info = envs.reset(seed=[1, 2])
    assert obs["image"].shape == (2, 224, 394, 3)
    single = ConRoomEnv(max_steps=30)
    single_obs, _ = single.reset(seed=2)
    assert np.array_equal(obs["image"][1], single_obs["image"])
    for _ in range(5):
        obs, *_ = envs.step(np.array([0, 2]))
        single_obs, *_ = single.step(2)
    assert np.array_equal(obs["image"][1], single_obs["image"])
    envs.close()
    single.close()


def test_shortest_path_length_is_the_lattice_distance_from_the_task_start():
    env = ConRoomEnv(privileged=True, max_steps=400)
    obs, info = env.reset(seed=8)
    oracle = OracleExpert(seed=1)
    checked = 0
    for _ in range(400):
        if info["task_step"] == 0:
            assert info["shortest_path_length"] == env.goal_distance[obs["goal"]][env.state] > 0
            checked += 1
        obs, _, _, truncated, info = env.step(oracle.act(obs, info))
        if truncated:
            break
    assert checked >= 5
    env.close()
