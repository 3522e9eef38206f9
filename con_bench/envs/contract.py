"""What every con-bench env checks and says the same way: the render mode, the image size and the
error for an action outside the action space. (The info dict is the task stream's:
``TaskStreams.info``.)"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

RENDER_MODES = ("rgb_array",)


def check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")


def image_shape(image_size: int | Sequence[int]) -> tuple[int, int]:
    """(height, width) from an int (square) or a (height, width) pair."""
    if isinstance(image_size, (int, np.integer)):
        return int(image_size), int(image_size)
    height, width = image_size
    return int(height), int(width)


def invalid_action_error(env_name: str, action: Any, action_names: Sequence[str]) -> ValueError:
    names = ", ".join(f"{i}={name}" for i, name in enumerate(action_names))
    return ValueError(f"invalid action {action!r} for {env_name} action space Discrete({len(action_names)}) ({names})")
