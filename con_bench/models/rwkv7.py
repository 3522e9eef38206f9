"""RWKV-7 ("Goose") in pure PyTorch: time mix, channel mix, and the blocks that stack them.

Faithful to BlinkDL's reference formulation (the RWKV-7 "Goose" paper and its reference code).
Per layer and head, the WKV state H is a (K x V) matrix (key rows, value columns, the layout
flash-linear-attention uses):

    H_t = diag(d_t) H_{t-1} + b_t (a_t^T H_{t-1}) + k_t v_t^T,    y_t = H_t^T r_t

with a = -kk and b = kk * a (a "diagonal plus low rank" transition). Two equivalent evaluations:

- ``wkv_recurrent``: one step at a time, for acting (and as the reference in tests);
- ``wkv_chunked``: chunks of ``chunk_len`` steps at once, for training. Inside a chunk, with
  cumulative decays g_t = prod_{i<=t} d_i, the pseudo-values u_t = a_t^T H_{t-1} solve a unit lower
  triangular system, after which outputs and the chunk's final state are plain matrix products.

When flash-linear-attention is installed and the tensors are on CUDA, its Triton kernel replaces
``wkv_chunked`` (same inputs, same state layout).

The full per-layer state — the WKV matrix and the last input of both token shifts — goes in and out
of every call, so a long stream can be cut into segments without changing the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from con_bench.errors import InvalidInput, missing_package

try:  # optional CUDA kernels
    from fla.ops.rwkv7 import chunk_rwkv7 as _fla_chunk_rwkv7
except Exception:  # noqa: BLE001 - any import problem means: not available
    _fla_chunk_rwkv7 = None


@dataclass(frozen=True)
class RWKV7Config:
    d_model: int = 192
    n_layer: int = 4
    head_size: int = 32
    chunk_len: int = 16

    def __post_init__(self):
        if self.d_model % self.head_size:
            raise InvalidInput(f"d_model {self.d_model} is not a multiple of head_size {self.head_size}")

    @property
    def n_head(self) -> int:
        return self.d_model // self.head_size

    # Low-rank widths of the data-dependent decay, in-context learning rate, value residual and gate.
    @property
    def decay_rank(self) -> int:
        return max(8, self.d_model // 8)

    @property
    def a_rank(self) -> int:
        return max(8, self.d_model // 8)

    @property
    def value_rank(self) -> int:
        return max(8, self.d_model // 16)

    @property
    def gate_rank(self) -> int:
        return max(8, self.d_model // 4)


@dataclass
class RWKV7State:
    """Everything a stack of RWKV-7 layers carries between calls."""

    time_shift: torch.Tensor  # (L, B, C) last normalised input of each time mix
    wkv: torch.Tensor  # (L, B, H, K, V) float32
    channel_shift: torch.Tensor  # (L, B, C) last normalised input of each channel mix

    @classmethod
    def zeros(cls, config: RWKV7Config, batch: int, device=None, dtype=torch.float32) -> RWKV7State:
        layers, c, h, n = config.n_layer, config.d_model, config.n_head, config.head_size
        return cls(
            time_shift=torch.zeros(layers, batch, c, device=device, dtype=dtype),
            wkv=torch.zeros(layers, batch, h, n, n, device=device, dtype=torch.float32),
            channel_shift=torch.zeros(layers, batch, c, device=device, dtype=dtype),
        )

    def detach(self) -> RWKV7State:
        return RWKV7State(self.time_shift.detach(), self.wkv.detach(), self.channel_shift.detach())

    def reset_rows(self, rows: torch.Tensor) -> RWKV7State:
        """A copy with the batch rows where ``rows`` (B,) is True set back to zero."""
        keep = (~rows.to(torch.bool)).to(self.wkv.device)
        return RWKV7State(
            self.time_shift * keep[None, :, None].to(self.time_shift.dtype),
            self.wkv * keep[None, :, None, None, None].to(self.wkv.dtype),
            self.channel_shift * keep[None, :, None].to(self.channel_shift.dtype),
        )

    def norm(self) -> torch.Tensor:
        """(B,) Frobenius norm of the WKV memory over all layers (the paper's memory-state norm)."""
        return self.wkv.float().pow(2).sum(dim=(0, 2, 3, 4)).sqrt()


def wkv_recurrent(r, log_decay, k, v, a, b, state):
    """Inputs (B, T, H, N), state (B, H, K, V); returns y (B, T, H, N) and the final state."""
    outputs = []
    h = state
    for t in range(r.shape[1]):
        sa = torch.einsum("bhk,bhkv->bhv", a[:, t], h)
        h = (
            torch.exp(log_decay[:, t])[..., None] * h
            + b[:, t, :, :, None] * sa[:, :, None, :]
            + k[:, t, :, :, None] * v[:, t, :, None, :]
        )
        outputs.append(torch.einsum("bhk,bhkv->bhv", r[:, t], h))
    return torch.stack(outputs, dim=1), h


def wkv_chunked(r, log_decay, k, v, a, b, state, chunk_len: int = 16):
    """The same result as ``wkv_recurrent``, ``chunk_len`` steps per matrix operation."""
    batch, t_len, heads, n = r.shape
    pad = (-t_len) % chunk_len
    if pad:  # zero keys, values and low-rank terms with unit decay leave the state untouched
        r, k, v, a, b, log_decay = (F.pad(x, (0, 0, 0, 0, 0, pad)) for x in (r, k, v, a, b, log_decay))
    chunks = r.shape[1] // chunk_len
    # (B, H, chunks, L, N)
    r, log_decay, k, v, a, b = (
        x.reshape(batch, chunks, chunk_len, heads, n).permute(0, 3, 1, 2, 4) for x in (r, log_decay, k, v, a, b)
    )
    strictly_lower = torch.ones(chunk_len, chunk_len, dtype=torch.bool, device=r.device).tril(-1)
    lower = strictly_lower | torch.eye(chunk_len, dtype=torch.bool, device=r.device)
    eye = torch.eye(chunk_len, dtype=r.dtype, device=r.device)
    h = state
    outputs = []
    for c in range(chunks):
        rc, kc, vc, ac, bc = r[:, :, c], k[:, :, c], v[:, :, c], a[:, :, c], b[:, :, c]
        log_g = torch.cumsum(log_decay[:, :, c], dim=2)  # log g_t, decay from the chunk start through t
        log_g_before = log_g - log_decay[:, :, c]  # log g_{t-1}
        a_scaled = ac * torch.exp(log_g_before)  # a_t * g_{t-1}
        r_scaled = rc * torch.exp(log_g)  # r_t * g_t
        b_inv = bc * torch.exp(-log_g)  # b_s / g_s
        k_inv = kc * torch.exp(-log_g)  # k_s / g_s
        # u_t = a_t^T H_{t-1} = (a_t g_{t-1})^T [H_0 + sum_{s<t} (b_s u_s + k_s v_s^T) / g_s]
        mab = (a_scaled @ b_inv.transpose(-1, -2)).masked_fill(~strictly_lower, 0.0)
        mak = (a_scaled @ k_inv.transpose(-1, -2)).masked_fill(~strictly_lower, 0.0)
        u = torch.linalg.solve_triangular(eye - mab, a_scaled @ h + mak @ vc, upper=False, unitriangular=True)
        # y_t = (r_t g_t)^T [H_0 + sum_{s<=t} (b_s u_s + k_s v_s^T) / g_s]
        qb = (r_scaled @ b_inv.transpose(-1, -2)).masked_fill(~lower, 0.0)
        qk = (r_scaled @ k_inv.transpose(-1, -2)).masked_fill(~lower, 0.0)
        outputs.append(r_scaled @ h + qb @ u + qk @ vc)
        g_end = torch.exp(log_g[:, :, -1:, :])  # (B, H, 1, N)
        h = g_end.transpose(-1, -2) * h + (b_inv * g_end).transpose(-1, -2) @ u + (k_inv * g_end).transpose(-1, -2) @ vc
    y = torch.stack(outputs, dim=2).permute(0, 2, 3, 1, 4).reshape(batch, chunks * chunk_len, heads, n)
    return y[:, :t_len], h


def wkv(r, log_decay, k, v, a, b, state, chunk_len: int = 16, mode: str = "auto"):
    """Dispatch: ``recurrent`` (one step at a time), ``chunked`` (pure PyTorch), ``fla`` (CUDA
    kernel), or ``auto``: fla on CUDA when installed, recurrent for single steps, else chunked."""
    if mode == "auto":
        if _fla_chunk_rwkv7 is not None and r.is_cuda:
            mode = "fla"
        else:
            mode = "recurrent" if r.shape[1] == 1 else "chunked"
    if mode == "recurrent":
        return wkv_recurrent(r, log_decay, k, v, a, b, state)
    if mode == "chunked":
        return wkv_chunked(r, log_decay, k, v, a, b, state, chunk_len)
    if mode == "fla":
        if _fla_chunk_rwkv7 is None:
            raise missing_package("mode='fla'", "flash-linear-attention", None)
        y, final = _fla_chunk_rwkv7(
            r=r, w=log_decay, k=k, v=v, a=a, b=b, scale=1.0, initial_state=state, output_final_state=True
        )
        return y, final
    raise InvalidInput(f"unknown wkv mode {mode!r}")


class TimeMix(nn.Module):
    def __init__(self, config: RWKV7Config, layer_id: int):
        super().__init__()
        c, h, n = config.d_model, config.n_head, config.head_size
        self.config, self.layer_id = config, layer_id
        ratio_0_to_1 = layer_id / max(1, config.n_layer - 1)
        ratio_1_to_almost_0 = 1.0 - layer_id / config.n_layer
        ddd = torch.arange(c, dtype=torch.float32) / c
        # Token-shift mixing: deeper layers mix in more of the previous step.
        self.mu_r = nn.Parameter(1.0 - ddd ** (0.2 * ratio_1_to_almost_0))
        self.mu_w = nn.Parameter(1.0 - ddd ** (0.9 * ratio_1_to_almost_0))
        self.mu_k = nn.Parameter(1.0 - ddd ** (0.7 * ratio_1_to_almost_0))
        self.mu_v = nn.Parameter(1.0 - ddd ** (0.7 * ratio_1_to_almost_0))
        self.mu_a = nn.Parameter(1.0 - ddd ** (0.9 * ratio_1_to_almost_0))
        self.mu_g = nn.Parameter(1.0 - ddd ** (0.2 * ratio_1_to_almost_0))
        # Decay: a spread of time scales across channels.
        spread = (torch.arange(c, dtype=torch.float32) / max(1, c - 1)) ** (0.85 + ratio_0_to_1**0.5)
        self.w0 = nn.Parameter(-6.0 + 8.0 * spread)
        self.w1 = nn.Parameter(torch.zeros(c, config.decay_rank))
        self.w2 = nn.Parameter(_orthogonal(config.decay_rank, c, 0.1))
        self.a0 = nn.Parameter(torch.zeros(c))
        self.a1 = nn.Parameter(torch.zeros(c, config.a_rank))
        self.a2 = nn.Parameter(_orthogonal(config.a_rank, c, 0.1))
        if layer_id > 0:  # value residual toward the first layer's values
            self.v0 = nn.Parameter(torch.ones(c))
            self.v1 = nn.Parameter(torch.zeros(c, config.value_rank))
            self.v2 = nn.Parameter(_orthogonal(config.value_rank, c, 0.1))
        self.g1 = nn.Parameter(torch.zeros(c, config.gate_rank))
        self.g2 = nn.Parameter(_orthogonal(config.gate_rank, c, 0.1))
        self.k_k = nn.Parameter(torch.full((c,), 0.85))
        self.k_a = nn.Parameter(torch.ones(c))
        self.r_k = nn.Parameter(torch.zeros(h, n))
        self.receptance = nn.Linear(c, c, bias=False)
        self.key = nn.Linear(c, c, bias=False)
        self.value = nn.Linear(c, c, bias=False)
        self.output = nn.Linear(c, c, bias=False)
        for lin, scale in ((self.receptance, 0.5), (self.key, 0.05), (self.value, 0.5)):
            nn.init.uniform_(lin.weight, -scale / math.sqrt(c), scale / math.sqrt(c))
        nn.init.zeros_(self.output.weight)
        self.ln_x = nn.GroupNorm(h, c, eps=n * 1e-5)

    def forward(self, x, shift, wkv_state, v_first, mode: str = "auto"):
        """x (B, T, C) normalised input; returns (out, last x, new wkv state, v_first)."""
        batch, t_len, c = x.shape
        h, n = self.config.n_head, self.config.head_size
        previous = torch.cat([shift[:, None, :], x[:, :-1]], dim=1)
        xx = previous - x
        xr, xw, xk = x + xx * self.mu_r, x + xx * self.mu_w, x + xx * self.mu_k
        xv, xa, xg = x + xx * self.mu_v, x + xx * self.mu_a, x + xx * self.mu_g

        r = self.receptance(xr)
        log_decay = -math.exp(-0.5) * torch.sigmoid(self.w0 + torch.tanh(xw @ self.w1) @ self.w2)
        k = self.key(xk)
        v = self.value(xv)
        if self.layer_id == 0:
            v_first = v
        else:
            v = v + (v_first - v) * torch.sigmoid(self.v0 + (xv @ self.v1) @ self.v2)
        a = torch.sigmoid(self.a0 + (xa @ self.a1) @ self.a2)
        g = torch.sigmoid(xg @ self.g1) @ self.g2
        kk = F.normalize((k * self.k_k).view(batch, t_len, h, n), dim=-1, p=2.0)
        k = k * (1 + (a - 1) * self.k_a)

        # The WKV recurrence runs in the state's precision (float32 even under autocast).
        heads = lambda t: t.reshape(batch, t_len, h, n).to(wkv_state.dtype)  # noqa: E731
        kk = heads(kk)
        y, new_state = wkv(
            heads(r),
            heads(log_decay),
            heads(k),
            heads(v),
            -kk,
            kk * heads(a),
            wkv_state,
            self.config.chunk_len,
            mode,
        )
        y = self.ln_x(y.reshape(batch * t_len, c).to(x.dtype)).view(batch, t_len, c)
        bonus = (r.view(batch, t_len, h, n) * k.view(batch, t_len, h, n) * self.r_k).sum(-1, keepdim=True)
        y = y + (bonus * v.view(batch, t_len, h, n)).view(batch, t_len, c)
        return self.output(y * g), x[:, -1], new_state, v_first


class ChannelMix(nn.Module):
    def __init__(self, config: RWKV7Config, layer_id: int):
        super().__init__()
        c = config.d_model
        ratio_1_to_almost_0 = 1.0 - layer_id / config.n_layer
        ddd = torch.arange(c, dtype=torch.float32) / c
        self.mu_k = nn.Parameter(1.0 - ddd**ratio_1_to_almost_0**4)
        self.key = nn.Linear(c, 4 * c, bias=False)
        self.value = nn.Linear(4 * c, c, bias=False)
        nn.init.uniform_(self.key.weight, -0.5 / math.sqrt(c), 0.5 / math.sqrt(c))
        nn.init.zeros_(self.value.weight)

    def forward(self, x, shift):
        previous = torch.cat([shift[:, None, :], x[:, :-1]], dim=1)
        k = x + (previous - x) * self.mu_k
        return self.value(torch.relu(self.key(k)) ** 2), x[:, -1]


class Block(nn.Module):
    def __init__(self, config: RWKV7Config, layer_id: int):
        super().__init__()
        self.ln1 = nn.LayerNorm(config.d_model)
        self.ln2 = nn.LayerNorm(config.d_model)
        self.time_mix = TimeMix(config, layer_id)
        self.channel_mix = ChannelMix(config, layer_id)


class RWKV7(nn.Module):
    """A stack of RWKV-7 blocks over (B, T, C) inputs, with the state passed in and out."""

    def __init__(self, config: RWKV7Config):
        super().__init__()
        self.config = config
        self.ln_in = nn.LayerNorm(config.d_model)
        self.blocks = nn.ModuleList(Block(config, i) for i in range(config.n_layer))
        self.ln_out = nn.LayerNorm(config.d_model)

    def initial_state(self, batch: int, device=None) -> RWKV7State:
        return RWKV7State.zeros(self.config, batch, device=device)

    def forward(self, x: torch.Tensor, state: RWKV7State | None = None, mode: str = "auto"):
        if state is None:
            state = self.initial_state(x.shape[0], x.device)
        x = self.ln_in(x)
        time_shift, wkv_states, channel_shift = [], [], []
        v_first = None
        for i, block in enumerate(self.blocks):
            out, ts, ws, v_first = block.time_mix(block.ln1(x), state.time_shift[i], state.wkv[i], v_first, mode)
            x = x + out
            out, cs = block.channel_mix(block.ln2(x), state.channel_shift[i])
            x = x + out
            time_shift.append(ts)
            wkv_states.append(ws)
            channel_shift.append(cs)
        new_state = RWKV7State(torch.stack(time_shift), torch.stack(wkv_states), torch.stack(channel_shift))
        return self.ln_out(x), new_state


def _orthogonal(rows: int, cols: int, gain: float) -> torch.Tensor:
    weight = torch.empty(rows, cols)
    nn.init.orthogonal_(weight, gain=gain)
    return weight
