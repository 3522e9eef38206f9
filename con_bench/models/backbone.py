"""Frozen pretrained image features: what a reference model sees of a frame when its encoder is a
pretrained backbone instead of a CNN trained from zero.

``FrozenBackbone(name, input_size)`` maps uint8 frames (N, H, W, 3) to float16 feature vectors
(N, dim): the frame downscaled to ``input_size`` exactly as the trained CNN's input is
(``frames.prepare_images``), through the frozen network, the last block's feature map (320 channels
on a grid of 1/32 of the input) flattened channel-major. The trainer reads these vectors from a cache
made once per dataset (``con_bench.training.features``); an agent computes them from its frames. Both
go through ``FrozenBackbone.__call__``, which runs the network on chunks of exactly ``CHUNK`` frames
(the last one padded), so a frame's features do not depend on how many frames are encoded with it:
the cached vector and the one computed while acting are the same numbers.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from con_bench.errors import InvalidInput
from con_bench.models.efficientnet_lite import load_pretrained, weights_sha256
from con_bench.models.frames import prepare_images

BACKBONES = ("efficientnet-lite0",)
CHUNK = 16  # frames per forward pass, always (padded): a frame's features never depend on its batch
STRIDE = 32  # the feature map's cell, in input pixels
CHANNELS = 320


def feature_grid(input_size: tuple[int, int]) -> tuple[int, int]:
    """The feature map's (rows, columns) for frames of ``input_size`` (TensorFlow's "SAME": ceil)."""
    return math.ceil(input_size[0] / STRIDE), math.ceil(input_size[1] / STRIDE)


def feature_dim(input_size: tuple[int, int]) -> int:
    rows, columns = feature_grid(input_size)
    return CHANNELS * rows * columns


def check_backbone(name: str) -> None:
    if name not in BACKBONES:
        raise InvalidInput(f"unknown image backbone {name!r}; choose from {', '.join(BACKBONES)}")


class FrozenBackbone:
    """Not an ``nn.Module`` on purpose: its weights ship in their own package, so they stay out of
    every checkpoint's state dict and out of every optimizer."""

    def __init__(self, name: str, input_size: tuple[int, int], device: str | torch.device = "cpu"):
        check_backbone(name)
        self.name, self.input_size = name, tuple(int(s) for s in input_size)
        self.network = load_pretrained().to(device)
        self.device = torch.device(device)
        self.dim = feature_dim(self.input_size)

    def describe(self) -> dict:
        """What a feature cache records of the features it holds (a cache of other features is refused)."""
        return {
            "backbone": self.name,
            "weights_sha256": weights_sha256(),
            "input_size": list(self.input_size),
            "grid": list(feature_grid(self.input_size)),
            "channels": CHANNELS,
            "dim": self.dim,
            "dtype": "float16",
        }

    def to(self, device: str | torch.device) -> FrozenBackbone:
        self.network.to(device)
        self.device = torch.device(device)
        return self

    @torch.no_grad()
    def __call__(self, frames: torch.Tensor | np.ndarray) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> float16 (N, dim) on the backbone's device."""
        frames = torch.as_tensor(frames)
        if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise InvalidInput(f"frames must be uint8 (N, H, W, 3), got {tuple(frames.shape)} {frames.dtype}")
        out = torch.empty((len(frames), self.dim), dtype=torch.float16, device=self.device)
        for start in range(0, len(frames), CHUNK):
            chunk = frames[start : start + CHUNK]
            n = len(chunk)
            if n < CHUNK:
                chunk = torch.cat([chunk, chunk.new_zeros((CHUNK - n, *chunk.shape[1:]))])
            images = prepare_images(chunk, self.input_size).to(self.device).permute(0, 3, 1, 2).contiguous()
            out[start : start + n] = self.network.block_map(images)[:n].flatten(1).half()
        return out


__all__ = ["BACKBONES", "FrozenBackbone", "check_backbone", "feature_dim", "feature_grid"]
