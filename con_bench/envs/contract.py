"""What every con-bench env checks and says the same way: the render mode, the image size, the
error for an action outside the action space, and the form of ``info["privileged"]``. (The rest of
the info dict is the task stream's: ``TaskStreams.info``.)"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from con_bench.errors import InvalidInput

RENDER_MODES = ("rgb_array",)


def check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise InvalidInput(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")


def image_shape(image_size: int | Sequence[int]) -> tuple[int, int]:
    """(height, width) from an int (square) or a (height, width) pair."""
    if isinstance(image_size, (int, np.integer)):
        return int(image_size), int(image_size)
    height, width = image_size
    return int(height), int(width)


def invalid_action_error(env_name: str, action: Any, action_names: Sequence[str]) -> ValueError:
    names = ", ".join(f"{i}={name}" for i, name in enumerate(action_names))
    return ValueError(f"invalid action {action!r} for {env_name} action space Discrete({len(action_names)}) ({names})")


class PrivilegedInfo(Mapping):
    """``info["privileged"]``: one env's ground truth (pose, visible cells, the scene), read like a dict.

    A ``Mapping`` but deliberately not a ``dict``: Gymnasium's vector envs (sync, async and the
    native ConMaze one) stack a dict's arrays across envs, which fails for arrays whose length
    differs per env (``visible_cells``), while any other object is carried whole, one per env, in an
    object array: ``infos["privileged"][i]`` is env i's, whichever vector env made it."""

    __slots__ = ("_fields",)

    def __init__(self, fields: dict[str, Any]):
        self._fields = fields

    def __getitem__(self, key: str) -> Any:
        return self._fields[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._fields)

    def __len__(self) -> int:
        return len(self._fields)

    def __repr__(self) -> str:
        return f"PrivilegedInfo({', '.join(self._fields)})"
