"""StateLinFormer: a linear-attention (RWKV-7) navigator whose memory persists across tasks.

Per step, x_t = o_t ⊕ a_{t-1} (the fused image and goal observation with the previous action; with
``pose_input``, also the agent's dead-reckoned pose, con_bench.models.odometry) goes
through an RWKV-7 decoder and an MLP head to action logits. The decoder's state is the agent's
memory: the trainer carries it across training segments (stateful) or zeroes it (stateless), and at
evaluation it is carried through the whole stream, across tasks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from con_bench.errors import InvalidInput
from con_bench.models.encoders import EncoderConfig, StepEncoder, encoder_from_dict, resolve_preset
from con_bench.models.rwkv7 import RWKV7, RWKV7Config, RWKV7State


@dataclass(frozen=True)
class StateLinFormerConfig:
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    d_model: int = 192
    n_layer: int = 4
    head_size: int = 32
    chunk_len: int = 16
    # A second head on the decoder's output that trains the memory as a map (train --map-loss-weight):
    # for every goal, the first action of a shortest path to it. It acts only through PolicyAgent's map_guidance.
    map_head: bool = False
    # Whether the decoder input carries the previous action (train --no-previous-action: every step
    # gets the "no previous action" id instead). An imitation policy fed its own last action can learn
    # to repeat it, which holds on the expert's trajectories and fails on its own.
    previous_action_input: bool = True
    # Whether the decoder input carries the agent's dead-reckoned pose (train --pose-input; ConMaze:
    # con_bench.models.odometry), so the memory can store where things were, not only what was seen.
    pose_input: bool = False

    @property
    def rwkv(self) -> RWKV7Config:
        return RWKV7Config(self.d_model, self.n_layer, self.head_size, self.chunk_len)

    def to_dict(self) -> dict:
        data = asdict(self)
        # as every checkpoint made before these switches existed records its config
        if not self.map_head:
            del data["map_head"]
        if self.previous_action_input:
            del data["previous_action_input"]
        if not self.pose_input:
            del data["pose_input"]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> StateLinFormerConfig:
        return cls(**{**data, "encoder": encoder_from_dict(data["encoder"])})


POSE_DIM = 32  # the pose embedding's width, as the previous action's

PRESETS = {
    # About 2.3M parameters: trains on a laptop CPU.
    "small": dict(d_model=192, n_layer=4, head_size=32),
    # About 5.7M parameters, the small preset's CNN: the next size up, for a frozen pretrained trunk.
    "medium": dict(d_model=256, n_layer=6, head_size=32),
    # The paper's decoder: 18 layers, hidden 512, 32 heads (head size 16).
    "paper": dict(d_model=512, n_layer=18, head_size=16, encoder=EncoderConfig(channels=(64, 128, 256))),
}


def preset(name: str, encoder: EncoderConfig | None = None, **overrides) -> StateLinFormerConfig:
    return StateLinFormerConfig(**resolve_preset(PRESETS, name, "StateLinFormer", encoder, overrides))


class StateLinFormer(nn.Module):
    kind = "statelinformer"

    def __init__(self, config: StateLinFormerConfig):
        super().__init__()
        self.config = config
        self.encoder = StepEncoder(config.encoder, config.d_model, pose_dim=POSE_DIM if config.pose_input else 0)
        self.decoder = RWKV7(config.rwkv)
        self.head = nn.Sequential(
            nn.Linear(config.d_model, config.d_model), nn.GELU(), nn.Linear(config.d_model, config.encoder.num_actions)
        )
        if config.map_head:
            self.map_head = nn.Linear(config.d_model, config.encoder.num_goals * config.encoder.num_actions)

    def initial_state(self, batch: int, device=None) -> RWKV7State:
        return self.decoder.initial_state(batch, device)

    def forward(
        self,
        images,
        goals,
        previous_actions,
        state: RWKV7State | None = None,
        mode: str = "auto",
        with_map=False,
        poses=None,
    ):
        """images (B, T, H, W, 3) uint8, goals and previous actions (B, T) -> logits (B, T, A), state;
        ``with_map``: and the map head's logits (B, T, G, A), for every goal g the first action towards it;
        ``poses`` (B, T, 3): the dead-reckoned pose ids, for a model with ``pose_input``."""
        if not self.config.previous_action_input:
            previous_actions = torch.full_like(previous_actions, self.encoder.no_action)
        x = self.encoder(images, goals, previous_actions, poses=poses)
        y, state = self.decoder(x, state, mode)
        if not with_map:
            return self.head(y), state
        encoder = self.config.encoder
        return self.head(y), state, self.map_head(y).unflatten(-1, (encoder.num_goals, encoder.num_actions))

    @torch.no_grad()
    def act_step(self, context: RWKV7State, images, goals, previous_actions, task_steps, with_map=False, poses=None):
        """One step of B streams: (B, H, W, 3), (B,), (B,), (B,) -> logits (B, A), new context;
        ``with_map``: and the map head's logits for each stream's own goal (B, A); ``poses`` (B, 3)."""
        poses = None if poses is None else poses[:, None]
        if not with_map:
            logits, state = self(
                images[:, None], goals[:, None], previous_actions[:, None], context, mode="auto", poses=poses
            )
            return logits[:, 0], state
        if not self.config.map_head:
            raise InvalidInput("this StateLinFormer has no map head (it was trained without --map-loss-weight)")
        logits, state, map_logits = self(
            images[:, None], goals[:, None], previous_actions[:, None], context, mode="auto", with_map=True, poses=poses
        )
        return logits[:, 0], state, map_logits[torch.arange(len(goals), device=goals.device), 0, goals]

    def initial_context(self, batch: int, device=None) -> RWKV7State:
        return self.initial_state(batch, device)

    @staticmethod
    def forget_rows(context: RWKV7State, rows: torch.Tensor) -> RWKV7State:
        """The context with the streams where ``rows`` (B,) is True back at the initial (zero) state."""
        return context.reset_rows(rows)

    @staticmethod
    def memory_norms(context: RWKV7State) -> torch.Tensor:
        """(L, B): the Frobenius norm of each layer's WKV state, all heads together."""
        return torch.linalg.vector_norm(context.wkv.flatten(2), dim=-1)
