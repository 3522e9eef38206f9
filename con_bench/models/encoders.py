"""Observation encoders shared by StateLinFormer and the SPOC-style baseline.

Images: a small strided CNN trained from scratch. The paper uses a frozen pretrained image encoder;
no such weights can be fetched offline, so frames are encoded by this CNN instead (for large frames
such as ConRoom's 394x224, after downscaling to ``input_size``). It opens with a non-overlapping
``patch`` x ``patch`` convolution, then stride-2 3x3 convolutions with ReLU, in channels-last layout:
on CPU this is 2.8x faster to train than 5x5/3x3 stride-2 GELU layers in NCHW (the CNN was ~60% of
a training step; see docs/models.md). Goals and previous actions are
learned embeddings; the previous-action vocabulary has one extra id for "no previous action".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class EncoderConfig:
    num_goals: int = 15
    num_actions: int = 3
    channels: tuple[int, ...] = (32, 64, 64)  # the first layer is the patch convolution
    patch: int = 4
    input_size: tuple[int, int] | None = None  # resize frames to (H, W) first; None keeps them
    goal_dim: int = 32
    action_dim: int = 32


def encoder_from_dict(data: dict) -> EncoderConfig:
    """Inverse of dataclasses.asdict for a checkpoint's encoder config (JSON has no tuples)."""
    data = dict(data)
    data["channels"] = tuple(data["channels"])
    if data.get("input_size") is not None:
        data["input_size"] = tuple(data["input_size"])
    return EncoderConfig(**data)


def resolve_preset(presets: dict, name: str, family: str, encoder: EncoderConfig | None, overrides: dict) -> dict:
    """A preset's settings with overrides; ``encoder`` brings the env's goals, actions and frame size
    while the preset keeps its own CNN (widths and patch size)."""
    if name not in presets:
        raise ValueError(f"unknown {family} preset {name!r}; choose from {sorted(presets)}")
    settings = {**presets[name], **overrides}
    if encoder is not None:
        base = asdict(settings.get("encoder", EncoderConfig()))
        from_env = {k: v for k, v in asdict(encoder).items() if k not in ("channels", "patch")}
        settings["encoder"] = EncoderConfig(**{**base, **from_env})
    return settings


MAX_ENCODER_SIDE = 128  # larger frames (ConRoom's 394x224) are downscaled to this longest side


def encoder_for(image_shape: tuple[int, ...], num_goals: int, num_actions: int) -> EncoderConfig:
    """The encoder settings an env's observations call for."""
    height, width = image_shape[:2]
    scale = MAX_ENCODER_SIDE / max(height, width)
    size = None if scale >= 1 else (max(8, round(height * scale)), max(8, round(width * scale)))
    return EncoderConfig(num_goals=int(num_goals), num_actions=int(num_actions), input_size=size)


