"""The DiffWAM / DiffWAM-Flash pose head: predictive features + first-frame geometry -> 39 poses.

Data flow (shapes at batch B, S states, L taps, T_v = 39 slots, N = H_z W_z cells, width d):

1. ``FrontEnd`` (frozen by default, eq:layer_fusion): per DiT tap a LayerNorm(C) and a projection
   C -> d, fused with softmax weights ``omega = softmax(a)``; applied to every state, and to the
   anchor with the same weights. -> (B, S, T_v, N, d).
2. ``StateFusion`` (learned, sec:formulation ``m_u = MHA(q_frame, Concat_k H_u^(k), ...)``): every
   state token is encoded with a state embedding, a learned cell-position embedding and a
   noise-level embedding, then a learned frame query attends *per cell* over the S states of that
   slot. Restricting the attention to one cell keeps the spatial layout intact for Grid-Motion
   (the paper pools only after Grid-Motion); the position embedding reaches the output through the
   values. For Flash (S = 1) the softmax weight is 1 and this is a learned per-token map.
   Noise-level embedding: ``sinusoidal(1000 sigma, 256) -> Linear -> SiLU -> Linear`` (DiT style),
   sigma in [0, 1]; the clean anchor uses sigma = 0. -> (B, T_v, N, d), anchor (B, N, d).
3. ``FactorizedBlocks`` (frozen by default, eq:diffwam_factorized_features): a learned slot
   embedding, then per block spatial self-attention within a slot, temporal self-attention per
   cell across slots, and an FFN (pre-norm residuals). The anchor is not a slot and skips them.
4. ``GridMotion`` + ``MemoryPool`` (``grid_motion.py``) -> motion memory (B, 312, d).
5. ``GeometryEncoder`` (``geometry.py``) -> geometry tokens (B, H_g W_g, d), and s0 (B,).
6. ``Decoder``: 38 learned pose queries, 8 pre-norm blocks of [self-attention, cross-attention to
   the memory, cross-attention to the geometry tokens, FFN], final LayerNorm.
7. Heads (eq:metric_head): ``p = s0 (W_p q + b_p)``, ``R = GS(W_R q + b_R)``. The head weights
   start at zero and the rotation bias at the identity's 6D vector, so an untrained head proposes
   hovering in place; the identity pose is prepended (39 poses).

"Frozen" means ``requires_grad = False`` on those parameters (they would be loaded from the
prepared video-feature interface); everything else is trainable.
"""

from __future__ import annotations

import torch
from torch import nn

from diffwam_exec.posehead.config import BLOCKS, PoseHeadConfig
from diffwam_exec.posehead.geometry import GeometryEncoder, scene_scale
from diffwam_exec.posehead.grid_motion import GridMotion, MemoryPool
from diffwam_exec.posehead.inputs import PoseHeadInputs, PoseHeadOutput
from diffwam_exec.posehead.layers import Attention, FeedForward, sinusoidal_embedding
from diffwam_exec.posehead.rotations import rotation_6d_to_matrix

IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


