"""Checks an agent makes of its checkpoint before any step: the bytes its file pins, and the spaces
it was trained on."""

from __future__ import annotations

from pathlib import Path

from con_bench.agent.contract import AgentSpec
from con_bench.errors import InvalidInput, MissingFile
from con_bench.files import file_sha256


def check_checkpoint_sha256(path: str | Path, sha256: str) -> None:
    """Refuse a checkpoint whose bytes are not the ones an agent file pins (a results file's agent
    hash then identifies the weights too)."""
    if not Path(path).is_file():
        raise MissingFile(f"checkpoint {path} does not exist")
    actual = file_sha256(path)
    if actual != sha256:
        raise InvalidInput(f"checkpoint {path} has SHA-256 {actual[:12]}…, the agent file expects {sha256[:12]}…")


def check_checkpoint_fits(
    checkpoint: str | Path,
    spec: AgentSpec,
    actions: int,
    goals: int,
    image_shape: tuple[int, ...] | None = None,
    image_dtype=None,
) -> None:
    """Refuse, before any step, a checkpoint trained on another env's spaces than ``spec``'s: ``actions``
    and ``goals`` are the sizes it was trained with, ``image_shape`` (height, width, channels, or
    channels first) and ``image_dtype`` its image input where it fixes one."""
    env = spec.observation_space
    mismatches = []
    if actions != spec.action_space.n:
        mismatches.append(f"{actions} actions vs {spec.action_space.n}")
    if goals != env["goal"].n:
        mismatches.append(f"{goals} goals vs {env['goal'].n}")
    if image_shape is not None:
        h, w, c = env["image"].shape
        if tuple(image_shape) not in ((h, w, c), (c, h, w)) or (
            image_dtype is not None and image_dtype != env["image"].dtype
        ):
            mismatches.append(f"image {tuple(image_shape)} {image_dtype} vs {env['image'].shape} {env['image'].dtype}")
    if mismatches:
        raise InvalidInput(
            f"checkpoint {checkpoint} was trained on other spaces than {spec.env_id}'s: {'; '.join(mismatches)}"
        )