class ImageEncoder(nn.Module):
    def __init__(self, config: EncoderConfig, out_dim: int):
        super().__init__()
        layers, previous = [], 3
        for i, width in enumerate(config.channels):
            if i == 0:
                layers.append(nn.Conv2d(previous, width, config.patch, stride=config.patch))
            else:
                layers.append(nn.Conv2d(previous, width, 3, stride=2, padding=1))
            layers.append(nn.ReLU())
            previous = width
        self.conv = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4)).to(memory_format=torch.channels_last)
        self.proj = nn.Linear(previous * 16, out_dim)
        self.input_size = config.input_size

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(..., H, W, 3) -> (..., out_dim): uint8 frames as the env renders them, or floating-point
        frames that ``prepare_images`` already made of them (the trainer prepares each stored frame once)."""
        lead = images.shape[:-3]
        if not images.is_floating_point():
            images = prepare_images(images, self.input_size)
        elif self.input_size is not None and tuple(images.shape[-3:-1]) != tuple(self.input_size):
            raise ValueError(
                f"prepared frames are {tuple(images.shape[-3:-1])}; this encoder takes {tuple(self.input_size)}"
            )
        x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2)  # a channels-last view of NHWC
        x = x.to(self.proj.weight.dtype, memory_format=torch.channels_last)
        return self.proj(self.conv(x).flatten(1)).reshape(*lead, -1)


def prepare_images(images: torch.Tensor, input_size: tuple[int, int] | None) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float32 (..., h, w, 3) in [0, 1]: what the CNN sees. One function for
    acting and training, so both give the CNN the same numbers; per frame, so a frame comes out the same
    in any batch.

    Downscaling to ``input_size`` averages the bins of adaptive average pooling (``F.interpolate``'s
    "area" mode: rows floor(i*H/h) to ceil((i+1)*H/h), likewise columns), summed exactly in integers
    and divided once, which makes it exact and ~2x faster on CPU than pooling floats (it differs from
    ``F.interpolate`` by float rounding, <= 3e-7)."""
    if input_size is None or tuple(images.shape[-3:-1]) == tuple(input_size):
        return images.to(torch.float32) / 255.0
    lead = images.shape[:-3]
    frames = images.reshape(-1, *images.shape[-3:])
    small = torch.from_numpy(area_downscale(frames.cpu().numpy(), tuple(input_size)))
    return small.to(images.device).reshape(*lead, *small.shape[1:])


def area_downscale(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 (N, H, W, C) -> float32 (N, h, w, C): each output pixel the mean of its adaptive-pooling bin."""
    row_bins, column_bins = _bins(frames.shape[1], size[0]), _bins(frames.shape[2], size[1])
    row_widths, column_widths = row_bins[1] - row_bins[0], column_bins[1] - column_bins[0]
    if int(row_widths.max()) * int(column_widths.max()) * 255 >= 1 << 16:  # sums are uint16
        raise ValueError(f"area_downscale: {frames.shape[1:3]} -> {tuple(size)} is too large a downscale")
    sums = _bin_sums(_bin_sums(frames, 1, *row_bins), 2, *column_bins)
    counts = (row_widths[:, None] * column_widths[None, :] * 255).astype(np.float32)
    return sums.astype(np.float32) / counts[None, :, :, None]


def _bins(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    index = np.arange(n_out)
    return index * n_in // n_out, -(-(index + 1) * n_in // n_out)  # floor(i*n/m), ceil((i+1)*n/m)


def _bin_sums(x: np.ndarray, axis: int, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """uint16 sums of x over the bins [start, end) along ``axis``."""
    width, last = end - start, x.shape[axis] - 1
    total = np.take(x, start, axis=axis).astype(np.uint16)
    shape = [1] * x.ndim
    shape[axis] = len(start)
    for offset in range(1, int(width.max())):
        part = np.take(x, np.minimum(start + offset, last), axis=axis).astype(np.uint16, copy=False)
        inside = offset < width
        if not inside.all():
            part = part * inside.reshape(shape).astype(np.uint16)
        total += part
    return total


class StepEncoder(nn.Module):
    """o_t = fuse(image_t, goal_t); the decoder input is x_t = in(o_t, a_{t-1})."""

    def __init__(self, config: EncoderConfig, d_model: int):
        super().__init__()
        self.config = config
        self.image = ImageEncoder(config, d_model)
        self.goal = nn.Embedding(config.num_goals, config.goal_dim)
        self.action = nn.Embedding(config.num_actions + 1, config.action_dim)  # last id: no previous action
        self.fuse_observation = nn.Linear(d_model + config.goal_dim, d_model)
        self.fuse_action = nn.Linear(d_model + config.action_dim, d_model)

    @property
    def no_action(self) -> int:
        return self.config.num_actions

    def observation(self, images: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        return self.fuse_observation(torch.cat([self.image(images), self.goal(goals.long())], dim=-1))

    def forward(self, images: torch.Tensor, goals: torch.Tensor, previous_actions: torch.Tensor) -> torch.Tensor:
        o = F.gelu(self.observation(images, goals))
        return self.fuse_action(torch.cat([o, self.action(previous_actions.long())], dim=-1))
