"""Observation encoders shared by StateLinFormer and the SPOC-style baseline.

Images, one of two ways (``EncoderConfig.backbone``):

- ``None``: a small strided CNN trained from zero with the model (for large frames such as ConRoom's
  394x224, after downscaling to ``input_size``);
- a frozen pretrained backbone (``con_bench.models.backbone``: EfficientNet-Lite0's ImageNet
  weights, as the paper, SPOC and EmbCLIP start from a frozen pretrained encoder), whose feature map
  a small trained head (``BackboneHead``: a 1x1 convolution, then a linear layer) reads. The head
  takes either frames, which it encodes with the backbone (acting), or the backbone's cached feature
  vectors (training: ``con_bench.training.features``).

The CNN It opens with a non-overlapping
``patch`` x ``patch`` convolution, then stride-2 3x3 convolutions with ReLU, in channels-last layout:
on CPU this is 2.8x faster to train than 5x5/3x3 stride-2 GELU layers in NCHW (the CNN was ~60% of
a training step; see docs/models.md). Goals and previous actions are
learned embeddings; the previous-action vocabulary has one extra id for "no previous action".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from con_bench.errors import InvalidInput
from con_bench.models.backbone import CHANNELS, FrozenBackbone, check_backbone, feature_dim, feature_grid
from con_bench.models.frames import prepare_images
from con_bench.models.odometry import NUM_HEADINGS, OFFSET_IDS


@dataclass(frozen=True)
class EncoderConfig:
    num_goals: int = 15
    num_actions: int = 3
    channels: tuple[int, ...] = (32, 64, 64)  # the first layer is the patch convolution
    patch: int = 4
    input_size: tuple[int, int] | None = None  # resize frames to (H, W) first; None keeps them
    goal_dim: int = 32
    action_dim: int = 32
    backbone: str | None = None  # a frozen pretrained image encoder (backbone.BACKBONES); None: the CNN
    head_channels: int = 64  # the backbone head's 1x1 convolution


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
        raise InvalidInput(f"unknown {family} preset {name!r}; choose from {sorted(presets)}")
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
            raise InvalidInput(
                f"prepared frames are {tuple(images.shape[-3:-1])}; this encoder takes {tuple(self.input_size)}"
            )
        x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2)  # a channels-last view of NHWC
        x = x.to(self.proj.weight.dtype, memory_format=torch.channels_last)
        return self.proj(self.conv(x).flatten(1)).reshape(*lead, -1)


class BackboneHead(nn.Module):
    """The trained part of a pretrained-backbone encoder: 1x1 convolution and ReLU over the frozen
    feature map, flattened, then a linear layer to ``out_dim``. The backbone itself is loaded only
    when frames come in (a model trained on cached features never needs it) and is not a submodule,
    so it is in no checkpoint."""

    def __init__(self, config: EncoderConfig, out_dim: int):
        super().__init__()
        check_backbone(config.backbone)
        if config.input_size is None:
            raise InvalidInput("a backbone encoder needs input_size: the frame size the backbone sees")
        self.config = config
        self.grid = feature_grid(config.input_size)
        self.feature_dim = feature_dim(config.input_size)
        self.reduce = nn.Conv2d(CHANNELS, config.head_channels, 1)
        self.proj = nn.Linear(config.head_channels * self.grid[0] * self.grid[1], out_dim)
        self._backbone: FrozenBackbone | None = None

    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> float16 (N, feature_dim): what a feature cache holds for them."""
        device = self.proj.weight.device
        if self._backbone is None:
            self._backbone = FrozenBackbone(self.config.backbone, self.config.input_size, device)
        elif self._backbone.device != device:
            self._backbone.to(device)
        return self._backbone(frames)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(..., H, W, 3) uint8 frames or (..., feature_dim) cached features -> (..., out_dim)."""
        if images.dtype == torch.uint8:
            lead = images.shape[:-3]
            features = self.features(images.reshape(-1, *images.shape[-3:])).reshape(*lead, -1)
        else:
            features = images
        if features.shape[-1] != self.feature_dim:
            raise InvalidInput(
                f"features have {features.shape[-1]} values; this encoder's backbone gives {self.feature_dim}"
            )
        lead = features.shape[:-1]
        x = features.reshape(-1, CHANNELS, *self.grid).to(self.proj.weight.dtype)
        return self.proj(F.relu(self.reduce(x)).flatten(1)).reshape(*lead, -1)


def image_encoder(config: EncoderConfig, out_dim: int) -> nn.Module:
    return ImageEncoder(config, out_dim) if config.backbone is None else BackboneHead(config, out_dim)


class PoseEmbedding(nn.Module):
    """The dead-reckoned pose ids (..., 3) of ``con_bench.models.odometry`` (row offset, column offset,
    heading) -> (..., dim): one learned embedding per coordinate, summed."""

    def __init__(self, dim: int):
        super().__init__()
        self.row = nn.Embedding(OFFSET_IDS, dim)
        self.column = nn.Embedding(OFFSET_IDS, dim)
        self.heading = nn.Embedding(NUM_HEADINGS, dim)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        poses = poses.long()
        return self.row(poses[..., 0]) + self.column(poses[..., 1]) + self.heading(poses[..., 2])


class StepEncoder(nn.Module):
    """o_t = fuse(image_t, goal_t); the decoder input is x_t = in(o_t, a_{t-1}), with the agent's
    dead-reckoned pose p_t beside a_{t-1} where ``pose_dim`` > 0: x_t = in(o_t, a_{t-1}, p_t)."""

    def __init__(self, config: EncoderConfig, d_model: int, pose_dim: int = 0):
        super().__init__()
        self.config = config
        self.image = image_encoder(config, d_model)
        self.goal = nn.Embedding(config.num_goals, config.goal_dim)
        self.action = nn.Embedding(config.num_actions + 1, config.action_dim)  # last id: no previous action
        self.fuse_observation = nn.Linear(d_model + config.goal_dim, d_model)
        self.pose = PoseEmbedding(pose_dim) if pose_dim else None
        self.fuse_action = nn.Linear(d_model + config.action_dim + pose_dim, d_model)

    @property
    def no_action(self) -> int:
        return self.config.num_actions

    def observation(self, images: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        return self.fuse_observation(torch.cat([self.image(images), self.goal(goals.long())], dim=-1))

    def forward(
        self,
        images: torch.Tensor,
        goals: torch.Tensor,
        previous_actions: torch.Tensor,
        poses: torch.Tensor | None = None,
    ) -> torch.Tensor:
        o = F.gelu(self.observation(images, goals))
        parts = [o, self.action(previous_actions.long())]
        if (poses is None) != (self.pose is None):
            raise InvalidInput(
                "this model reads the agent's dead-reckoned pose: give poses"
                if poses is None
                else "poses given to a model that was built without a pose input"
            )
        if poses is not None:
            parts.append(self.pose(poses))
        return self.fuse_action(torch.cat(parts, dim=-1))
