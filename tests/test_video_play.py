"""Stream videos (rollout --video, evaluate --video-streams) and the keyboard play mode."""

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from con_bench.cli import main
from con_bench.envs.splits import Protocol
from con_bench.streams.video import StreamVideo, VideoError, check_video_path
from tests.helpers import evaluate_quietly, without_run

AGENTS = Path(__file__).resolve().parent.parent / "agents"
PROTOCOL = Protocol("ConMaze-v0", n_envs=3, steps=120, task_max_steps=40)


def frames_of(path: Path) -> int:
    if path.suffix == ".gif":
        from PIL import Image

        with Image.open(path) as image:
            return image.n_frames
    import imageio_ffmpeg

    return imageio_ffmpeg.count_frames_and_secs(str(path))[0]


@pytest.mark.parametrize("env_id", ["ConMaze-v0", "ConRoom-v0"])
def test_a_stream_video_has_one_frame_per_step_with_view_and_map(tmp_path, env_id):
    env = gym.make(env_id, max_steps=12)
    observation, info = env.reset(seed=3)
    video = StreamVideo(tmp_path / "v.mp4", env)
    for action in [0, 1, 0, 2, 0, 0, 1, 0, 0, 2, 0, 0]:
        observation, _, _, truncated, info = env.step(action)
        video.step(observation, info)
    frame = video._frame(env.unwrapped, observation, info)
    path = video.close()
    assert path.exists() and frames_of(path) == 12
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0 and frame.shape[1] > 2 * 200
    gif = StreamVideo(tmp_path / "v.gif", env)
    gif.step(observation, info)
    assert frames_of(gif.close()) == 1


def test_video_does_not_change_results(tmp_path):
    plain = evaluate_quietly(AGENTS / "random_agent.py", PROTOCOL, tmp_path / "plain")
    filmed = evaluate_quietly(AGENTS / "random_agent.py", PROTOCOL, tmp_path / "filmed", video_streams=2)
    assert without_run(plain) == without_run(filmed)
    videos = sorted((tmp_path / "filmed" / "videos").iterdir())
    assert [v.stem for v in videos] == [str(s) for s in PROTOCOL.seeds()[:2]]
    assert all(frames_of(v) == PROTOCOL.steps for v in videos)


def test_rollout_video_of_an_agent_file_and_of_an_expert(tmp_path, capsys):
    out = tmp_path / "random.mp4"
    code = main(["rollout", str(AGENTS / "random_agent.py"), "--seed", "5", "--steps", "40", "--video", str(out)])
    assert code == 0 and frames_of(out) == 40
    first = capsys.readouterr().out
    assert main(["rollout", str(AGENTS / "random_agent.py"), "--seed", "5", "--steps", "40"]) == 0
    assert capsys.readouterr().out.split("video:")[0] == first.split("video:")[0]  # the same tasks either way
    assert main(["rollout", "--agent", "oracle", "--steps", "30", "--video", str(tmp_path / "o.gif")]) == 0
    assert frames_of(tmp_path / "o.gif") == 30


def test_bad_video_requests_get_clear_errors(tmp_path, capsys):
    with pytest.raises(VideoError, match="must end in"):
        check_video_path(tmp_path / "v.avi")
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(VideoError, match="cannot create"):
        check_video_path(blocked / "v.mp4")
    with pytest.raises(SystemExit) as parse_error:  # refused while parsing, like any malformed flag
        main(["rollout", "--steps", "0", "--video", str(tmp_path / "v.mp4")])
    assert parse_error.value.code == 2 and "argument --steps: must be >= 1" in capsys.readouterr().err
    assert main(["rollout", "--steps", "10", "--video", str(blocked / "v.mp4")]) == 2
    assert "cannot create" in capsys.readouterr().err


def test_an_agent_failing_mid_stream_still_leaves_the_video_so_far(tmp_path, capsys):
    agent = tmp_path / "fails.py"
    agent.write_text(
        "class Fails:\n"
        "    def reset(self):\n        self.n = 0\n"
        "    def act(self, observation, info):\n"
        "        self.n += 1\n"
        "        if self.n == 25:\n            raise RuntimeError('lost')\n"
        "        return 0\n"
        "def make_agent(spec):\n    return Fails()\n"
    )
    out = tmp_path / "fails.mp4"
    assert main(["rollout", str(agent), "--steps", "60", "--video", str(out)]) == 2
    err = capsys.readouterr().err
    assert "RuntimeError: lost" in err and "stream step 24" in err
    assert frames_of(out) == 24


# -- play ---------------------------------------------------------------------------------------------