class FrontEnd(nn.Module):
    """(B, S, L, T, H, W, C) -> (B, S, T, H W, d): per-tap LayerNorm + projection, softmax fusion."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(config.backbone_channels) for _ in range(config.n_taps))
        self.projections = nn.ModuleList(
            nn.Linear(config.backbone_channels, config.d_model) for _ in range(config.n_taps)
        )
        self.fusion_logits = nn.Parameter(torch.zeros(config.n_taps))

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        weights = torch.softmax(self.fusion_logits, dim=0)
        batch, states = hidden.shape[:2]
        # One (request, state) and one tap at a time: each tap's (T, H, W, C) block is then
        # contiguous (hidden[:, :, tap] is not, with several states, and LayerNorm would copy it
        # first), and the normalised copy of one native (C = 5376) block is the peak memory.
        fused = torch.stack([
            sum(weights[tap] * projection(norm(row[tap])) for tap, (norm, projection) in enumerate(zip(self.norms, self.projections)))
            for row in hidden.flatten(0, 1)
        ])
        return fused.unflatten(0, (batch, states)).flatten(3, 4)


class StateFusion(nn.Module):
    """(B, S, T, N, d) and noise levels (B, S, T) -> (B, T, N, d), fused per cell over the S states."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d = config.d_model
        self.noise_dim = config.noise_embedding_dim
        self.state_embedding = nn.Parameter(torch.randn(config.n_states, d) * 0.02)
        self.cell_embedding = nn.Parameter(torch.randn(config.feature_cells, d) * 0.02)
        self.noise_mlp = nn.Sequential(nn.Linear(self.noise_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.frame_query = nn.Parameter(torch.randn(1, d) * 0.02)
        self.norm = nn.LayerNorm(d)
        self.attention = Attention(d, config.n_heads)

    def forward(self, states: torch.Tensor, noise_levels: torch.Tensor) -> torch.Tensor:
        batch, n_states, slots, cells, d = states.shape
        embedding = sinusoidal_embedding(1000.0 * noise_levels, self.noise_dim)  # float32
        noise = self.noise_mlp(embedding.to(self.noise_mlp[0].weight.dtype)).to(states.dtype)  # weights may be bf16
        tokens = (
            states
            + self.state_embedding[None, :, None, None, :]
            + self.cell_embedding[None, None, None, :, :]
            + noise[:, :, :, None, :]
        )
        per_cell = self.norm(tokens).permute(0, 2, 3, 1, 4).reshape(batch * slots * cells, n_states, d)
        # The frame query is one learned vector: projected once (Flash's single state: no attention at all).
        return self.attention.shared_query(self.frame_query, per_cell).reshape(batch, slots, cells, d)


class FactorizedBlock(nn.Module):
    """Spatial self-attention within each slot, temporal self-attention per cell, FFN."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d = config.d_model
        self.spatial_norm = nn.LayerNorm(d)
        self.spatial_attention = Attention(d, config.n_heads)
        self.temporal_norm = nn.LayerNorm(d)
        self.temporal_attention = Attention(d, config.n_heads)
        self.ffn = FeedForward(d, config.d_ffn)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        batch, slots, cells, d = grid.shape
        spatial = self.spatial_norm(grid).flatten(0, 1)
        grid = grid + self.spatial_attention(spatial, spatial).view(batch, slots, cells, d)
        temporal = self.temporal_norm(grid).transpose(1, 2).flatten(0, 1)
        grid = grid + self.temporal_attention(temporal, temporal).view(batch, cells, slots, d).transpose(1, 2)
        return grid + self.ffn(grid)


class FactorizedBlocks(nn.Module):
    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        self.slot_embedding = nn.Parameter(torch.randn(config.video_slots, config.d_model) * 0.02)
        self.blocks = nn.ModuleList(FactorizedBlock(config) for _ in range(config.factorized_blocks))

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        grid = grid + self.slot_embedding[None, :, None, :]
        for block in self.blocks:
            grid = block(grid)
        return grid


class DecoderBlock(nn.Module):
    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d, heads = config.d_model, config.n_heads
        self.self_norm = nn.LayerNorm(d)
        self.self_attention = Attention(d, heads)
        self.memory_query_norm = nn.LayerNorm(d)
        self.memory_norm = nn.LayerNorm(d)
        self.memory_attention = Attention(d, heads)
        self.geometry_query_norm = nn.LayerNorm(d)
        self.geometry_norm = nn.LayerNorm(d)
        self.geometry_attention = Attention(d, heads)
        self.ffn = FeedForward(d, config.d_ffn)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor, geometry_tokens: torch.Tensor) -> torch.Tensor:
        normed = self.self_norm(queries)
        queries = queries + self.self_attention(normed, normed)
        queries = queries + self.memory_attention(self.memory_query_norm(queries), self.memory_norm(memory))
        queries = queries + self.geometry_attention(self.geometry_query_norm(queries), self.geometry_norm(geometry_tokens))
        return queries + self.ffn(queries)


class Decoder(nn.Module):
    """Motion memory and geometry tokens -> final pose-query states (B, 38, d)."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        self.pose_queries = nn.Parameter(torch.randn(config.future_poses, config.d_model) * 0.02)
        self.blocks = nn.ModuleList(DecoderBlock(config) for _ in range(config.decoder_blocks))
        self.norm = nn.LayerNorm(config.d_model)

    def forward(self, memory: torch.Tensor, geometry_tokens: torch.Tensor) -> torch.Tensor:
        queries = self.pose_queries.unsqueeze(0).expand(memory.shape[0], -1, -1)
        for block in self.blocks:
            queries = block(queries, memory, geometry_tokens)
        return self.norm(queries)


class PoseHeads(nn.Module):
    """eq:metric_head: q (B, T, d) and s0 (B,) -> positions (B, T, 3) m, 6D (B, T, 6)."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        self.position = nn.Linear(config.d_model, 3)
        self.rotation = nn.Linear(config.d_model, 6)
        for head in (self.position, self.rotation):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        with torch.no_grad():
            self.rotation.bias.copy_(torch.tensor(IDENTITY_6D))

    def forward(self, queries: torch.Tensor, s0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return s0[:, None, None] * self.position(queries), self.rotation(queries)


class PoseHead(nn.Module):
    """DiffWAM (K = {0,1,2,3}) or DiffWAM-Flash (K = {0}) pose head, chosen by ``config``."""

    def __init__(self, config: PoseHeadConfig | None = None) -> None:
        super().__init__()
        self.config = config or PoseHeadConfig()
        self.front_end = FrontEnd(self.config)
        self.state_fusion = StateFusion(self.config)
        self.factorized = FactorizedBlocks(self.config)
        self.grid_motion = GridMotion(self.config)
        self.memory_pool = MemoryPool(self.config)
        self.geometry_encoder = GeometryEncoder(self.config)
        self.decoder = Decoder(self.config)
        self.heads = PoseHeads(self.config)
        delta = torch.linspace(0.0, self.config.horizon_s, self.config.n_poses, dtype=torch.float64)
        self.register_buffer("time_offsets_s", delta, persistent=False)
        for name in self.config.frozen_blocks:
            getattr(self, name).requires_grad_(False)
        if self.config.n_states == 1:
            # One state: the fusion's softmax is 1 whatever the query and key, so the frame query
            # and the q/k projections have no effect (and no gradient): not trained.
            for parameter in (self.state_fusion.frame_query, *self.state_fusion.attention.q_proj.parameters(),
                              *self.state_fusion.attention.k_proj.parameters()):
                parameter.requires_grad_(False)

    def forward(self, inputs: PoseHeadInputs) -> PoseHeadOutput:
        inputs.validate(self.config)
        batch = inputs.features.shape[0]
        s0 = scene_scale(inputs.geometry, self.config.scene_scale_bounds_m)
        grid = self.state_fusion(self.front_end(inputs.features), inputs.noise_levels)
        anchor_noise = torch.zeros(batch, self.config.n_states, 1, dtype=inputs.noise_levels.dtype, device=grid.device)
        anchor = self.state_fusion(self.front_end(inputs.anchor), anchor_noise)[:, 0]
        grid = self.factorized(grid)
        geometry_tokens = self.geometry_encoder(inputs.geometry, s0)
        grid = self.grid_motion(grid, anchor, geometry_tokens, self.config.geometry_grid_hw)
        memory = self.memory_pool(grid)
        queries = self.decoder(memory, geometry_tokens)
        positions, rotation_6d = self.heads(queries, s0)
        rotations = rotation_6d_to_matrix(rotation_6d)
        identity = torch.eye(3, dtype=rotations.dtype, device=rotations.device).expand(batch, 1, 3, 3)
        origin = positions.new_zeros(batch, 1, 3)
        return PoseHeadOutput(
            rotations=torch.cat((identity, rotations), dim=1),
            positions_m=torch.cat((origin, positions), dim=1),
            rotation_6d=rotation_6d,
            scene_scale_m=s0,
            time_offsets_s=self.time_offsets_s,
        )


def parameter_count_by_component(model: PoseHead) -> dict[str, dict[str, int]]:
    """{block: {"total": n, "trainable": n}} for the blocks (``config.BLOCKS``), in data-flow order."""
    counts: dict[str, dict[str, int]] = {}
    for name in BLOCKS:
        parameters = list(getattr(model, name).parameters())
        counts[name] = {
            "total": sum(p.numel() for p in parameters),
            "trainable": sum(p.numel() for p in parameters if p.requires_grad),
        }
    return counts
