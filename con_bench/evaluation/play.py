"""``con-bench play``: play a CON stream yourself, with the keyboard, and keep it as a results file.

The window shows the same first-person view and goal text an agent gets (the top-down map only with
``--map``: the map is privileged, and a play with it is marked so), the task counter and the steps.
Keys: arrows for the moves and turns (Shift + left/right: ConRoom's small turns), Space for ``stop``
where the env asks for it, Esc or closing the window to stop playing.

Each play is one stream. Streams go to a journal in the output folder, as ``con-bench evaluate``
writes them, so playing again with the same ``--out`` continues with the next test scene, and
``results.json`` (agent name "human", ``agent.human = true``) always holds every stream played:
``con-bench compare`` and the plots work on it. A stream left before its last step keeps its tasks,
the unfinished one cut off, and is recorded as shorter (``agent.human_steps``).
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import gymnasium as gym
import numpy as np

from con_bench.envs.splits import OFFICIAL, Protocol, split_seeds
from con_bench.errors import ConBenchError, missing_package
from con_bench.evaluation.evaluator import build_results
from con_bench.evaluation.results import Journal, ResultsError
from con_bench.files import claim_output_folder, holding_output_folder, write_json_atomic
from con_bench.streams.runner import TaskRecorder

DEFAULT_HUMAN_STEPS = 1000  # a person plays far fewer steps than an agent's 5000
VIEW_PIXELS = 448  # height of the view on screen
FRAME_RATE = 30


class PlayError(ConBenchError, RuntimeError):
    """Play cannot start (no display, no pygame, a bad option); the message says what to do."""


@dataclass(frozen=True)
class PlaySettings:
    env_id: str
    out_dir: Path
    player: str = "human"
    seed: int | None = None  # None: the next official test scene not yet played in out_dir
    steps: int = DEFAULT_HUMAN_STEPS
    show_map: bool = False


def key_actions(action_names: tuple[str, ...]) -> dict[tuple[str, bool], int]:
    """(key name, shift held) -> action index, for the actions this env has."""
    wanted = {
        ("up", False): "move_forward",
        ("down", False): "move_backward",
        ("left", False): "turn_left",
        ("right", False): "turn_right",
        ("left", True): "turn_left_small",
        ("right", True): "turn_right_small",
        ("space", False): "stop",
    }
    index = {name: i for i, name in enumerate(action_names)}
    keys = {key: index[name] for key, name in wanted.items() if name in index}
    for side in ("left", "right"):  # envs without small turns: Shift turns the usual way
        if (side, True) not in keys and (side, False) in keys:
            keys[(side, True)] = keys[(side, False)]
    return keys


def _pygame():
    try:
        import pygame
    except ModuleNotFoundError:
        raise missing_package("con-bench play", "pygame", "play") from None
    return pygame


# SDL drivers that draw into memory: a window there is invisible and waits for keys nobody can press.
INVISIBLE_DRIVERS = ("offscreen", "dummy")
NO_SCREEN = "this machine has no screen; play on one that has (or set SDL_VIDEODRIVER to choose a driver)"


def _open_window(pygame, size: tuple[int, int], title: str):
    # Without a screen SDL falls back to its offscreen driver, so the window "opens" and play would wait
    # forever; refuse unless the user chose a driver themselves (the tests drive play that way).
    chosen = bool(os.environ.get("SDL_VIDEODRIVER"))
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not chosen and not display and sys.platform.startswith(("linux", "freebsd")):
        raise PlayError(f"con-bench play cannot open a window: no DISPLAY is set ({NO_SCREEN})")
    try:
        pygame.display.init()
        pygame.font.init()
        if not chosen and pygame.display.get_driver() in INVISIBLE_DRIVERS:
            driver = pygame.display.get_driver()
            pygame.display.quit()
            raise PlayError(f"con-bench play cannot open a window: SDL found only its {driver!r} driver ({NO_SCREEN})")
        window = pygame.display.set_mode(size)
    except pygame.error as error:
        hint = "" if display else " (no DISPLAY is set: this machine has no screen; play on one that has)"
        raise PlayError(f"con-bench play cannot open a window: {error}{hint}") from None
    pygame.display.set_caption(title)
    return window


def _human_agent(settings: PlaySettings, privileged: bool, steps_played: dict[int, int]) -> dict:
    return {
        "name": settings.player if settings.player == "human" else f"human ({settings.player})",
        "file": None,
        "sha256": hashlib.sha256(f"human:{settings.player}".encode()).hexdigest(),
        "privileged": privileged,
        "batched": False,
        "batch_size": None,
        "human": True,
        "human_steps": {str(s): n for s, n in steps_played.items()},
    }


class _Screen:
    """The play window: the first-person view, the top-down map beside it (``--map`` only) and two
    lines of status under them."""

    def __init__(self, pygame, env, settings: PlaySettings, seed: int, view_shape: tuple[int, int]):
        self.pygame, self.env, self.show_map = pygame, env, settings.show_map
        scale = VIEW_PIXELS / view_shape[0]
        self.view_size = (int(view_shape[1] * scale), VIEW_PIXELS)
        self.map_size = (0, 0)
        if settings.show_map:
            top = env.unwrapped.render_top_down()
            self.map_size = (int(top.shape[1] * VIEW_PIXELS / top.shape[0]), VIEW_PIXELS)
        size = (self.view_size[0] + self.map_size[0], VIEW_PIXELS + 70)
        self.window = _open_window(pygame, size, f"con-bench play: {settings.env_id}, scene {seed}")
        self.font = pygame.font.Font(None, 26)

    def _blit(self, image, size: tuple[int, int], corner: tuple[int, int], scale) -> None:
        surface = self.pygame.surfarray.make_surface(np.ascontiguousarray(np.asarray(image).swapaxes(0, 1)))
        self.window.blit(scale(surface, size), corner)

    def draw(self, observation: dict, lines: tuple[str, ...]) -> None:
        pygame = self.pygame
        self.window.fill((245, 245, 245))
        self._blit(observation["image"], self.view_size, (0, 0), pygame.transform.scale)
        if self.show_map:
            top = self.env.unwrapped.render_top_down()
            self._blit(top, self.map_size, (self.view_size[0], 0), pygame.transform.smoothscale)
        for row, text in enumerate(lines):
            self.window.blit(self.font.render(text, True, (20, 20, 20)), (10, VIEW_PIXELS + 8 + 28 * row))
        pygame.display.flip()


def _claim(settings: PlaySettings) -> tuple[Journal, dict | None, dict, int]:
    """The journal, what it holds, this play's header and the scene to play; refuses a folder holding
    another play and a scene already played there."""
    if settings.env_id not in OFFICIAL:
        raise PlayError(f"no protocol for env {settings.env_id!r}; known: {sorted(OFFICIAL)}")
    if settings.steps < 1:
        raise PlayError(f"--steps must be >= 1, got {settings.steps}")
    journal = Journal(Path(settings.out_dir) / "journal.jsonl")
    header, finished = journal.read()
    wanted = {
        "human": True,
        "player": settings.player,
        "env_id": settings.env_id,
        "steps": settings.steps,
        "task_max_steps": OFFICIAL[settings.env_id].task_max_steps,
        "privileged": settings.show_map,
    }
    claim_output_folder(journal.path, header, wanted, "a play", error=ResultsError)
    seed = settings.seed
    if seed is None:
        seed = next((s for s in split_seeds("test", 1000) if s not in finished), None)
    if seed in finished:
        raise PlayError(f"scene {seed} is already played in {settings.out_dir}; choose another --seed or --out")
    return journal, header, wanted, seed


def _play_stream(pygame, env, settings: PlaySettings, seed: int, next_events: Callable[[], list]) -> TaskRecorder:
    """Step the env on key presses until the stream ends or the player leaves; the stream's tasks."""
    task_max_steps = OFFICIAL[settings.env_id].task_max_steps
    observation, info = env.reset(seed=seed)
    screen = _Screen(pygame, env, settings, seed, observation["image"].shape[:2])
    keys = key_actions(tuple(env.unwrapped.action_names))
    names = {pygame.K_UP: "up", pygame.K_DOWN: "down", pygame.K_LEFT: "left", pygame.K_RIGHT: "right"}
    names[pygame.K_SPACE] = "space"
    recorder = TaskRecorder(seed, observation, info)
    clock = pygame.time.Clock()
    steps, successes, playing = 0, 0, True

    def draw() -> None:
        screen.draw(
            observation,
            (
                f"goal: {info['goal_text']}",
                f"task {info['task_index']} (step {info['task_step']}/{task_max_steps})   "
                f"reached {successes}/{len(recorder.records)}   stream step {steps}/{settings.steps}   Esc: stop",
            ),
        )

    draw()
    while playing:
        for event in next_events():
            if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                playing = False
                break
            if event.type != pygame.KEYDOWN or event.key not in names:
                continue
            action = keys.get((names[event.key], bool(getattr(event, "mod", 0) & pygame.KMOD_SHIFT)))
            if action is None:
                continue
            observation, _, terminated, truncated, info = env.step(action)
            steps += 1
            successes += bool(info["task_success"])
            recorder.update(observation, info, terminated or truncated)
            if terminated or truncated:
                playing = False
                break
        draw()
        clock.tick(FRAME_RATE)
    if steps == 0:
        raise PlayError("no step was played: nothing is saved")
    recorder.finish(info)  # a stream left early: its open task is cut off
    return recorder


