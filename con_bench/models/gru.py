"""A GRU navigator: the control that tells the StateLinFormer's architecture from its training recipe.

The same step encoder and action head as StateLinFormer, with a stack of GRU layers in place of the
RWKV-7 decoder; its memory is the GRU's hidden state, carried across training segments (stateful)
or zeroed (stateless) exactly as StateLinFormer's is, and through the whole stream when acting.
Memory Gym (JMLR 2025) found a GRU ahead of Transformer-XL on endless memory tasks, so it is the
natural recurrent baseline of the same size.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from con_bench.models.encoders import EncoderConfig, StepEncoder, encoder_from_dict, resolve_preset


@dataclass(frozen=True)
class GruConfig:
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    d_model: int = 192  # the encoder's output, the GRU's input
    hidden: int = 432
    n_layer: int = 2

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> GruConfig:
        return cls(**{**data, "encoder": encoder_from_dict(data["encoder"])})


PRESETS = {
    # 2.36M parameters on ConMaze, 1.4% more than StateLinFormer's small preset.
    "small": dict(d_model=192, hidden=432, n_layer=2),
    "paper": dict(d_model=512, hidden=1024, n_layer=3, encoder=EncoderConfig(channels=(64, 128, 256))),
}


def preset(name: str, encoder: EncoderConfig | None = None, **overrides) -> GruConfig:
    return GruConfig(**resolve_preset(PRESETS, name, "GRU", encoder, overrides))


@dataclass
class GruState:
    """The hidden state of every GRU layer: (L, B, hidden)."""

    hidden: torch.Tensor

    def detach(self) -> GruState:
        return GruState(self.hidden.detach())

    def reset_rows(self, rows: torch.Tensor) -> GruState:
        """A copy with the batch rows where ``rows`` (B,) is True set back to zero."""
        keep = (~rows.to(torch.bool)).to(self.hidden.device)
        return GruState(self.hidden * keep[None, :, None].to(self.hidden.dtype))


class GruNavigator(nn.Module):
    kind = "gru"

    def __init__(self, config: GruConfig):
        super().__init__()
        self.config = config
        self.encoder = StepEncoder(config.encoder, config.d_model)
        self.decoder = nn.GRU(config.d_model, config.hidden, num_layers=config.n_layer, batch_first=True)
        self.head = nn.Sequential(
            nn.Linear(config.hidden, config.d_model), nn.GELU(), nn.Linear(config.d_model, config.encoder.num_actions)
        )

    def initial_state(self, batch: int, device=None) -> GruState:
        return GruState(torch.zeros(self.config.n_layer, batch, self.config.hidden, device=device))

    def forward(self, images, goals, previous_actions, state: GruState | None = None, mode: str = "auto"):
        """images (B, T, H, W, 3) uint8, goals and previous actions (B, T) -> logits (B, T, A), state.
        ``mode`` is StateLinFormer's (how its WKV is computed); a GRU has one form."""
        x = self.encoder(images, goals, previous_actions)
        if state is None:
            state = self.initial_state(x.shape[0], x.device)
        y, hidden = self.decoder(x, state.hidden.to(x.dtype))
        return self.head(y), GruState(hidden)

    @torch.no_grad()
    def act_step(self, context: GruState, images, goals, previous_actions, task_steps):
        """One step of B streams: (B, H, W, 3), (B,), (B,), (B,) -> logits (B, A), new context."""
        logits, state = self(images[:, None], goals[:, None], previous_actions[:, None], context)
        return logits[:, 0], state

    def initial_context(self, batch: int, device=None) -> GruState:
        return self.initial_state(batch, device)

    @staticmethod
    def forget_rows(context: GruState, rows: torch.Tensor) -> GruState:
        return context.reset_rows(rows)

    @staticmethod
    def memory_norms(context: GruState) -> torch.Tensor:
        """(L, B): the norm of each layer's hidden state."""
        return torch.linalg.vector_norm(context.hidden, dim=-1)
