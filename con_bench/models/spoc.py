"""The SPOC-style baseline: a causal Transformer over a window of at most 100 steps.

Per step, the fused image/goal observation plus a previous-action embedding plus a sinusoidal
encoding of the step's index within its task enter a causal Transformer decoder (pre-norm blocks,
nanoGPT style); an MLP head gives action logits. As in the paper, it is trained on windows of at
most ``window`` steps inside single tasks, and at evaluation its context holds the current task's
last ``window`` steps and is cleared when a task ends; a task's first step sees no previous action.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from con_bench.models.encoders import EncoderConfig, StepEncoder, encoder_from_dict, resolve_preset


@dataclass(frozen=True)
class SpocConfig:
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    d_model: int = 192
    n_layer: int = 4
    n_head: int = 8
    window: int = 100
    max_task_steps: int = 1000  # longest task whose step index is encoded

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SpocConfig:
        return cls(**{**data, "encoder": encoder_from_dict(data["encoder"])})


PRESETS = {
    # 4 layers x 192: 2.16M parameters, within 7% of StateLinFormer's small preset (2.32M), so the
    # reference comparison is between memories, not model sizes.
    "small": dict(d_model=192, n_layer=4, n_head=8),
    # SPOC's decoder: 3 layers x 512, 8 heads.
    "paper": dict(d_model=512, n_layer=3, n_head=8, encoder=EncoderConfig(channels=(64, 128, 256))),
}


def preset(name: str, encoder: EncoderConfig | None = None, **overrides) -> SpocConfig:
    return SpocConfig(**resolve_preset(PRESETS, name, "SPOC", encoder, overrides))


def sinusoidal(positions: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    frequencies = torch.exp(-math.log(10000.0) * torch.arange(half, device=positions.device) / half)
    angles = positions.float()[..., None] * frequencies
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Block(nn.Module):
    def __init__(self, config: SpocConfig):
        super().__init__()
        c = config.d_model
        self.n_head = config.n_head
        self.ln1, self.ln2 = nn.LayerNorm(c), nn.LayerNorm(c)
        self.qkv = nn.Linear(c, 3 * c)
        self.proj = nn.Linear(c, c)
        self.mlp = nn.Sequential(nn.Linear(c, 4 * c), nn.GELU(), nn.Linear(4 * c, c))

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        batch, t_len, c = x.shape
        q, k, v = self.qkv(self.ln1(x)).split(c, dim=-1)
        q, k, v = (z.view(batch, t_len, self.n_head, c // self.n_head).transpose(1, 2) for z in (q, k, v))
        causal = torch.ones(t_len, t_len, dtype=torch.bool, device=x.device).tril()
        mask = causal[None] & valid[:, None, :]  # attend to earlier, valid steps only
        mask = mask | torch.eye(t_len, dtype=torch.bool, device=x.device)[None]  # padding rows see themselves
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None])
        x = x + self.proj(y.transpose(1, 2).reshape(batch, t_len, c))
        return x + self.mlp(self.ln2(x))


@dataclass
class SpocContext:
    """The rolling per-stream window: embedded steps (B, W, C) and how many are valid, newest last."""

    tokens: torch.Tensor
    length: torch.Tensor  # (B,)


class SpocPolicy(nn.Module):
    kind = "spoc"

    def __init__(self, config: SpocConfig):
        super().__init__()
        self.config = config
        self.encoder = StepEncoder(config.encoder, config.d_model)
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.n_layer))
        self.ln_out = nn.LayerNorm(config.d_model)
        self.head = nn.Sequential(
            nn.Linear(config.d_model, config.d_model), nn.GELU(), nn.Linear(config.d_model, config.encoder.num_actions)
        )

    def embed(self, images, goals, previous_actions, task_steps) -> torch.Tensor:
        # Each task is its own episode: its first step has no previous action. The rule lives here, the
        # one place both training windows and acting pass through, so the two cannot disagree.
        task_start = task_steps == 0
        previous_actions = previous_actions.masked_fill(task_start, self.encoder.no_action)
        x = self.encoder(images, goals, previous_actions)
        steps = task_steps.clamp(max=self.config.max_task_steps)
        return x + sinusoidal(steps, self.config.d_model).to(x.dtype)

    def decode(self, tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        x = tokens
        for block in self.blocks:
            x = block(x, valid)
        return self.head(self.ln_out(x))

    def forward(self, images, goals, previous_actions, task_steps, valid=None):
        """Windows (B, T <= window, ...) -> logits (B, T, A); ``valid`` (B, T) masks padding."""
        if images.shape[1] > self.config.window:
            raise ValueError(f"window of {images.shape[1]} steps exceeds the context of {self.config.window}")
        if valid is None:
            valid = torch.ones(images.shape[:2], dtype=torch.bool, device=images.device)
        return self.decode(self.embed(images, goals, previous_actions, task_steps), valid)

    def initial_context(self, batch: int, device=None) -> SpocContext:
        return SpocContext(
            tokens=torch.zeros(
                batch, self.config.window, self.config.d_model, device=device, dtype=self.ln_out.weight.dtype
            ),
            length=torch.zeros(batch, dtype=torch.long, device=device),
        )

    @torch.no_grad()
    def act_step(self, context: SpocContext, images, goals, previous_actions, task_steps):
        """One step of B streams. Rows whose task just started (task_step 0) begin an empty window."""
        new_task = task_steps == 0
        length = torch.where(new_task, torch.zeros_like(context.length), context.length)
        token = self.embed(images, goals, previous_actions, task_steps)  # (B, C)
        # Windows are kept left-aligned: shift out the oldest step of rows that are full.
        full = length >= self.config.window
        tokens = context.tokens.clone()
        tokens[full] = torch.roll(tokens[full], shifts=-1, dims=1)
        length = torch.where(full, length - 1, length)
        tokens[torch.arange(len(length)), length] = token
        length = length + 1
        t_len = int(length.max())
        valid = torch.arange(t_len, device=tokens.device)[None, :] < length[:, None]
        logits = self.decode(tokens[:, :t_len], valid)
        return logits[torch.arange(len(length)), length - 1], SpocContext(tokens, length)
