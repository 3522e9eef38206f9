"""Stream videos: the agent's first-person view beside the top-down map, with a caption.

Each frame shows what the agent sees after a step (its observation, scaled up), the map of the scene
with the agent, its recent path and the current goal marked, and a caption with the goal text, the
task index, the task step and the running success rate. When a task ends, a green (reached) or red
(timed out) border stays up for a moment. The map is drawn from the env's own state through its
``render_top_down``: it never touches what the agent is given.

Videos are H.264 MP4 through imageio-ffmpeg (it ships its own ffmpeg binary; ``pip install
'con-bench[video]'``), or GIF (Pillow) for a ``.gif`` path or when imageio-ffmpeg is missing. The
static part of the map is drawn once per scene and goal (``con_bench.envs.map_cache``): a frame costs its
agent, trail and caption, the scaling and the encoding.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np

from con_bench.errors import ConBenchError

VIEW_HEIGHT = 256  # pixels of the first-person view and of the map in a frame
CAPTION_HEIGHT = 44
GAP = 6  # white pixels between the view and the map
TRAIL = 60  # steps of recent path drawn on the map
FLASH_FRAMES = 8  # frames a task's end stays visible
FPS = 10
SUCCESS_RGB = (40, 190, 70)
TIMEOUT_RGB = (220, 50, 40)
TRAIL_RGB = (255, 200, 0)
VIDEO_SUFFIXES = (".mp4", ".gif")
# about half the encoding CPU of libx264's default preset ("medium"), for files of the same size on
# ConRoom and 1.5x on ConMaze (benchmarks/video_speed.py); one thread, as the stream steps on another
# core meanwhile and evaluate may film several streams at once
X264_OPTIONS = ("-preset", "veryfast", "-threads", "1")
GIF_VIEW_HEIGHT = 180  # GIFs are for pages and READMEs: smaller frames, fewer colours
GIF_COLOURS = 64


class VideoError(ConBenchError, RuntimeError):
    """A video cannot be written where it was asked for; the message says why."""


def check_video_path(path: str | Path) -> Path:
    """Refuse, before any stream runs, a path that cannot take a video."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise VideoError(f"video path {path} must end in .mp4 or .gif")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise VideoError(f"cannot create the folder of video {path}: {error.strerror}") from None
    probe = parent / f".{path.name}.probe"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise VideoError(f"cannot write video {path}: {error.strerror}") from None
    return path


def _ffmpeg_available() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ModuleNotFoundError:
        return False
    return True


class VideoWriter:
    """Frames to an MP4 (H.264, through imageio-ffmpeg) or a GIF; frames are written as they come for
    MP4, so a long stream never sits in memory, and ``close`` always leaves a playable file."""

    def __init__(self, path: str | Path, fps: int = FPS, x264_options: tuple[str, ...] = X264_OPTIONS):
        self.path = check_video_path(path)
        self.fps = fps
        self.x264_options = x264_options
        self.gif = self.path.suffix.lower() == ".gif" or not _ffmpeg_available()
        if self.gif and self.path.suffix.lower() != ".gif":
            self.path = self.path.with_suffix(".gif")  # the fallback: say so in the file name
        self._frames: list[np.ndarray] = []
        self._ffmpeg = None
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        """Append an RGB uint8 frame (even width and height for MP4: H.264 halves the colour planes)."""
        if self.gif:
            self._frames.append(frame)
        else:
            height, width = frame.shape[:2]
            if height % 2 or width % 2:
                raise VideoError(f"MP4 frames need an even width and height, got {width}x{height} for {self.path}")
            if self._ffmpeg is None:
                import imageio_ffmpeg

                self._ffmpeg = imageio_ffmpeg.write_frames(
                    str(self.path),
                    (width, height),
                    fps=self.fps,
                    codec="libx264",
                    pix_fmt_in="yuv420p",
                    pix_fmt_out="yuv420p",
                    macro_block_size=1,
                    quality=7,
                    output_params=[*self.x264_options, "-movflags", "+faststart"],
                )
                self._ffmpeg.send(None)
            # converted here (BT.601, limited range, as ffmpeg would): cv2 is quicker at it than ffmpeg,
            # it runs on this core while the encoder runs on its own, and the pipe carries half the bytes
            self._ffmpeg.send(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2YUV_I420))
        self.frames += 1

    def close(self) -> Path | None:
        """Finish the file; the path written (None if no frame came)."""
        if self.frames == 0:
            return None
        if self._ffmpeg is not None:
            self._ffmpeg.close()
            self._ffmpeg = None
        if self.gif and self._frames:
            from PIL import Image

            images = [_gif_frame(Image, f) for f in self._frames]
            images[0].save(
                self.path, save_all=True, append_images=images[1:], duration=int(1000 / self.fps), loop=0, optimize=True
            )
            self._frames = []
        return self.path


