"""The SPOC-style baseline: a causal Transformer over a window of at most 100 steps.

Per step, the fused image/goal observation plus a previous-action embedding plus a sinusoidal
encoding of the step's index within its task enter a causal Transformer decoder (pre-norm blocks,
nanoGPT style); an MLP head gives action logits. As in the paper, it is trained on windows of at
most ``window`` steps inside single tasks, and at evaluation its context holds the current task's
last ``window`` steps and is cleared when a task ends; a task's first step sees no previous action.

Acting keeps a key/value cache per layer (``SpocPolicy.act_step``; ``cache=False`` is the full
recompute it must equal, kept for tests and benchmarks). Which steps it can serve is set by the
model, not by the position encoding:

- The step index enters only through the inputs (added to each step's token) and counts from the
  task start, not from the window start, so a step's token and its layer-1 key/value never change
  while the step stays in the window; there are no relative positions to shift.
- Above layer 1, though, a key/value is a function of everything its step attended to below. While
  the window grows (a task's first ``window`` steps) the window starts at the task start, so the
  cached keys/values are exactly what a recompute gives, and a step is one new query per layer:
  O(window) attention, no O(window) MLP work.
- Once the window slides (task step >= ``window``), every step drops the oldest step, and with it
  a term of every remaining step's layer-1 attention; every layer >= 2 key/value changes. A cache of
  them (ring buffer or not) would then be a different model: each step would see a receptive field
  reaching back before the window, which this model was neither trained nor scored with (its
  official task records come from the recompute). Measured on the shipped weights over 300 sliding
  steps of a ConMaze stream, such a cache moved the logits by up to 0.86 (median 0.15) and changed
  the argmax action on 31 steps. So a sliding step recomputes the window, exactly
  as the full recompute does, skipping only what the one new query does not need: the last layer's
  attention, MLP and the head for the earlier steps. ``tests/test_spoc_cache.py`` checks both
  phases against the full recompute, and ``benchmarks/agent_speed.py`` times both.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from con_bench.errors import InvalidInput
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

    def _heads(self, z: torch.Tensor) -> torch.Tensor:
        """(B, T, C) -> (B, H, T, C / H)."""
        return z.view(*z.shape[:2], self.n_head, -1).transpose(1, 2)

    def _out(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        x = x + self.proj(y.transpose(1, 2).reshape(x.shape))
        return x + self.mlp(self.ln2(x))

    def step(self, x, keys, values, slot, visible) -> torch.Tensor:
        """One new step per row, attending through this layer's cache.

        x (B, C): the new step's input; ``keys``/``values`` (B, H, S, C / H) are written at ``slot``
        (B,) and the query attends to the slots ``visible`` (B, S) marks (earlier steps and itself)."""
        rows = torch.arange(len(x), device=x.device)
        q, k, v = self.qkv(self.ln1(x[:, None])).split(x.shape[-1], dim=-1)  # (B, 1, C) each
        keys[rows, :, slot] = k.view(len(x), self.n_head, -1)
        values[rows, :, slot] = v.view(len(x), self.n_head, -1)
        span = visible.shape[1]
        y = F.scaled_dot_product_attention(
            self._heads(q), keys[:, :, :span], values[:, :, :span], attn_mask=visible[:, None, None, :]
        )
        return self._out(x[:, None], y)[:, 0]

    def window(self, x: torch.Tensor, last_only: bool = False) -> torch.Tensor:
        """A full window without padding (B, T, C), causal; ``last_only``: the newest step alone (B, 1, C),
        which needs every step's key and value but only that one query."""
        c = x.shape[-1]
        h = self.ln1(x)
        if not last_only:
            q, k, v = (self._heads(z) for z in self.qkv(h).split(c, dim=-1))
            return self._out(x, F.scaled_dot_product_attention(q, k, v, is_causal=True))
        k, v = (self._heads(z) for z in F.linear(h, self.qkv.weight[c:], self.qkv.bias[c:]).split(c, dim=-1))
        q = self._heads(F.linear(h[:, -1:], self.qkv.weight[:c], self.qkv.bias[:c]))
        return self._out(x[:, -1:], F.scaled_dot_product_attention(q, k, v))  # the newest step sees all


@dataclass
class SpocContext:
    """The rolling per-stream window: embedded steps (B, W, C) and how many are valid, newest last.

    ``keys``/``values``: the cached path's per-layer cache, (B, H, W + 1, C / H) each, of the steps
    of a growing window (slot i holds the window's i-th step; slot W is scratch for rows whose
    window slides, which recompute instead). None for a context stepped by the full recompute, so
    a stale cache is never read."""

    tokens: torch.Tensor
    length: torch.Tensor  # (B,)
    keys: list[torch.Tensor] | None = None
    values: list[torch.Tensor] | None = None


