"""The rasteriser against pybullet's TinyRenderer (the geometric authority) and hand geometry."""

import math

import numpy as np
import pytest

from con_bench.envs.room.env import ConRoomEnv
from con_bench.envs.room.navigation import TURN_LEFT_SMALL
from tests.room_houses import two_rooms_no_door


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_and_instance_mask_match_tinyrenderer(seed):
    fast, tiny = ConRoomEnv(), ConRoomEnv(renderer="tiny")
    fast.reset(seed=seed)
    tiny.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(4):
        action = int(rng.integers(6))
        fast.step(action)
        tiny.step(action)
        assert (fast.x, fast.y, fast.heading) == (tiny.x, tiny.y, tiny.heading)
        agree = fast.instance_ids == tiny.instance_ids
        assert agree.mean() >= 0.97, agree.mean()
        relative = np.abs(fast.depth_image - tiny.depth_image)[agree] / tiny.depth_image[agree]
        assert np.median(relative) < 0.01 and np.percentile(relative, 90) < 0.03
        big = tiny.instance_pixels() >= 200  # instances the success rule would count
        assert np.allclose(fast.instance_pixels()[big], tiny.instance_pixels()[big], rtol=0.2)
    fast.close()
    tiny.close()


def test_depth_of_a_wall_straight_ahead():
    env = ConRoomEnv(depth=True)
    obs, _ = env.reset(seed=0, options={"layout": two_rooms_no_door(), "pose": (3.4, 2.0, 0)})
    # The view axis (pitched 40 degrees down) meets the wall face at x = 3.95 after 0.55 / cos(40).
    expected = 0.55 / math.cos(math.radians(40))
    h, w = obs["depth"].shape
    centre = obs["depth"][h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1]
    assert centre == pytest.approx(expected, rel=0.01)
    assert (env.instance_ids[h // 2, w // 2]) == 0  # structure, not an item
    env.close()


def test_top_down_map_renders_and_turning_changes_the_frame():
    env = ConRoomEnv()
    obs, _ = env.reset(seed=4)
    top = env.render_top_down()
    assert top.ndim == 3 and top.dtype == np.uint8
    turned, *_ = env.step(TURN_LEFT_SMALL)
    assert not np.array_equal(obs["image"], turned["image"])
    env.close()


def test_egl_renderer_matches_tinyrenderer_where_it_loads():
    try:
        egl = ConRoomEnv(renderer="egl")
        egl.reset(seed=0)
    except RuntimeError as error:
        pytest.skip(f"pybullet's EGL plugin is not available here: {error}")
    tiny = ConRoomEnv(renderer="tiny")
    tiny.reset(seed=0)
    assert (egl.instance_ids == tiny.instance_ids).mean() >= 0.97
    agree = egl.instance_ids == tiny.instance_ids
    assert np.median(np.abs(egl.depth_image - tiny.depth_image)[agree] / tiny.depth_image[agree]) < 0.01
    egl.close()
    tiny.close()