class _StreamMap:
    """The map and the agent's map position of stream ``b`` of a single or vector env."""

    def __init__(self, env, b: int):
        inner = getattr(env, "envs", None) if isinstance(env, gym.vector.VectorEnv) else None
        if inner is not None:  # a sync vector env of single envs
            self._env, self._args = inner[b].unwrapped, ()
        elif isinstance(env, gym.vector.VectorEnv):  # a native vector env: maps per stream
            self._env, self._args = env.unwrapped, (b,)
        else:
            self._env, self._args = env.unwrapped, ()

    def render_top_down(self) -> np.ndarray:
        return self._env.render_top_down(*self._args)

    def agent_map_point(self) -> tuple[int, int]:
        return self._env.agent_map_point(*self._args)


def _gif_frame(Image, frame: np.ndarray):
    return Image.fromarray(frame).quantize(colors=GIF_COLOURS, dither=Image.Dither.NONE)


def _fit_height(image: np.ndarray, height: int) -> np.ndarray:
    h, w = image.shape[:2]
    width = max(2, int(round(w * height / h)))
    nearest = h * 2 <= height  # small views (64x64) stay crisp
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _caption_line(caption: np.ndarray, text: str, row: int) -> None:
    cv2.putText(caption, text, (8, 17 + 20 * row), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)


def _even(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    return image[: h - h % 2, : w - w % 2]


class StreamVideo:
    """Records one stream of a (single or vector) env: call ``step`` after every env step."""

    def __init__(
        self, path: str | Path, env, stream: int = 0, fps: int = FPS, x264_options: tuple[str, ...] = X264_OPTIONS
    ):
        self.writer = VideoWriter(path, fps, x264_options)
        self.scene = _StreamMap(env, stream)
        self.view_height = GIF_VIEW_HEIGHT if self.writer.gif else VIEW_HEIGHT
        self.trail: list[tuple[int, int]] = []
        self.tasks = self.successes = 0
        self.flash: tuple[tuple[int, int, int], str] | None = None
        self.flash_left = 0
        self._caption_key: tuple[str, int] | None = None
        self._caption = np.empty((0, 0, 3), np.uint8)

    def step(self, observation: dict, info: dict) -> None:
        scene = self.scene
        ended = bool(info["task_success"] or info["task_timeout"])
        if ended:
            self.tasks += 1
            self.successes += bool(info["task_success"])
            self.flash = (SUCCESS_RGB, "reached") if info["task_success"] else (TIMEOUT_RGB, "timed out")
            self.flash_left = FLASH_FRAMES
        self.trail.append(scene.agent_map_point())
        self.trail = self.trail[-TRAIL:]
        self.writer.add(self._frame(scene, observation, info))
        self.flash_left = max(0, self.flash_left - 1)

    def _frame(self, scene, observation: dict, info: dict) -> np.ndarray:
        height = self.view_height
        view = _fit_height(np.asarray(observation["image"]), height)
        top_down = np.ascontiguousarray(scene.render_top_down())  # the static map is cached: see map_cache
        if len(self.trail) > 1:
            cv2.polylines(top_down, [np.array(self.trail, dtype=np.int32)], False, TRAIL_RGB, 2, cv2.LINE_AA)
        top_down = _fit_height(top_down, height)
        if self.flash_left:
            colour, label = self.flash
            cv2.rectangle(view, (0, 0), (view.shape[1] - 1, view.shape[0] - 1), colour, max(4, height // 32))
            origin, scale = (12, 12 + height // 8), height / 280
            cv2.putText(view, label, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 2, cv2.LINE_AA)
        width = view.shape[1] + GAP + top_down.shape[1]
        frame = np.empty((height + CAPTION_HEIGHT, width, 3), np.uint8)
        frame[:height, : view.shape[1]] = view
        frame[:height, view.shape[1] : view.shape[1] + GAP] = 255
        frame[:height, view.shape[1] + GAP :] = top_down
        rate = f"{self.successes / self.tasks:.2f} ({self.successes}/{self.tasks})" if self.tasks else "-"
        caption = self._goal_caption(info["goal_text"], width).copy()
        text = (
            f"task {info['task_index']}  task step {info['task_step']}  stream step {info['stream_step']}"
            f"  success rate {rate}"
        )
        _caption_line(caption, text, 1)
        frame[height:] = caption
        return _even(frame)

    def _goal_caption(self, goal_text: str, width: int) -> np.ndarray:
        """The caption's background and goal line, drawn once per goal (its second line changes every step)."""
        key = (goal_text, width)
        if self._caption_key != key:
            caption = np.full((CAPTION_HEIGHT, width, 3), 250, np.uint8)
            _caption_line(caption, f"goal: {goal_text}", 0)
            self._caption_key, self._caption = key, caption
        return self._caption

    def close(self) -> Path | None:
        return self.writer.close()
