"""Transformer building blocks shared by the pose-head modules (pre-norm, no dropout by default)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention with explicit q/k/v/out projections.

    ``key_dim``/``value_dim`` let keys and values come from inputs of another width, which is how
    the anchor association's kappa (key map) and nu (geometry-conditioned value map) are realised.
    """

    def __init__(self, d_model: int, n_heads: int, key_dim: int | None = None, value_dim: int | None = None) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(key_dim or d_model, d_model)
        self.v_proj = nn.Linear(value_dim or d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        batch, length, width = x.shape
        return x.view(batch, length, self.n_heads, width // self.n_heads).transpose(1, 2)

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor | None = None) -> torch.Tensor:
        """query (N, Lq, d), key (N, Lk, key_dim), value (N, Lk, value_dim) -> (N, Lq, d)."""
        value = key if value is None else value
        return self.attend(self._split(self.q_proj(query)), self._split(self.k_proj(key)), self._split(self.v_proj(value)))

    def shared_query(self, query: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
        """One learned query (Lq, d) for every row of key (N, Lk, key_dim) -> (N, Lq, d): the query
        is projected once, not N times. With a single key the softmax is 1 and the result is
        out_proj(v_proj(key)), computed as such."""
        if key.shape[1] == 1:
            return self.out_proj(self.v_proj(key)).expand(-1, query.shape[0], -1)
        q = self._split(self.q_proj(query)[None]).expand(key.shape[0], -1, -1, -1)
        return self.attend(q, self._split(self.k_proj(key)), self._split(self.v_proj(key)))

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Projected heads (N, h, L, d/h) -> (N, Lq, d): SDPA (flash / memory-efficient kernels
        where the device and dtype have them), then the output projection."""
        attended = F.scaled_dot_product_attention(q, k, v)
        batch, _, length, _ = attended.shape
        return self.out_proj(attended.transpose(1, 2).reshape(batch, length, -1))


class FeedForward(nn.Module):
    """LayerNorm -> Linear(d, d_ffn) -> GELU -> Linear(d_ffn, d); the caller adds the residual."""

    def __init__(self, d_model: int, d_ffn: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(d_model), nn.Linear(d_model, d_ffn), nn.GELU(), nn.Linear(d_ffn, d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def sinusoidal_embedding(values: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """(...,) -> (..., dim): [cos(v w_i), sin(v w_i)], w_i = max_period^(-i/(dim/2)) (DiT/ADM style)."""
    half = dim // 2
    frequencies = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=values.device) / half)
    angles = values.to(torch.float32)[..., None] * frequencies
    return torch.cat((torch.cos(angles), torch.sin(angles)), dim=-1)