def _save(settings: PlaySettings, journal: Journal, header: dict | None, wanted: dict, seed: int, recorder) -> dict:
    """Journal the stream, then rebuild results.json (and its plots) from every stream played."""
    from con_bench.evaluation.plots import plot_runs

    if header is None:
        journal.start(wanted)
    journal.add_stream(seed, [r.to_dict() for r in recorder.records])
    _, finished = journal.read()
    played = {s: sum(t["steps"] for t in tasks) for s, tasks in finished.items()}
    seeds = sorted(finished)
    short = [f"scene {s}: {n} of {settings.steps} steps" for s, n in played.items() if n < settings.steps]
    error = f"streams left before their end ({'; '.join(short)})" if short else None
    protocol = Protocol(settings.env_id, "test", len(seeds), settings.steps, wanted["task_max_steps"])
    agent = _human_agent(settings, settings.show_map, played)
    results = build_results(agent, settings.env_id, protocol, seeds, finished, error)
    results["run"] = {"created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "human": True}
    out = Path(settings.out_dir)
    write_json_atomic(out / "results.json", results)
    plot_runs([results], out)
    return results


@holding_output_folder(lambda settings, *args, **kwargs: settings.out_dir)
def play(
    settings: PlaySettings,
    next_events: Callable[[], list] | None = None,
    show_progress: bool = True,
) -> dict:
    """Play one stream; write the journal and results.json under ``out_dir`` and return the results.
    ``next_events`` replaces ``pygame.event.get`` (the tests script key presses with it)."""
    journal, header, wanted, seed = _claim(settings)
    pygame = _pygame()
    env = gym.make(settings.env_id, max_steps=settings.steps, task_max_steps=wanted["task_max_steps"])
    try:
        recorder = _play_stream(pygame, env, settings, seed, next_events or pygame.event.get)
    finally:
        pygame.display.quit()
        env.close()
    return _save(settings, journal, header, wanted, seed, recorder)
