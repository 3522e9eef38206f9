"""Stream-video frames: the cached static map makes the very frames a full redraw made."""

import json

import gymnasium as gym
import numpy as np
import pytest

import con_bench.envs.maze.top_down as maze_top_down
import con_bench.envs.room.top_down as room_top_down
from benchmarks.reference_renderers import full_redraws
from con_bench.envs.map_cache import StaticLayers
from con_bench.streams.video import StreamVideo, VideoError, VideoWriter
from tests.video_clips import CLIPS, FIXTURE, film, frame_hash


@pytest.mark.parametrize("clip", list(CLIPS))
def test_frames_equal_those_of_the_full_redraw(tmp_path, clip):
    frames = film(clip, tmp_path)
    with full_redraws():
        redrawn_frames = film(clip, tmp_path)
    assert len(frames) == len(redrawn_frames) == CLIPS[clip][3]
    for step, (frame, reference) in enumerate(zip(frames, redrawn_frames)):
        assert frame.dtype == np.uint8 and np.array_equal(frame, reference), f"{clip}: frame {step} differs"
    # and both are the frames the drawing code made before the map was cached
    assert [frame_hash(f) for f in frames] == json.loads(FIXTURE.read_text())[clip]


@pytest.mark.parametrize(
    ("clip", "module"), [("maze", maze_top_down), ("maze-vector", maze_top_down), ("room", room_top_down)]
)
def test_the_static_map_is_drawn_once_per_scene_and_goal(tmp_path, monkeypatch, clip, module):
    drawn = []

    def draw(layout, goal, scale):
        drawn.append((id(layout), goal))
        return module.render_map(layout, goal, scale)

    monkeypatch.setattr(module, "_static_maps", StaticLayers(draw))
    goals = []

    class Recorder(StreamVideo):
        def step(self, observation, info):
            goals.append(int(observation["goal"]))
            super().step(observation, info)

    film(clip, tmp_path, Recorder)
    # one scene per clip, its goals in turn (a goal met again is still cached)
    assert len(set(goals)) > 2
    assert sorted(goal for _, goal in drawn) == sorted(set(goals)) and len({i for i, _ in drawn}) == 1


@pytest.mark.parametrize("env_id", ["ConMaze-v0", "ConRoom-v0"])
def test_each_map_is_a_fresh_copy_of_its_own_scene(env_id):
    env = gym.make(env_id, max_steps=20)
    env.reset(seed=11)
    first = env.unwrapped.render_top_down()
    first[:] = 0  # a caller drawing on its map must not reach the next one
    again = env.unwrapped.render_top_down()
    with full_redraws():
        assert np.array_equal(again, env.unwrapped.render_top_down()) and again.any()
    env.reset(seed=12)  # a new scene gets its own map, not the cached one of the last
    other = env.unwrapped.render_top_down()
    with full_redraws():
        assert np.array_equal(other, env.unwrapped.render_top_down())
    assert not np.array_equal(other, again)
    env.close()


def test_static_layers_keep_the_latest_and_are_read_only():
    calls = []

    def draw(layout, goal):
        calls.append((layout, goal))
        return np.full((2, 2, 3), goal, np.uint8)

    layers = StaticLayers(draw, size=2)
    a, b, c = object(), object(), object()
    assert layers(a, 1)[0, 0, 0] == 1 and layers(a, 1)[0, 0, 0] == 1 and len(calls) == 1
    with pytest.raises(ValueError, match="read-only"):
        layers(a, 1)[:] = 0
    layers(a, 2), layers(b, 1)  # (a, 1) is now the least recently used of three: dropped
    layers(a, 2), layers(b, 1)
    assert len(calls) == 3
    layers(a, 1)
    assert len(calls) == 4
    with full_redraws():
        layers(c, 1), layers(c, 1)
    assert len(calls) == 6
    layers(c, 1)
    assert len(calls) == 7  # nothing drawn under full_redraws() was kept


def test_an_mp4_holds_the_frames_in_their_colours(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio_ffmpeg

    frames = film("maze-gif", tmp_path)
    writer = VideoWriter(tmp_path / "v.mp4")
    for frame in frames:
        writer.add(frame)
    reader = imageio_ffmpeg.read_frames(str(writer.close()))
    width, height = next(reader)["size"]
    decoded = [np.frombuffer(b, np.uint8).reshape(height, width, 3) for b in reader]
    assert len(decoded) == len(frames) and decoded[0].shape == frames[0].shape
    for frame, back in zip(frames, decoded):  # lossy, but close in every channel (no swap, no range shift)
        error = np.abs(back.astype(np.int16) - frame).mean(axis=(0, 1))
        assert error.max() < 4, error
    with pytest.raises(VideoError, match="even width and height, got 5x4"):
        VideoWriter(tmp_path / "odd.mp4").add(np.zeros((4, 5, 3), np.uint8))