class SpocPolicy(nn.Module):
    kind = "spoc"
    use_cache = True  # act_step's default: the key/value cache (False: recompute the window every step)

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
            raise InvalidInput(f"window of {images.shape[1]} steps exceeds the context of {self.config.window}")
        if valid is None:
            valid = torch.ones(images.shape[:2], dtype=torch.bool, device=images.device)
        return self.decode(self.embed(images, goals, previous_actions, task_steps), valid)

    def initial_context(self, batch: int, device=None, cache: bool | None = None) -> SpocContext:
        dtype, window, d_model = self.ln_out.weight.dtype, self.config.window, self.config.d_model
        context = SpocContext(
            tokens=torch.zeros(batch, window, d_model, device=device, dtype=dtype),
            length=torch.zeros(batch, dtype=torch.long, device=device),
        )
        if self.use_cache if cache is None else cache:
            shape = (batch, self.config.n_head, window + 1, d_model // self.config.n_head)
            # Zeros, not empty: a masked slot gets weight 0, and 0 * NaN would still be NaN.
            context.keys = [torch.zeros(shape, device=device, dtype=dtype) for _ in self.blocks]
            context.values = [torch.zeros(shape, device=device, dtype=dtype) for _ in self.blocks]
        return context

    @staticmethod
    def forget_rows(context: SpocContext, rows: torch.Tensor) -> SpocContext:
        """The context with the windows of the streams where ``rows`` (B,) is True emptied (a cached
        row's slots are rewritten as its window grows again, so they need no clearing)."""
        length = torch.where(rows.to(context.length.device), torch.zeros_like(context.length), context.length)
        return SpocContext(context.tokens, length, context.keys, context.values)

    @torch.no_grad()
    def act_step(self, context: SpocContext, images, goals, previous_actions, task_steps, cache: bool | None = None):
        """One step of B streams. Rows whose task just started (task_step 0) begin an empty window.

        ``cache`` (default ``use_cache``): serve growing windows from the key/value cache and recompute
        only sliding ones (see the module docstring); False recomputes every row's whole window. The
        cached path writes into ``context``'s buffers in place (the returned context shares them)."""
        if not (self.use_cache if cache is None else cache):
            return self._act_step_recompute(context, images, goals, previous_actions, task_steps)
        if context.keys is None:
            raise InvalidInput("this context was stepped without the cache; start it with initial_context(cache=True)")
        window = self.config.window
        new_task = task_steps == 0
        held = torch.where(new_task, torch.zeros_like(context.length), context.length)  # steps before this one
        token = self.embed(images, goals, previous_actions, task_steps)  # (B, C)
        sliding = held >= window
        logits = torch.empty(len(held), self.config.encoder.num_actions, device=token.device, dtype=token.dtype)
        tokens = context.tokens
        if not bool(sliding.all()):
            # Growing rows: the new step is window slot `held`, attending to slots 0..held of each layer.
            # Sliding rows ride along on the scratch slot; their output is discarded below.
            slot = held.clamp(max=window)
            span = int(slot.max()) + 1
            visible = torch.arange(span, device=token.device)[None, :] <= slot[:, None]
            x = token
            for block, keys, values in zip(self.blocks, context.keys, context.values):
                x = block.step(x, keys, values, slot, visible)
            logits = self.head(self.ln_out(x))
            growing = ~sliding
            tokens[growing, slot[growing]] = token[growing]
        if bool(sliding.any()):
            # Sliding rows: the window drops its oldest step, so every layer >= 2 key/value changes;
            # recompute it (no padding: these windows are all full).
            rows = sliding.nonzero()[:, 0]
            shifted = torch.cat([tokens[rows, 1:], token[rows, None]], dim=1)
            tokens[rows] = shifted
            x = shifted
            for block in self.blocks[:-1]:
                x = block.window(x)
            x = self.blocks[-1].window(x, last_only=True)[:, 0]
            logits[rows] = self.head(self.ln_out(x))
        length = torch.where(sliding, held, held + 1)
        return logits, SpocContext(tokens, length, context.keys, context.values)

    def _act_step_recompute(self, context: SpocContext, images, goals, previous_actions, task_steps):
        """The full recompute: every row's whole window through every layer, every step."""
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