@pytest.fixture
def dummy_display(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")


def scripted(keys: list[int], mods: list[int] | None = None):
    """An event source pressing ``keys`` one per frame, then closing the window."""
    import pygame

    mods = mods or [0] * len(keys)
    queue = [[pygame.event.Event(pygame.KEYDOWN, key=k, mod=m)] for k, m in zip(keys, mods)]
    queue.append([pygame.event.Event(pygame.QUIT)])
    return lambda: queue.pop(0) if queue else [pygame.event.Event(pygame.QUIT)]


def test_play_with_scripted_keys_saves_a_human_results_file(tmp_path, dummy_display):
    import pygame

    from con_bench.evaluation.play import PlaySettings, play

    keys = [pygame.K_UP, pygame.K_LEFT, pygame.K_UP, pygame.K_RIGHT, pygame.K_a] * 6  # K_a: no action
    results = play(PlaySettings("ConMaze-v0", tmp_path / "h", steps=24), next_events=scripted(keys))
    assert results["agent"]["human"] and results["agent"]["name"] == "human"
    assert results["seeds"] == [2000000] and results["complete"]  # 24 arrow presses = the whole stream
    assert sum(t["steps"] for t in results["tasks"]) == 24
    # the same moves replayed on the env give the same task records
    env = gym.make("ConMaze-v0", max_steps=24, task_max_steps=500)
    env.reset(seed=2000000)
    moves = {pygame.K_UP: 0, pygame.K_LEFT: 1, pygame.K_RIGHT: 2}
    for key in keys:
        if key in moves:
            *_, info = env.step(moves[key])
    assert info["stream_step"] == 24
    # playing again continues with the next test scene; leaving early makes the file incomplete
    again = play(PlaySettings("ConMaze-v0", tmp_path / "h", steps=24), next_events=scripted([pygame.K_UP] * 5))
    assert again["seeds"] == [2000000, 2000001] and not again["complete"]
    assert again["agent"]["human_steps"] == {"2000000": 24, "2000001": 5}
    assert "2000001: 5 of 24 steps" in again["error"]
    assert json.loads((tmp_path / "h" / "results.json").read_text())["seeds"] == [2000000, 2000001]


def test_play_on_conroom_maps_shift_to_the_small_turns(tmp_path, dummy_display):
    import pygame

    from con_bench.evaluation.play import PlaySettings, key_actions, play

    names = gym.make("ConRoom-v0").unwrapped.action_names
    keys = key_actions(tuple(names))
    assert names[keys[("left", True)]] == "turn_left_small" and names[keys[("up", False)]] == "move_forward"
    results = play(
        PlaySettings("ConRoom-v0", tmp_path / "r", steps=3, show_map=True),
        next_events=scripted([pygame.K_UP, pygame.K_LEFT, pygame.K_RIGHT], [0, pygame.KMOD_SHIFT, 0]),
    )
    assert results["agent"]["privileged"] and sum(t["steps"] for t in results["tasks"]) == 3


def test_play_without_a_screen_says_so(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "offscreen-does-not-exist")
    monkeypatch.delenv("DISPLAY", raising=False)
    assert main(["play", "--env", "ConMaze-v0", "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert "cannot open a window" in err and "no DISPLAY" in err
    assert not (tmp_path / "p" / "results.json").exists()


def test_play_without_a_screen_refuses_at_once_instead_of_waiting_for_keys(tmp_path, monkeypatch, capsys):
    pytest.importorskip("pygame")
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)  # SDL would fall back to "offscreen"
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["play", "--env", "ConMaze-v0", "--out", str(tmp_path / "p")]) == 2
    assert "no DISPLAY is set" in capsys.readouterr().err
    assert not (tmp_path / "p" / "results.json").exists()


def test_play_refuses_an_invisible_fallback_driver_but_not_one_the_user_chose(tmp_path, monkeypatch, capsys):
    import pygame

    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    monkeypatch.setenv("DISPLAY", ":99")  # a display is named, yet SDL ends up drawing into memory
    monkeypatch.setattr(pygame.display, "init", lambda: None)
    monkeypatch.setattr(pygame.display, "get_driver", lambda: "offscreen")
    assert main(["play", "--env", "ConMaze-v0", "--out", str(tmp_path / "p")]) == 2
    assert "only its 'offscreen' driver" in capsys.readouterr().err
    monkeypatch.undo()
    # chosen explicitly (as the other play tests do with "dummy"), the same driver is used
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    from con_bench.evaluation.play import PlaySettings, play

    results = play(PlaySettings("ConMaze-v0", tmp_path / "q", steps=3), next_events=scripted([pygame.K_UP] * 3))
    assert sum(t["steps"] for t in results["tasks"]) == 3


def test_human_results_can_be_submitted_and_are_listed_apart(tmp_path, dummy_display, capsys):
    import shutil

    import pygame

    from con_bench.evaluation.play import PlaySettings, play
    from con_bench.leaderboard.board import Leaderboard

    board_dir = tmp_path / "board"
    board_dir.mkdir()
    shutil.copy(AGENTS.parent / "leaderboard" / "schema.json", board_dir)
    play(PlaySettings("ConMaze-v0", tmp_path / "h", steps=10), next_events=scripted([pygame.K_UP] * 10))
    entry = Leaderboard(board_dir).submit(tmp_path / "h" / "results.json", "human (test)", ["Tester"])
    assert entry["human"] and entry["protocol"]["steps"] == 10
    assert main(["leaderboard", "--check", "--leaderboard", str(board_dir)]) == 0
    assert "human baseline (not ranked)" in capsys.readouterr().out
    # an incomplete play is refused
    play(PlaySettings("ConMaze-v0", tmp_path / "short", steps=10), next_events=scripted([pygame.K_UP] * 3))
    assert (
        main(["submit", str(tmp_path / "short" / "results.json"), "--name", "x", "--leaderboard", str(board_dir)]) == 2
    )
    assert "incomplete" in capsys.readouterr().err


def test_frames_are_rgb_uint8(tmp_path):
    env = gym.make("ConMaze-v0", max_steps=3)
    observation, info = env.reset(seed=1)
    video = StreamVideo(tmp_path / "x.mp4", env)
    frame = video._frame(env.unwrapped, observation, info)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
