"""Grid-Motion (eq:grid_motion_temporal .. eq:diffwam_motion_memory): association before pooling.

Tensors: F (B, T_v, N, d) processed predictive grid (N = H_z W_z cells, row-major), A_0 (B, N, d)
anchor grid, geometry tokens (B, H_g W_g, d).

* Temporal association: the cells of slot u attend (cross-location) to all cells of the reference
  slots ``max(0, u - lag)`` for each lag (1 and 4); keys carry a learned per-lag embedding so the
  two references are distinguishable. ``M^Delta_u = Psi(F_u - A^Delta(F_u, refs))``, Psi an MLP.
* Anchor association: queries from F_u, keys ``kappa(A_0)``, values ``nu(A_0, G_0)``: the value map
  takes the anchor feature concatenated with the geometry tokens bilinearly resampled from the
  H_g x W_g geometry grid onto the H_z x W_z anchor grid, so geometry conditions the aggregated
  content but not the query-key scores.
* Gated residual: ``F~_u = F_u + g^Delta_u * M^Delta_u + g^A_u * M^A_u`` with learned per-slot,
  per-channel gates (LayerScale-style, initialised to ``gate_init``).
* Memory pooling: eight learned queries per slot attend over that slot's cells; a learned
  embedding per (slot, pooling channel) marks each of the 39 x 8 = 312 memory tokens.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.layers import Attention, FeedForward


def reference_slots(video_slots: int, lag: int) -> torch.Tensor:
    """Slot indices ``max(0, u - lag)`` for u = 0 .. video_slots - 1."""
    return (torch.arange(video_slots) - lag).clamp(min=0)


class GridMotion(nn.Module):
    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d, heads = config.d_model, config.n_heads
        self.feature_grid_hw = config.feature_grid_hw
        self.lags = tuple(config.temporal_lags)
        for lag in self.lags:
            self.register_buffer(f"reference_slots_{lag}", reference_slots(config.video_slots, lag), persistent=False)
        self.lag_embedding = nn.Parameter(torch.randn(len(self.lags), d) * 0.02)
        self.temporal_query_norm = nn.LayerNorm(d)
        self.temporal_key_norm = nn.LayerNorm(d)
        self.temporal_attention = Attention(d, heads)
        self.psi = FeedForward(d, config.d_ffn)
        self.anchor_query_norm = nn.LayerNorm(d)
        self.anchor_norm = nn.LayerNorm(d)
        self.anchor_geometry_norm = nn.LayerNorm(d)
        self.anchor_attention = Attention(d, heads, key_dim=d, value_dim=2 * d)  # k_proj = kappa, v_proj = nu
        self.temporal_gate = nn.Parameter(torch.full((config.video_slots, d), config.gate_init))
        self.anchor_gate = nn.Parameter(torch.full((config.video_slots, d), config.gate_init))

    def temporal_message(self, grid: torch.Tensor) -> torch.Tensor:
        """M^Delta (B, T_v, N, d)."""
        batch, slots, cells, d = grid.shape
        references = [
            grid[:, getattr(self, f"reference_slots_{lag}")] + self.lag_embedding[i] for i, lag in enumerate(self.lags)
        ]
        keys = self.temporal_key_norm(torch.cat(references, dim=2))
        queries = self.temporal_query_norm(grid)
        retrieved = self.temporal_attention(queries.flatten(0, 1), keys.flatten(0, 1)).view(batch, slots, cells, d)
        return self.psi(grid - retrieved)

    def anchor_message(self, grid: torch.Tensor, anchor: torch.Tensor, geometry_tokens: torch.Tensor, geometry_hw: tuple[int, int]) -> torch.Tensor:
        """M^A (B, T_v, N, d)."""
        batch, slots, cells, d = grid.shape
        geometry_map = geometry_tokens.transpose(1, 2).reshape(batch, d, *geometry_hw)
        on_anchor_grid = F.interpolate(geometry_map, size=self.feature_grid_hw, mode="bilinear", align_corners=False)
        on_anchor_grid = on_anchor_grid.flatten(2).transpose(1, 2)
        anchor_keys = self.anchor_norm(anchor)
        anchor_values = torch.cat((anchor_keys, self.anchor_geometry_norm(on_anchor_grid)), dim=-1)
        # Every slot's cells attend to the same anchor cells: one attention with all slots' queries
        # in a row, so kappa and nu project the anchor once, not once per slot.
        queries = self.anchor_query_norm(grid).flatten(1, 2)
        return self.anchor_attention(queries, anchor_keys, anchor_values).view(batch, slots, cells, d)

    def forward(self, grid: torch.Tensor, anchor: torch.Tensor, geometry_tokens: torch.Tensor, geometry_hw: tuple[int, int]) -> torch.Tensor:
        """F~ (B, T_v, N, d) (eq:grid_motion_fusion)."""
        temporal = self.temporal_message(grid)
        anchored = self.anchor_message(grid, anchor, geometry_tokens, geometry_hw)
        return grid + self.temporal_gate[:, None, :] * temporal + self.anchor_gate[:, None, :] * anchored


class MemoryPool(nn.Module):
    """F~ (B, T_v, N, d) -> motion memory (B, T_v * P, d), P pooled tokens per slot."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d = config.d_model
        self.queries = nn.Parameter(torch.randn(config.pool_tokens_per_slot, d) * 0.02)
        self.norm = nn.LayerNorm(d)
        self.attention = Attention(d, config.n_heads)
        self.token_embedding = nn.Parameter(torch.randn(config.memory_tokens, d) * 0.02)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        batch, slots, cells, d = grid.shape
        queries = self.queries.unsqueeze(0).expand(batch * slots, -1, -1)
        pooled = self.attention(queries, self.norm(grid).flatten(0, 1))
        return pooled.reshape(batch, slots * self.queries.shape[0], d) + self.token_embedding
